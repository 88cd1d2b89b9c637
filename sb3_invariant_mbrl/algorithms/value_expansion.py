"""The SAC-SVG actor objective: value expansion through the learned world model, as one pure function."""

from collections.abc import Callable

import torch as th

from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel, RolloutPolicy

StateActionFn = Callable[[th.Tensor, th.Tensor], th.Tensor]


def sac_actor_loss(log_prob: th.Tensor, min_q: th.Tensor, alpha: th.Tensor) -> th.Tensor:
    """SAC's actor loss ``mean(alpha * log pi(u|x) - min_i Q_i(x, u))``, exactly as SB3 computes it."""
    return (alpha * log_prob - min_q).mean()


def value_expansion_loss(
    x0: th.Tensor,
    first_action: th.Tensor,
    first_log_prob: th.Tensor,
    horizon: int,
    policy: RolloutPolicy,
    dynamics: DynamicsModel,
    reward_fn: StateActionFn,
    continuation_fn: StateActionFn,
    terminal_value_fn: StateActionFn,
    alpha: th.Tensor,
    gamma: float,
) -> th.Tensor:
    """
    ``-mean(J) / H`` with ``J = sum_{t=0}^{H-1} gamma^t [w_t R_t - alpha log pi(u_t | x_t)]``.

    From real (normalized) states ``x_0`` and reparameterized actions ``u_t ~ pi(.|x_t)``, the model is
    rolled ``H - 1`` steps with gradients flowing through the predicted states. ``R_t`` is the predicted
    reward for ``t < H - 1`` and ``R_{H-1} = min(Q1, Q2)(x_{H-1}, u_{H-1})`` of the online critic; ``w_t``
    is the probability of not having terminated before step ``t`` (``w_0 = 1``). With ``H = 1`` this is
    SAC's actor loss. (The reference multiplies the first continuation factor in twice; we do not.)

    :param x0: Real start states, normalized, ``(batch, obs_dim)``.
    :param first_action: ``u_0 ~ pi(.|x_0)``, reparameterized, ``(batch, action_dim)``.
    :param first_log_prob: ``log pi(u_0 | x_0)``, ``(batch,)``.
    :param horizon: ``H >= 1``: the number of actions in the expansion.
    :param policy: Samples ``(u_t, log pi(u_t|x_t))`` at a normalized predicted state, reparameterized.
    :param dynamics: The world model the expansion rolls through.
    :param reward_fn: Predicted reward of ``(x_t, u_t)``, ``(batch,)``.
    :param continuation_fn: Predicted probability of not terminating after ``(x_t, u_t)``, ``(batch,)``.
    :param terminal_value_fn: ``min(Q1, Q2)(x, u)`` of the online critic, ``(batch,)``.
    :param alpha: Entropy temperature (detached).
    :param gamma: Discount factor.
    """
    if horizon < 1:
        raise ValueError(f"Value expansion needs a horizon of at least 1, got {horizon}.")
    model_steps = horizon - 1
    rollout = dynamics.rollout(x0, model_steps, actions=first_action.unsqueeze(0), policy=policy)
    states = rollout.states  # x_0 .. x_{H-1}
    actions = [first_action] + list(rollout.actions[1:])  # u_0 .. u_{H-2}
    log_probs = [first_log_prob] + ([] if rollout.log_probs is None else list(rollout.log_probs))
    if model_steps > 0:
        last_action, last_log_prob = policy(states[-1])
        actions.append(last_action)
        log_probs.append(last_log_prob)

    objective = th.zeros_like(first_log_prob)
    not_terminated = th.ones_like(first_log_prob)
    for t in range(horizon):
        if t < horizon - 1:
            value = reward_fn(states[t], actions[t])
        else:
            value = terminal_value_fn(states[t], actions[t])
        objective = objective + gamma**t * (not_terminated * value - alpha * log_probs[t])
        if t < horizon - 1:
            not_terminated = not_terminated * continuation_fn(states[t], actions[t])
    return -objective.mean() / horizon
