"""The SAC-SVG actor objective: value expansion through the learned world model, as one pure function."""

from collections.abc import Callable

import torch as th

from sb3_invariant_mbrl.learned_world_model import WorldModel
from sb3_invariant_mbrl.world_model.dynamics import RolloutPolicy

#: ``critic_value(observations, actions)``: what the actor maximizes at the last state, ``(batch,)`` or ``(batch, 1)``.
CriticValue = Callable[[th.Tensor, th.Tensor], th.Tensor]


def sac_actor_loss(log_prob: th.Tensor, min_q: th.Tensor, alpha: th.Tensor) -> th.Tensor:
    """SAC's actor loss ``mean(alpha * log pi(u|x) - min_i Q_i(x, u))``, exactly as SB3 computes it."""
    return (alpha * log_prob - min_q).mean()


def value_expansion_loss(
    actor: RolloutPolicy,
    critic_value: CriticValue,
    world_model: WorldModel,
    x0: th.Tensor,
    first_action: th.Tensor,
    first_log_prob: th.Tensor,
    horizon: int,
    alpha: th.Tensor,
    gamma: float,
) -> th.Tensor:
    """
    ``-mean(J) / H`` with ``J = sum_{t=0}^{H-1} gamma^t [w_t R_t - alpha log pi(u_t | x_t)]``.

    From real states ``x_0`` and reparameterized actions ``u_t ~ pi(.|x_t)``, the world model is rolled ``H - 1``
    steps with gradients flowing through the predicted states (:meth:`WorldModel.imagine`). ``R_t`` is the predicted
    reward for ``t < H - 1`` and ``R_{H-1}`` the critic's value at ``(x_{H-1}, u_{H-1})`` (SAC: ``min(Q1, Q2)`` of the
    online critic); ``w_t`` is the predicted probability of not having terminated before step ``t`` (``w_0 = 1``).
    With ``H = 1`` this is SAC's actor loss. (The reference multiplies the first continuation factor in twice; we do
    not.) The actor and the critic see observations, as on real data; the world model keeps its normalised space.

    :param actor: ``actor(observations) -> (u, log pi(u|x))``, reparameterized (SB3's ``actor.action_log_prob``).
    :param critic_value: The terminal value of an observation and action.
    :param world_model: The world model the expansion rolls through, with its reward and termination heads.
    :param x0: Real start observations, raw, ``(batch, obs_dim)``.
    :param first_action: ``u_0 ~ pi(.|x_0)``, reparameterized, ``(batch, action_dim)``.
    :param first_log_prob: ``log pi(u_0 | x_0)``, ``(batch,)``.
    :param horizon: ``H >= 1``: the number of actions in the expansion.
    :param alpha: Entropy temperature (detached).
    :param gamma: Discount factor.
    """
    if horizon < 1:
        raise ValueError(f"Value expansion needs a horizon of at least 1, got {horizon}.")
    imagined = world_model.imagine(x0, first_action, first_log_prob, horizon, actor)
    states, actions, log_probs = imagined.states, imagined.actions, imagined.log_probs
    objective = th.zeros_like(first_log_prob)
    not_terminated = th.ones_like(first_log_prob)
    for t in range(horizon):
        if t < horizon - 1:
            value = world_model.reward(states[t], actions[t])
        else:
            value = critic_value(world_model.denormalize(states[t]), actions[t]).reshape(-1)
        objective = objective + gamma**t * (not_terminated * value - alpha * log_probs[t])
        if t < horizon - 1:
            not_terminated = not_terminated * world_model.continuation(states[t], actions[t])
    return -objective.mean() / horizon
