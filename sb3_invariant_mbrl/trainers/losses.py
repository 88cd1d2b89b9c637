"""The world-model losses as pure functions, so each can be checked against hand-computed values."""

import torch as th


def multistep_mse(predicted: th.Tensor, target: th.Tensor) -> th.Tensor:
    """
    Multi-step squared error of an open-loop rollout, equal weight per step, sample and state variable.

    :param predicted: Predicted states ``x_1..x_T``, ``(T, batch, obs_dim)``, normalized.
    :param target: The real states, same shape.
    """
    if predicted.shape != target.shape:
        raise ValueError(f"Predicted states {tuple(predicted.shape)} and targets {tuple(target.shape)} differ in shape.")
    return ((predicted - target) ** 2).mean()


def invariance_loss(pred_1: th.Tensor, pred_2: th.Tensor, eps: float = 1e-8) -> th.Tensor:
    """
    The invariance loss of the paper's appendix pseudocode: ``KL(p1 || p2)`` with ``p2`` detached.

    With ``P1``, ``P2`` the critic outputs of the two models on the same minibatch (row ``a`` = sample ``a``),
    ``phi_1 = P1 P2.detach()^T / (|P1| |P2|^T)`` and ``phi_2 = P2 P1.detach()^T / (|P2| |P1|^T)`` are
    ``(n, n)`` cosine-similarity matrices, ``p1 = softmax(phi_1)`` and ``p2 = softmax(phi_2)`` along rows,
    and the loss is ``mean_a sum_b p1[a, b] (log p1[a, b] - log p2[a, b])`` (log-softmax, for stability).
    Gradients reach ``pred_1`` only. Identical predictions give ``phi_2 = phi_1^T = phi_1``, hence zero.

    :param pred_1: Critic outputs of the model being updated, ``(..., n, k)``; leading dimensions (e.g. the
        predicted steps of a rollout) are independent problems whose losses are averaged.
    :param pred_2: Critic outputs of the other model, same shape; treated as a constant.
    :param eps: Floor on the row norms, so a zero row gives zero similarities instead of NaN.
    """
    if pred_1.shape != pred_2.shape or pred_1.dim() < 2:
        raise ValueError(f"Critic outputs must share a shape (..., n, k), got {tuple(pred_1.shape)} and {tuple(pred_2.shape)}.")
    unit_1 = pred_1 / pred_1.norm(dim=-1, keepdim=True).clamp_min(eps)
    unit_2 = (pred_2 / pred_2.norm(dim=-1, keepdim=True).clamp_min(eps)).detach()
    phi_1 = unit_1 @ unit_2.transpose(-1, -2)
    phi_2 = unit_2 @ unit_1.detach().transpose(-1, -2)
    log_p1 = th.log_softmax(phi_1, dim=-1)
    log_p2 = th.log_softmax(phi_2, dim=-1)
    return (log_p1.exp() * (log_p1 - log_p2)).sum(dim=-1).mean()


def variable_critic_input(predictions: th.Tensor, index: int) -> th.Tensor:
    """
    The critic's input for one state variable: ``[z[..., index], one_hot(index)]``, ``(..., 1 + obs_dim)``.

    :param predictions: Predicted states, ``(..., obs_dim)``.
    :param index: The state variable the invariance is taken on.
    """
    one_hot = th.zeros(predictions.shape[-1], dtype=predictions.dtype, device=predictions.device)
    one_hot[index] = 1.0
    return th.cat([predictions[..., index : index + 1], one_hot.expand(*predictions.shape[:-1], -1)], dim=-1)
