"""
The SAC-SVG actor objective: value expansion through the learned world model, as pure functions.

From one imagined rollout of ``H`` actions the expansion has ``H`` candidate objectives per sample,

``J_h = sum_{t=0}^{h-2} gamma^t (c_t r_t - alpha log pi_t) + gamma^{h-1} (c_{h-1} Q(x_{h-1}, u_{h-1}) - alpha log pi_{h-1})``

for ``h = 1 .. H``, with ``c_t`` the predicted probability of not having terminated before step ``t`` (``c_0 = 1``).
``J_1`` is SAC's actor objective, ``J_H`` SAC-SVG's. The actor's loss is ``-mean_b sum_h w_{b,h} J_{b,h} / h`` for
per-sample weights ``w`` (detached, summing to 1 over ``h``): without a trust rule ``w`` is one-hot at ``H`` and only
``J_H`` is computed (one critic evaluation, at the last state); a trust rule
(:mod:`~sb3_invariant_mbrl.algorithms.expansion_trust`) chooses ``w`` from every ``J_h``.
"""

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import torch as th

from sb3_invariant_mbrl.algorithms.expansion_trust import DEFAULT_OUT_OF_RANGE_BOUND, CandidateObjectives, ExpansionTrust
from sb3_invariant_mbrl.learned_world_model import Imagination, WorldModel
from sb3_invariant_mbrl.world_model.dynamics import RolloutPolicy

#: ``critic_value(observations, actions)``: what the actor maximizes at the last state, ``(batch,)`` or ``(batch, 1)``.
CriticValue = Callable[[th.Tensor, th.Tensor], th.Tensor]

#: ``critic_ensemble(observations, actions) -> (value, members)``: from one critic evaluation, the actor's value
#: ``(batch, 1)`` (SAC: the min of its Q-networks) and each ensemble member's value ``(batch, k)``.
CriticEnsemble = Callable[[th.Tensor, th.Tensor], tuple[th.Tensor, th.Tensor]]

#: The diagnostics :func:`value_expansion` returns (logged as ``train/<key>``), see ``docs/expansion_trust.md``.
DIAGNOSTICS = (
    "expansion_trust_weight",
    "expansion_effective_horizon",
    "expansion_model_share",
    "expansion_out_of_range",
)


@dataclass
class ValueExpansion:
    """
    The actor's loss and its diagnostics, each a 0-d tensor computed without gradients.

    :param loss: ``-mean_b sum_h w_{b,h} J_{b,h} / h``.
    :param diagnostics: By the names of :data:`DIAGNOSTICS`.
    """

    loss: th.Tensor
    diagnostics: dict[str, th.Tensor]


def sac_actor_loss(log_prob: th.Tensor, min_q: th.Tensor, alpha: th.Tensor) -> th.Tensor:
    """SAC's actor loss ``mean(alpha * log pi(u|x) - min_i Q_i(x, u))``, exactly as SB3 computes it."""
    return (alpha * log_prob - min_q).mean()


def out_of_range_share(states: th.Tensor, bound: float) -> th.Tensor:
    """
    The share of predicted states ``states[1:]`` (normalised) with any coordinate beyond ``bound`` or NaN (as the
    ``"in_range"`` rule counts them); 0 without any.
    """
    predicted = states[1:]
    if predicted.shape[0] == 0:
        return states.new_zeros(())
    return (~(predicted.abs() <= bound).all(dim=-1)).float().mean()


def model_share(model_terms: th.Tensor, critic_terms: th.Tensor) -> th.Tensor:
    """``mean|model| / (mean|model| + mean|critic|)`` over the batch (0 where both are 0)."""
    model_size, critic_size = model_terms.abs().mean(), critic_terms.abs().mean()
    return model_size / (model_size + critic_size).clamp_min(th.finfo(model_size.dtype).tiny)


def weighted_loss(objectives: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """``-mean_b sum_h w_{b,h} J_{b,h} / h`` for ``objectives`` and ``weights`` of shape ``(batch, H)``."""
    horizons = th.arange(1, objectives.shape[1] + 1, device=objectives.device, dtype=objectives.dtype)
    return -(weights * objectives / horizons).sum(dim=1).mean()


def _head_predictions(states: th.Tensor, flat_actions: th.Tensor, world_model: WorldModel) -> tuple[th.Tensor, th.Tensor]:
    """
    The reward and the one-step probability of not terminating that the heads predict at the first ``H - 1`` imagined
    steps, each ``(H - 1, batch)``, from one batch.

    :param states: The imagined states, normalised, ``(H, batch, obs_dim)`` with ``H >= 2``.
    :param flat_actions: The imagined actions stacked and flattened, ``(H * batch, action_dim)``.
    :param world_model: The world model whose heads predict.
    """
    horizon, batch, obs_dim = states.shape
    heads_states, heads_actions = states[:-1].reshape(-1, obs_dim), flat_actions[: (horizon - 1) * batch]
    rewards = world_model.reward(heads_states, heads_actions).reshape(horizon - 1, batch)
    steps_survived = world_model.continuation(heads_states, heads_actions).reshape(horizon - 1, batch)
    return rewards, steps_survived


def candidate_objectives(
    imagined: Imagination, world_model: WorldModel, critic_ensemble: CriticEnsemble, alpha: th.Tensor, gamma: float
) -> CandidateObjectives:
    """
    Every ``J_h``, ``h = 1 .. H``, of one imagined rollout: the critic is evaluated once on all ``H`` states (one
    batch), the reward and termination heads once on the first ``H - 1``.

    :param imagined: The rollout (:meth:`WorldModel.imagine`).
    :param world_model: Its world model, for the heads and the de-normalisation the critic needs.
    :param critic_ensemble: The actor's value and each member's (see :data:`CriticEnsemble`).
    :param alpha: Entropy temperature (detached).
    :param gamma: Discount factor.
    """
    states = imagined.states
    horizon, batch, obs_dim = states.shape
    actions, log_probs = th.stack(imagined.actions), th.stack(imagined.log_probs)
    flat_actions = actions.reshape(horizon * batch, -1)
    value, members = critic_ensemble(world_model.denormalize(states).reshape(horizon * batch, obs_dim), flat_actions)
    value, members = value.reshape(horizon, batch), members.reshape(horizon, batch, -1)
    discounts = gamma ** th.arange(horizon, device=states.device, dtype=states.dtype).unsqueeze(1)  # (H, 1)
    entropy = alpha * log_probs
    zeros = th.zeros_like(value[:1])
    if horizon > 1:
        rewards, steps_survived = _head_predictions(states, flat_actions, world_model)
        continuation = th.cat([th.ones_like(zeros), th.cumprod(steps_survived, dim=0)])
        reward_terms = discounts[:-1] * continuation[:-1] * rewards
        prefix = th.cat([zeros, th.cumsum(reward_terms - discounts[:-1] * entropy[:-1], dim=0)])
        model_terms = th.cat([zeros, th.cumsum(reward_terms, dim=0)])
    else:
        continuation, prefix, model_terms = th.ones_like(value), zeros, zeros
    critic_terms = discounts * continuation * value
    objectives = prefix + critic_terms - discounts * entropy
    member_objectives = (prefix - discounts * entropy).unsqueeze(-1) + (discounts * continuation).unsqueeze(-1) * members
    return CandidateObjectives(
        objectives=objectives.T,
        member_objectives=member_objectives.transpose(0, 1),
        model_terms=model_terms.T,
        critic_terms=critic_terms.T,
        states=states,
    )


def with_model_ensemble(
    candidates: CandidateObjectives,
    imagined: Imagination,
    world_model: WorldModel,
    critic_ensemble: CriticEnsemble,
    alpha: th.Tensor,
    gamma: float,
) -> CandidateObjectives:
    """
    ``candidates`` whose ``member_objectives`` also hold, for every dynamics model of the trainer other than the one
    rolled, the members' ``J_h`` along that model's open-loop rollout under the same actions (``k`` times the number
    of models in all). Call it without gradients.
    """
    rolled = world_model.dynamics
    others = [model for model in world_model.dynamics_models().values() if model is not rolled]
    if not others or len(imagined.actions) < 2:
        return candidates
    x0, actions = imagined.states[0], th.stack(imagined.actions[:-1])
    members = [candidates.member_objectives]
    for model in others:
        rollout = model.rollout(x0, actions.shape[0], actions=actions)
        alternative = Imagination(states=rollout.states, actions=imagined.actions, log_probs=imagined.log_probs)
        members.append(candidate_objectives(alternative, world_model, critic_ensemble, alpha, gamma).member_objectives)
    return dataclasses.replace(candidates, member_objectives=th.cat(members, dim=-1))


def value_expansion(
    actor: RolloutPolicy,
    critic_value: CriticValue,
    world_model: WorldModel,
    x0: th.Tensor,
    first_action: th.Tensor,
    first_log_prob: th.Tensor,
    horizon: int,
    alpha: th.Tensor,
    gamma: float,
    trust: ExpansionTrust | None = None,
    critic_ensemble: CriticEnsemble | None = None,
) -> ValueExpansion:
    """
    The actor's value-expansion loss ``-mean_b sum_h w_{b,h} J_{b,h} / h`` (see the module docstring) and its
    diagnostics.

    From real states ``x_0`` and reparameterized actions ``u_t ~ pi(.|x_t)``, the world model is rolled ``H - 1``
    steps with gradients flowing through the predicted states (:meth:`WorldModel.imagine`). ``r_t`` is the predicted
    reward; the critic's value (SAC: ``min(Q1, Q2)`` of the online critic) ends each ``J_h``. With ``H = 1`` this is
    SAC's actor loss. (The reference multiplies the first continuation factor in twice; we do not.) The actor and the
    critic see observations, as on real data; the world model keeps its normalised space.

    Without ``trust`` the weights are one-hot at ``H`` and only ``J_H`` is computed: ``-mean(J_H) / H``, the critic
    evaluated once, at the last state. With ``trust``, every ``J_h`` is computed (:func:`candidate_objectives`) and the
    rule chooses the weights.

    :param actor: ``actor(observations) -> (u, log pi(u|x))``, reparameterized (SB3's ``actor.action_log_prob``).
    :param critic_value: The terminal value of an observation and action (used without ``trust``).
    :param world_model: The world model the expansion rolls through, with its reward and termination heads.
    :param x0: Real start observations, raw, ``(batch, obs_dim)``.
    :param first_action: ``u_0 ~ pi(.|x_0)``, reparameterized, ``(batch, action_dim)``.
    :param first_log_prob: ``log pi(u_0 | x_0)``, ``(batch,)``.
    :param horizon: ``H >= 1``: the number of actions in the expansion.
    :param alpha: Entropy temperature (detached).
    :param gamma: Discount factor.
    :param trust: The rule that weighs the candidate objectives; None: all weight on ``J_H``.
    :param critic_ensemble: The actor's value and each ensemble member's from one evaluation (needed with ``trust``).
    """
    if horizon < 1:
        raise ValueError(f"Value expansion needs a horizon of at least 1, got {horizon}.")
    imagined = world_model.imagine(x0, first_action, first_log_prob, horizon, actor)
    bound = DEFAULT_OUT_OF_RANGE_BOUND if trust is None else trust.out_of_range_bound
    if trust is None:
        loss, model_terms, critic_terms = _last_state_expansion(imagined, critic_value, world_model, alpha, gamma)
        with th.no_grad():
            trust_weight, effective_horizon = th.ones_like(loss), th.full_like(loss, float(horizon))
    else:
        if critic_ensemble is None:
            raise ValueError("A trust rule needs critic_ensemble: the value of every critic ensemble member.")
        candidates = candidate_objectives(imagined, world_model, critic_ensemble, alpha, gamma)
        with th.no_grad():
            if trust.uses_model_ensemble:
                candidates = with_model_ensemble(candidates, imagined, world_model, critic_ensemble, alpha, gamma)
            weights = trust.weights(candidates).detach()
        loss = weighted_loss(candidates.objectives, weights)
        with th.no_grad():
            model_terms = (weights * candidates.model_terms).sum(dim=1)
            critic_terms = (weights * candidates.critic_terms).sum(dim=1)
            trust_weight = weights[:, -1].mean()
            effective_horizon = (weights * th.arange(1, horizon + 1, device=weights.device, dtype=weights.dtype)).sum(1).mean()
    with th.no_grad():
        diagnostics = dict(
            expansion_trust_weight=trust_weight,
            expansion_effective_horizon=effective_horizon,
            expansion_model_share=model_share(model_terms, critic_terms),
            expansion_out_of_range=out_of_range_share(imagined.states.detach(), bound),
        )
    return ValueExpansion(loss=loss, diagnostics=diagnostics)


def _last_state_expansion(
    imagined: Imagination, critic_value: CriticValue, world_model: WorldModel, alpha: th.Tensor, gamma: float
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """
    ``-mean(J_H) / H``, the critic evaluated at the last state only, and, detached, each sample's model terms
    ``sum_{t<H-1} gamma^t c_t r_t`` and critic term ``gamma^{H-1} c_{H-1} Q``.
    """
    # J_H as in candidate_objectives, rounded otherwise (gamma**t in double, products and sums step by step): computing
    # either through the other moves the MLE checksum's digests (docs/expansion_trust.md, "The candidate objectives").
    states, actions, log_probs = imagined.states, imagined.actions, imagined.log_probs
    horizon, batch, _ = states.shape
    objective = th.zeros_like(log_probs[0])
    not_terminated = th.ones_like(log_probs[0])
    model_terms = th.zeros_like(log_probs[0])
    if horizon > 1:
        rewards, steps_survived = _head_predictions(states, th.stack(actions).reshape(horizon * batch, -1), world_model)
        for t in range(horizon - 1):
            reward = not_terminated * rewards[t]
            objective = objective + gamma**t * (reward - alpha * log_probs[t])
            model_terms = model_terms + gamma**t * reward.detach()
            not_terminated = not_terminated * steps_survived[t]
    value = not_terminated * critic_value(world_model.denormalize(states[-1]), actions[-1]).reshape(-1)
    objective = objective + gamma ** (horizon - 1) * (value - alpha * log_probs[-1])
    return -objective.mean() / horizon, model_terms, gamma ** (horizon - 1) * value.detach()
