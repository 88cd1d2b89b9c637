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


def cosine_similarities(pred_1: th.Tensor, pred_2: th.Tensor, eps: float = 1e-8) -> th.Tensor:
    """
    ``phi[..., a, b] = cos(pred_1[..., a, :], pred_2[..., b, :])``, the ``(..., n, n)`` cosine-similarity matrix.

    :param eps: Floor on the row norms, so a zero row gives zero similarities instead of NaN.
    """
    unit_1 = pred_1 / pred_1.norm(dim=-1, keepdim=True).clamp_min(eps)
    unit_2 = pred_2 / pred_2.norm(dim=-1, keepdim=True).clamp_min(eps)
    return unit_1 @ unit_2.transpose(-1, -2)


def _check_critic_outputs(pred_1: th.Tensor, pred_2: th.Tensor) -> None:
    if pred_1.shape != pred_2.shape or pred_1.dim() < 2:
        raise ValueError(
            f"Critic outputs must share a shape (..., n, k), got {tuple(pred_1.shape)} and {tuple(pred_2.shape)}."
        )


def _mean(values: th.Tensor, per_first_axis: bool) -> th.Tensor:
    """The mean of ``values``, or its mean over every axis but the first (one loss per entry of the first axis)."""
    return values.reshape(values.shape[0], -1).mean(dim=1) if per_first_axis else values.mean()


def invariance_loss(
    pred_1: th.Tensor, pred_2: th.Tensor, temperature: float = 1.0, eps: float = 1e-8, per_first_axis: bool = False
) -> th.Tensor:
    """
    The invariance loss of the paper's appendix pseudocode: ``KL(p1 || p2)`` with ``p2`` detached.

    With ``P1``, ``P2`` the critic outputs of the two models on the same minibatch (row ``a`` = sample ``a``),
    ``phi_1 = P1 P2.detach()^T / (|P1| |P2|^T)`` and ``phi_2 = P2 P1.detach()^T / (|P2| |P1|^T)`` are
    ``(n, n)`` cosine-similarity matrices, ``p1 = softmax(phi_1 / temperature)`` and
    ``p2 = softmax(phi_2 / temperature)`` along rows, and the loss is
    ``mean_a sum_b p1[a, b] (log p1[a, b] - log p2[a, b])`` (log-softmax, for stability).
    Gradients reach ``pred_1`` only. Identical predictions give ``phi_2 = phi_1^T = phi_1``, hence zero.

    :param pred_1: Critic outputs of the model being updated, ``(..., n, k)``; leading dimensions (e.g. the
        predicted steps of a rollout, or the state variables) are independent problems whose losses are averaged.
    :param pred_2: Critic outputs of the other model, same shape; treated as a constant.
    :param temperature: Divides the similarities before the softmax. The pseudocode has none (1); ReLIC,
        whose similarity the paper borrows, uses one.
    :param eps: Floor on the row norms, so a zero row gives zero similarities instead of NaN.
    :param per_first_axis: Return one loss per entry of the first axis (e.g. one per model of a batched pass),
        each the mean over the other leading dimensions, instead of their mean.
    """
    _check_critic_outputs(pred_1, pred_2)
    pred_2 = pred_2.detach()
    phi_1 = cosine_similarities(pred_1, pred_2, eps) / temperature
    phi_2 = phi_1.detach().transpose(-1, -2)  # cos(P2, P1) is cos(P1, P2) transposed: one product, not two
    log_p1 = th.log_softmax(phi_1, dim=-1)
    log_p2 = th.log_softmax(phi_2, dim=-1)
    return _mean((log_p1.exp() * (log_p1 - log_p2)).sum(dim=-1), per_first_axis)


def contrastive_loss(
    pred_1: th.Tensor, pred_2: th.Tensor, temperature: float = 1.0, eps: float = 1e-8, per_first_axis: bool = False
) -> th.Tensor:
    """
    Instance discrimination across the two models (ReLIC's and SimCLR's InfoNCE): the critic output of
    sample ``a`` by one model must be more similar to the other model's output for the same sample ``a``
    than for any other sample ``b``. Cross-entropy of ``softmax(cos(P1, P2) / temperature)`` rows (and of
    its transpose) against the diagonal, averaged over both directions. Gradients reach both inputs.

    :param pred_1: Critic outputs of one model, ``(..., n, k)``.
    :param pred_2: Critic outputs of the other model on the same samples, same shape.
    :param per_first_axis: As for :func:`invariance_loss`.
    """
    _check_critic_outputs(pred_1, pred_2)
    logits = cosine_similarities(pred_1, pred_2, eps) / temperature
    diagonal = th.diagonal(logits, dim1=-2, dim2=-1)
    rows = th.logsumexp(logits, dim=-1) - diagonal
    columns = th.logsumexp(logits, dim=-2) - diagonal
    return 0.5 * (_mean(rows, per_first_axis) + _mean(columns, per_first_axis))


def variable_critic_input(predictions: th.Tensor, index: int) -> th.Tensor:
    """
    The critic's input for one state variable: ``[z[..., index], one_hot(index)]``, ``(..., 1 + obs_dim)``.

    :param predictions: Predicted states, ``(..., obs_dim)``.
    :param index: The state variable the invariance is taken on.
    """
    one_hot = th.zeros(predictions.shape[-1], dtype=predictions.dtype, device=predictions.device)
    one_hot[index] = 1.0
    return th.cat([predictions[..., index : index + 1], one_hot.expand(*predictions.shape[:-1], -1)], dim=-1)


def all_variables_critic_input(predictions: th.Tensor, indices: th.Tensor | None = None) -> th.Tensor:
    """
    The critic's input for several state variables at once: ``(k, ..., 1 + obs_dim)``, entry ``j`` being
    :func:`variable_critic_input` for ``index = indices[j]``, so one batched pass takes the term on all of them.

    :param predictions: Predicted states, ``(..., obs_dim)``.
    :param indices: The ``k`` variables (long tensor); every variable, in order, by default.
    """
    obs_dim = predictions.shape[-1]
    if indices is None:
        indices = th.arange(obs_dim, device=predictions.device)
    values = predictions.movedim(-1, 0)[indices].unsqueeze(-1)  # (k, ..., 1)
    one_hots = th.eye(obs_dim, dtype=predictions.dtype, device=predictions.device)[indices]
    one_hots = one_hots.view(len(indices), *([1] * (predictions.dim() - 1)), obs_dim).expand(*values.shape[:-1], obs_dim)
    return th.cat([values, one_hots], dim=-1)
