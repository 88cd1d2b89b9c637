"""The candidate objectives J_1 .. J_H, the trust rules that weigh them, their diagnostics and the constructor option."""

import warnings

import numpy as np
import pytest
import torch as th

from sb3_invariant_mbrl import SACSVG, TQCSVG, InvariantSACSVG
from sb3_invariant_mbrl.algorithms.expansion_trust import (
    EXPANSION_TRUST,
    CandidateObjectives,
    DisagreementTrust,
    ExpansionTrust,
    InRangeTrust,
    ModelErrorTrust,
    make_expansion_trust,
)
from sb3_invariant_mbrl.algorithms.presets import DEFAULT_EXPANSION_TRUST
from sb3_invariant_mbrl.algorithms.value_expansion import (
    DIAGNOSTICS,
    candidate_objectives,
    out_of_range_share,
    sac_actor_loss,
    value_expansion,
    weighted_loss,
    with_model_ensemble,
)
from sb3_invariant_mbrl.buffers import TransitionWindows
from tests.conftest import experiment_manager, tiny_sac_svg_kwargs
from tests.test_tqc_svg import tiny as tiny_tqc
from tests.test_value_expansion import AddActionDynamics, ToyTrainer, constant_policy, toy_world_model

GAMMA, ALPHA = 0.5, 0.1


class OneHotAt(ExpansionTrust):
    """All weight on one candidate (``h = at``; the last one for ``at=None``)."""

    name = "one_hot"

    def __init__(self, at: int | None = None) -> None:
        self.at = at

    def weights(self, candidates: CandidateObjectives) -> th.Tensor:
        weights = th.zeros_like(candidates.objectives)
        weights[:, -1 if self.at is None else self.at - 1] = 1.0
        return weights


def offset_critics(*offsets):
    """Members ``Q_k(x, u) = 10 x + offsets[k](x)`` (default: 10 x and 12 x); the actor's value is their min (SAC's)."""
    offsets = offsets or (lambda x: 0 * x, lambda x: 2 * x)

    def critic_ensemble(observations, actions):
        x = observations.sum(-1, keepdim=True)
        members = th.cat([10.0 * x + offset(x) for offset in offsets], dim=1)
        return members.min(dim=1, keepdim=True).values, members

    return critic_ensemble


def toy_arguments(x0, horizon: int, critic_ensemble=None, first_action: float = 0.5, world_model=None, actor=None):
    """The arguments of ``value_expansion`` on the toy world model of ``tests/test_value_expansion.py``."""
    x0 = x0 if isinstance(x0, th.Tensor) else th.tensor(x0).reshape(-1, 1)
    ensemble = critic_ensemble or offset_critics()
    return dict(
        actor=actor or constant_policy,
        critic_value=lambda x, u: ensemble(x, u)[0],
        world_model=world_model or toy_world_model(),
        x0=x0,
        first_action=th.full_like(x0, first_action),
        first_log_prob=th.full((x0.shape[0],), -1.0),
        horizon=horizon,
        alpha=th.tensor(ALPHA),
        gamma=GAMMA,
    ), ensemble


def toy_expansion(x0, horizon: int, trust=None, **kwargs):
    arguments, ensemble = toy_arguments(x0, horizon, **kwargs)
    return value_expansion(**arguments, trust=trust, critic_ensemble=ensemble)


def toy_candidates(x0, horizon: int, **kwargs) -> CandidateObjectives:
    arguments, ensemble = toy_arguments(x0, horizon, **kwargs)
    world_model = arguments["world_model"]
    imagined = world_model.imagine(
        arguments["x0"], arguments["first_action"], arguments["first_log_prob"], horizon, arguments["actor"]
    )
    return candidate_objectives(imagined, world_model, ensemble, arguments["alpha"], GAMMA)


# ---------------------------------------------------------------- the candidate objectives, by hand


def test_candidate_objectives_match_the_hand_computation():
    # the toy: x_{t+1} = x_t + u, u = 0.5, r = x + u, continuation 0.9, log pi = -1 then -2; from x0 = 1 the states
    # are 1, 1.5, 2; members 10 x and 12 x, the actor's value their min, 10 x
    # J_1 = Q(1) + 0.1                                         = 10.1
    # J_2 = (1.5 + 0.1) + 0.5 (0.9 Q(1.5) + 0.2)                = 1.6 + 6.85 = 8.45
    # J_3 = 1.6 + 0.5 (0.9 * 2 + 0.2) + 0.25 (0.81 Q(2) + 0.2)  = 1.6 + 1.0 + 4.1 = 6.7
    candidates = toy_candidates([1.0], horizon=3)
    th.testing.assert_close(candidates.objectives, th.tensor([[10.1, 8.45, 6.7]]))
    # the second member, 12 x: 12.1; 1.6 + 0.5 (0.9 * 18 + 0.2); 2.6 + 0.25 (0.81 * 24 + 0.2)
    th.testing.assert_close(candidates.member_objectives[0, :, 1], th.tensor([12.1, 1.6 + 8.2, 2.6 + 4.91]))
    th.testing.assert_close(candidates.member_objectives[..., 0], candidates.objectives)
    # the reward terms of each J_h, and its critic term gamma^{h-1} c_{h-1} Q
    th.testing.assert_close(candidates.model_terms, th.tensor([[0.0, 1.5, 1.5 + 0.5 * 0.9 * 2.0]]))
    th.testing.assert_close(candidates.critic_terms, th.tensor([[10.0, 0.5 * 0.9 * 15.0, 0.25 * 0.81 * 20.0]]))


def test_j1_is_sacs_objective_and_one_hot_at_h_is_the_last_state_loss_gradient_included():
    x0 = th.tensor([[1.0], [2.0], [-0.5]])
    q0 = th.minimum(10.0 * x0, 12.0 * x0).reshape(-1)
    sac = sac_actor_loss(th.full((3,), -1.0), q0, th.tensor(ALPHA))
    candidates = toy_candidates(x0, horizon=3)
    th.testing.assert_close(weighted_loss(candidates.objectives, th.tensor([[1.0, 0.0, 0.0]]).expand(3, 3)), sac)
    th.testing.assert_close(toy_expansion(x0, 3, trust=OneHotAt(1)).loss, sac)
    # the trust path with all weight on J_H is the loss without a rule (the last-state path), and so is its gradient
    starts = [x0.clone().requires_grad_() for _ in range(2)]
    arguments, _ = toy_arguments(starts[0], 3)
    last_state = value_expansion(**arguments).loss
    with_rule = toy_expansion(starts[1], 3, trust=OneHotAt()).loss
    th.testing.assert_close(with_rule, last_state, rtol=1e-6, atol=0)
    last_state.backward()
    with_rule.backward()
    th.testing.assert_close(starts[1].grad, starts[0].grad, rtol=1e-6, atol=0)


def test_one_hot_at_h_is_the_last_state_loss_on_sacsvg_and_tqcsvg():
    for model in (
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=4)),
        TQCSVG("Pendulum-v1", **tiny_tqc(horizon=4)),
    ):
        model.learn(150)
        data = model.replay_buffer.sample(64)
        losses = []
        for rule in (None, OneHotAt()):
            model.expansion_trust_rule = rule
            th.manual_seed(3)  # the same actions in both rollouts
            actions, log_prob = model.actor.action_log_prob(data.observations)
            losses.append(model._value_expansion(data.observations, actions, log_prob, th.tensor(0.2))[0])
        th.testing.assert_close(losses[1], losses[0], rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------- the rules


def test_disagreement_weights_by_hand_when_the_critics_differ_by_a_constant():
    # members 10 x and 10 x + 4: Var_k J^k_h = gamma^{2(h-1)} c_{h-1}^2 * 8, so w is proportional to
    # 1, 1 / (0.25 * 0.81), 1 / (0.0625 * 0.6561): most weight on H
    candidates = toy_candidates([1.0, 2.0], 3, critic_ensemble=offset_critics(lambda x: 0 * x, lambda x: 0 * x + 4.0))
    weights = DisagreementTrust(eps=1e-9).weights(candidates)
    precision = th.tensor([1.0, 1 / (0.25 * 0.81), 1 / (0.0625 * 0.6561)])
    th.testing.assert_close(weights, (precision / precision.sum()).expand(2, 3))
    assert weights[0, 2] > 0.8


def test_disagreement_moves_the_weight_to_h1_where_the_critics_disagree_on_imagined_states():
    # members 10 x and 10 x + 100 (x - x0)^2: they agree on the real state, not on the predicted ones
    candidates = toy_candidates([1.0], 3, critic_ensemble=offset_critics(lambda x: 0 * x, lambda x: 100 * (x - 1) ** 2))
    weights = DisagreementTrust().weights(candidates)
    assert weights[0, 0] > 0.999 and weights.sum().item() == pytest.approx(1.0)
    # the loss is then SAC's (J_1), to within the tiny weight left on the others
    loss = toy_expansion(
        [1.0], 3, trust=DisagreementTrust(), critic_ensemble=offset_critics(lambda x: 0 * x, lambda x: 100 * (x - 1) ** 2)
    ).loss
    assert loss.item() == pytest.approx(-10.1, rel=1e-3)


class ShiftedDynamics(AddActionDynamics):
    """x_{t+1} = x_t + u_t + 1: a second model that disagrees with the first on every prediction."""

    def step(self, states, actions, hidden):
        return states + actions + 1.0, hidden


class TwoModelTrainer(ToyTrainer):
    """The toy trainer with a second dynamics model beside the rolled one (as the invariant trainer's f and h)."""

    def _build(self):
        super()._build()
        self.model_h = ShiftedDynamics()

    def components(self):
        return {"model": self.model, "model_h": self.model_h}


def test_disagreement_with_include_models_adds_the_other_models_rollout():
    # identical critics (10 x twice), so only the models can disagree; the second model adds 1 per step: from x0 = 1
    # its states are 1, 2.5, 4, and J_2 = 1.6 + 0.5 (0.9 Q(2.5) + 0.2) = 12.95, J_3 = 1.6 + 0.5 (0.9 * 3 + 0.2) +
    # 0.25 (0.81 Q(4) + 0.2) = 11.2, against the first model's 8.45 and 6.7: members (a, a, b, b) with b - a = 4.5
    two_models = toy_world_model(trainer=TwoModelTrainer())
    same_critics = offset_critics(lambda x: 0 * x, lambda x: 0 * x)
    arguments, ensemble = toy_arguments([1.0], 3, critic_ensemble=same_critics, world_model=two_models)
    imagined = two_models.imagine(arguments["x0"], arguments["first_action"], arguments["first_log_prob"], 3, constant_policy)
    candidates = candidate_objectives(imagined, two_models, ensemble, arguments["alpha"], GAMMA)
    with th.no_grad():
        both = with_model_ensemble(candidates, imagined, two_models, ensemble, arguments["alpha"], GAMMA)
    th.testing.assert_close(
        both.member_objectives, th.tensor([[[10.1] * 4, [8.45, 8.45, 12.95, 12.95], [6.7, 6.7, 11.2, 11.2]]])
    )
    # unbiased variance of (a, a, b, b): 4 (4.5 / 2)^2 / 3 = 6.75 at h = 2, 3; 0 at h = 1
    precision = th.tensor([1 / 1e-6, 1 / (6.75 + 1e-6), 1 / (6.75 + 1e-6)])
    th.testing.assert_close(DisagreementTrust(eps=1e-6).weights(both), (precision / precision.sum()).unsqueeze(0))
    # through value_expansion: without include_models (or with one model) the identical critics weigh h uniformly
    for world_model, include, weight_on_h in (
        (two_models, True, (precision / precision.sum())[2].item()),
        (two_models, False, 1 / 3),
        (toy_world_model(), True, 1 / 3),
    ):
        arguments, ensemble = toy_arguments([1.0], 3, critic_ensemble=same_critics, world_model=world_model)
        trust = DisagreementTrust(eps=1e-6, include_models=include)
        diagnostics = value_expansion(**arguments, trust=trust, critic_ensemble=ensemble).diagnostics
        assert diagnostics["expansion_trust_weight"].item() == pytest.approx(weight_on_h, rel=1e-4)


def test_disagreement_needs_an_ensemble():
    one_member = toy_candidates([1.0], 3, critic_ensemble=offset_critics(lambda x: 0 * x))
    with pytest.raises(ValueError, match="at least 2 members"):
        DisagreementTrust().weights(one_member)


def test_in_range_truncates_at_the_first_out_of_range_prediction_per_sample():
    # identity normaliser, x_{t+1} = x_t + u, first action 1, then u = 1 below 5 and -3 from 5 on (the policy sees x):
    #   x0 = 1:    2, 3, 4                -> every prediction within 5: h = 4
    #   x0 = 3.5:  4.5, 5.5, 2.5          -> x1 in, x2 out: h = 2
    #   x0 = 4:    5, 2, 3 (5 is in range) -> h = 4
    #   x0 = 4.5:  5.5, 2.5, 3.5          -> x1 out (x2, x3 back in do not count): h = 1
    def policy(observations):
        actions = th.where(observations < 5.0, 1.0, -3.0)
        return actions, th.full((observations.shape[0],), -2.0)

    x0 = [1.0, 3.5, 4.0, 4.5]
    candidates = toy_candidates(x0, 4, first_action=1.0, actor=policy)
    weights = InRangeTrust(bound=5.0).weights(candidates)
    th.testing.assert_close(weights, th.nn.functional.one_hot(th.tensor([3, 1, 3, 0]), 4).float())
    expansion = toy_expansion(x0, 4, trust=InRangeTrust(5.0), first_action=1.0, actor=policy)
    chosen = candidates.objectives[th.arange(4), th.tensor([3, 1, 3, 0])] / th.tensor([4.0, 2.0, 4.0, 1.0])
    th.testing.assert_close(expansion.loss, -chosen.mean())
    # a smaller bound truncates earlier; a NaN state is out of range
    th.testing.assert_close(InRangeTrust(bound=2.5).weights(candidates).argmax(dim=1), th.tensor([1, 0, 0, 0]))
    candidates.states[2, 0, 0] = float("nan")
    assert InRangeTrust(bound=5.0).weights(candidates).argmax(dim=1)[0] == 1
    # the diagnostic counts the same states: x2 of sample 1, x1 of sample 4, and the NaN, of 12 predictions
    assert out_of_range_share(candidates.states, 5.0).item() == pytest.approx(3 / 12)


def hand_windows(jumps: tuple[float, float, float]) -> TransitionWindows:
    """One window of 3 transitions from x0 = 0 under u = 0.5, the true state jumping by ``jumps`` beyond the toy's x + u."""
    states = [0.0]
    for jump in jumps:
        states.append(states[-1] + 0.5 + jump)
    return TransitionWindows(th.tensor(states).reshape(4, 1, 1), th.full((3, 1, 1), 0.5), th.zeros(3, 1), th.zeros(3, 1))


def test_error_rule_trusts_the_steps_whose_measured_error_is_within_the_tolerance():
    # the toy predicts 0.5, 1.0, 1.5; the truth 0.5, 1.2, 2.7: k-step errors 0, 0.04, 1.44 (identity normaliser)
    world_model = toy_world_model()
    asked = []

    def recent_windows(rows, length, at_most):
        asked.append((rows, length, at_most))
        return hand_windows((0.0, 0.2, 1.0))

    for tolerance, trusted in ((0.1, 3), (0.01, 2), (0.0, 2), (2.0, 4)):
        rule = ModelErrorTrust(tolerance=tolerance, newest=500, max_windows=64)
        rule.refresh(5000, 4, world_model, recent_windows)
        assert rule.trusted_horizon == trusted, tolerance
    np.testing.assert_allclose(rule.errors, [0.0, 0.04, 1.44], atol=1e-6)
    assert asked[-1] == (500, 3, 64)
    weights = rule.weights(toy_candidates([1.0, 2.0], 4))
    th.testing.assert_close(weights, th.tensor([[0.0, 0.0, 0.0, 1.0]] * 2))
    # measured again only every refresh_every env steps; no window at all: the critic alone
    rule = ModelErrorTrust(tolerance=0.1, refresh_every=1000)
    rule.refresh(5000, 4, world_model, recent_windows)
    rule.refresh(5999, 4, world_model, lambda *args: hand_windows((0.0, 0.0, 0.0)))
    assert rule.trusted_horizon == 3
    rule.refresh(6000, 4, world_model, lambda *args: hand_windows((0.0, 0.0, 0.0)))
    assert rule.trusted_horizon == 4
    rule.refresh(7000, 4, world_model, lambda *args: None)
    assert rule.trusted_horizon == 1 and rule.errors is None
    assert ModelErrorTrust().weights(toy_candidates([1.0], 3)).tolist() == [[1.0, 0.0, 0.0]]  # before any measurement


def test_the_algorithm_measures_the_error_rule_on_its_newest_windows():
    sac = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    sac.learn(300)  # Pendulum's episodes last 200 steps: rows 250..299 are one episode
    windows = sac._recent_windows(50, 2, 1000)
    assert windows.batch_size == 49
    th.testing.assert_close(windows.observations[0, 0], th.as_tensor(sac.replay_buffer.observations[250, 0]))
    assert sac._recent_windows(50, 2, 10).batch_size == 10 and sac._recent_windows(1, 2, 10) is None
    for tolerance, horizon in ((1e9, 3.0), (0.0, 1.0)):
        model = SACSVG(
            "Pendulum-v1", **tiny_sac_svg_kwargs(expansion_trust="error", expansion_trust_kwargs=dict(tolerance=tolerance))
        )
        model.learn(200)
        assert model.logger.name_to_value["train/expansion_effective_horizon"] == horizon
        assert model.expansion_trust_rule.errors.shape == (2,)


# ---------------------------------------------------------------- diagnostics


def test_diagnostics_by_hand_without_and_with_a_rule():
    # x0 = 1: predicted 1.5, 2 (in range); x0 = 4.2: predicted 4.7, 5.2 (the second beyond 5)
    plain = toy_expansion([1.0, 4.2], 3).diagnostics
    assert set(plain) == set(DIAGNOSTICS)
    # without a rule, J_3 for both: reward terms 1.5 + 0.45 * 2 = 2.4 and 4.7 + 0.45 * 5.2 = 7.04; critic terms
    # 0.25 * 0.81 * Q(2) = 4.05 and 0.25 * 0.81 * Q(5.2) = 10.53
    model, critic = (2.4 + 7.04) / 2, (4.05 + 10.53) / 2
    expected = dict(
        expansion_trust_weight=1.0,
        expansion_effective_horizon=3.0,
        expansion_model_share=model / (model + critic),
        expansion_out_of_range=0.25,
    )
    assert {key: value.item() for key, value in plain.items()} == pytest.approx(expected)
    # in_range: the second sample is truncated at h = 2: reward term 4.7, critic term 0.45 * Q(4.7) = 21.15
    ruled = toy_expansion([1.0, 4.2], 3, trust=InRangeTrust(5.0)).diagnostics
    model, critic = (2.4 + 4.7) / 2, (4.05 + 21.15) / 2
    expected.update(
        expansion_trust_weight=0.5, expansion_effective_horizon=2.5, expansion_model_share=model / (model + critic)
    )
    assert {key: value.item() for key, value in ruled.items()} == pytest.approx(expected)


def test_train_logs_the_mean_of_each_steps_diagnostics():
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(gradient_steps=2, expansion_trust="disagreement"))
    seen = []
    original = model._value_expansion

    def recording(*args):
        loss, diagnostics = original(*args)
        seen.append({key: value.item() for key, value in diagnostics.items()})
        return loss, diagnostics

    model._value_expansion = recording
    model.learn(130)
    logged = model.logger.name_to_value
    last_call = seen[-2:]  # the last train() call's two gradient steps
    for key in DIAGNOSTICS:
        assert logged[f"train/{key}"] == pytest.approx(np.mean([step[key] for step in last_call]), rel=1e-6), key
    assert last_call[0] != last_call[1]


# ---------------------------------------------------------------- the algorithms


@pytest.mark.parametrize(
    "cls, rule, kwargs",
    [
        (SACSVG, None, {}),
        (SACSVG, "disagreement", {}),
        (SACSVG, "in_range", dict(bound=0.5)),
        (SACSVG, "error", dict(tolerance=1e-4)),
        (TQCSVG, "disagreement", {}),
        (TQCSVG, "in_range", dict(bound=0.5)),
        (InvariantSACSVG, "in_range", dict(bound=0.5)),
        (InvariantSACSVG, "disagreement", dict(include_models=True)),
    ],
)
def test_agents_learn_with_each_rule_and_log_its_metrics(cls, rule, kwargs):
    make = tiny_tqc if cls is TQCSVG else tiny_sac_svg_kwargs
    extra = dict(model_trainer_kwargs=dict(critic_hidden=(16,), critic_output_dim=8)) if cls is InvariantSACSVG else {}
    model = cls("Pendulum-v1", **make(expansion_trust=rule, expansion_trust_kwargs=kwargs, **extra))
    model.learn(300)
    logged = model.logger.name_to_value
    for key in ("train/actor_loss", "train/critic_loss", *(f"train/{key}" for key in DIAGNOSTICS)):
        assert np.isfinite(logged[key]), key
    assert logged["train/value_expansion"] == 1.0 and sum(model.skipped_updates.values()) == 0
    weight, horizon = logged["train/expansion_trust_weight"], logged["train/expansion_effective_horizon"]
    assert 0.0 <= weight <= 1.0 and 1.0 <= horizon <= 3.0
    if rule is None:
        assert (weight, horizon) == (1.0, 3.0)
    else:  # the rule moved weight off J_H (with a bound of 0.5 std most predictions are out of range)
        assert weight < 1.0 and horizon < 3.0


def test_critic_members_are_each_q_network_and_each_tqc_critics_mean_quantile():
    sac = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    tqc = TQCSVG("Pendulum-v1", **tiny_tqc())
    observations, actions = th.randn(5, 3), th.rand(5, 1) * 2 - 1
    value, members = sac._critic_ensemble_values(observations, actions)
    q1, q2 = sac.critic(observations, actions)
    th.testing.assert_close(members, th.cat([q1, q2], dim=1))
    assert th.equal(value, th.minimum(q1, q2)) and th.equal(value, sac._actor_q_value(observations, actions))
    value, members = tqc._critic_ensemble_values(observations, actions)
    quantiles = tqc.critic(observations, actions)
    th.testing.assert_close(members, quantiles.mean(dim=2))
    th.testing.assert_close(value, quantiles.mean(dim=(1, 2)).reshape(-1, 1))


def test_save_and_load_keep_the_rule_and_a_load_may_override_it(tmp_path):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(expansion_trust="in_range", expansion_trust_kwargs=dict(bound=2.0)))
    model.learn(120)
    model.save(tmp_path / "model")
    loaded = SACSVG.load(tmp_path / "model", device="cpu")
    assert (loaded.expansion_trust, loaded.expansion_trust_kwargs) == ("in_range", dict(bound=2.0))
    assert isinstance(loaded.expansion_trust_rule, InRangeTrust) and loaded.expansion_trust_rule.out_of_range_bound == 2.0
    other = SACSVG.load(tmp_path / "model", device="cpu", expansion_trust="disagreement", expansion_trust_kwargs={})
    assert isinstance(other.expansion_trust_rule, DisagreementTrust)
    plain = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(expansion_trust=None))
    plain.save(tmp_path / "plain")
    loaded = SACSVG.load(tmp_path / "plain", device="cpu")  # a saved None stays None, not the presets' rule
    assert loaded.expansion_trust is None and loaded.expansion_trust_rule is None


@pytest.mark.parametrize("cls, tiny", [(SACSVG, tiny_sac_svg_kwargs), (TQCSVG, tiny_tqc)], ids=["SACSVG", "TQCSVG"])
@pytest.mark.parametrize("preset", ["paper", "cpu"])
def test_both_presets_default_to_the_chosen_rule_and_none_is_sac_svgs_expansion(cls, tiny, preset):
    assert DEFAULT_EXPANSION_TRUST == "in_range"  # issue 24's evidence chose it (research/expansion_trust.md)
    model = cls("Pendulum-v1", preset=preset, **tiny())
    assert model.expansion_trust == "in_range" and isinstance(model.expansion_trust_rule, InRangeTrust)
    literal = cls("Pendulum-v1", preset=preset, **tiny(expansion_trust=None))
    assert literal.expansion_trust is None and literal.expansion_trust_rule is None
    tuned = cls("Pendulum-v1", preset=preset, **tiny(expansion_trust_kwargs=dict(bound=0.5)))  # options of the default
    assert tuned.expansion_trust_rule.out_of_range_bound == 0.5
    for model in (tuned, literal):  # each preset's default acts in training: it cuts expansions that None keeps whole
        model.learn(300)
    assert tuned.logger.name_to_value["train/expansion_trust_weight"] < 1.0
    assert literal.logger.name_to_value["train/expansion_trust_weight"] == 1.0


@pytest.mark.parametrize(
    "rule, kwargs, message",
    [
        (
            "steve",
            None,
            r"Unknown expansion_trust 'steve'. Available: \['in_range'\] or None .* Research options \('disagreement', "
            r"'error'\) live in sb3_invariant_mbrl.research",
        ),
        ("error", dict(refresh_every=0), "refresh_every must be an integer >= 1"),
        (1, None, r"Unknown expansion_trust 1. Available: \[.in_range.\] or None"),
        ("in_range", dict(bound=-1.0), "bound must be > 0"),
        ("in_range", dict(eps=1.0), r"\['eps'\] are not options of 'in_range' \(its options: \['bound'\]\)"),
        (None, dict(bound=3.0), r"\['bound'\] need an expansion_trust rule"),
        ("in_range", dict(bound="5"), r"expansion_trust_kwargs bound must be > 0 \(a number, running std\), got '5'"),
        ("in_range", ["bound"], r"expansion_trust_kwargs must be a dict of options by name, .* got \['bound'\]"),
        ("in_range", dict(bound=float("nan")), "expansion_trust_kwargs bound must be > 0"),
        ("disagreement", dict(eps="1e-6"), "expansion_trust_kwargs eps must be > 0"),
        ("disagreement", dict(include_models=1), "expansion_trust_kwargs include_models must be True or False"),
        ("error", dict(tolerance=None), r"expansion_trust_kwargs tolerance must be >= 0 \(a number, squared running std\)"),
        ("error", dict(newest=2.5), "expansion_trust_kwargs newest must be an integer >= 1, got 2.5"),
        ("error", dict(max_windows=True), "expansion_trust_kwargs max_windows must be an integer >= 1, got True"),
    ],
)
def test_bad_options_are_one_line_errors(rule, kwargs, message):
    with pytest.raises(ValueError, match=message) as error:
        TQCSVG("Pendulum-v1", **tiny_tqc(expansion_trust=rule, expansion_trust_kwargs=kwargs))
    assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match=message):
        make_expansion_trust(rule, kwargs)


def test_disagreement_refuses_a_single_critic_at_construction():
    for cls, make in ((SACSVG, tiny_sac_svg_kwargs), (TQCSVG, tiny_tqc)):
        kwargs = make(expansion_trust="disagreement")
        kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "n_critics": 1}
        with pytest.raises(ValueError, match=r"at least 2 members, here 1 critic\(s\): use policy_kwargs n_critics >= 2"):
            cls("Pendulum-v1", **kwargs)
    kwargs = tiny_sac_svg_kwargs(expansion_trust="disagreement", expansion_trust_kwargs=dict(include_models=True))
    kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "n_critics": 1}
    with pytest.raises(ValueError, match=r"1 critic\(s\) and 1 dynamics model\(s\)"):
        SACSVG("Pendulum-v1", **kwargs)
    kwargs["model_trainer_kwargs"] = dict(critic_hidden=(16,), critic_output_dim=8)
    assert InvariantSACSVG("Pendulum-v1", **kwargs).critic.n_critics == 1  # f and h make 2 members


def test_include_models_with_one_dynamics_model_warns_and_with_two_does_not(recwarn):
    kwargs = tiny_sac_svg_kwargs(expansion_trust="disagreement", expansion_trust_kwargs=dict(include_models=True))
    for trainer in ("mle", "causal"):
        with pytest.warns(UserWarning, match="include_models=True has no effect: the trainer fits 1 dynamics model"):
            SACSVG("Pendulum-v1", model_trainer=trainer, **kwargs)
    recwarn.clear()
    InvariantSACSVG("Pendulum-v1", **kwargs, model_trainer_kwargs=dict(critic_hidden=(16,), critic_output_dim=8))
    assert not [w for w in recwarn if "include_models" in str(w.message)]


def test_every_option_of_every_rule_is_checked():
    """A new option of a trust rule cannot skip make_expansion_trust's checks: each has its entry in option_checks."""
    import inspect

    for rule in map(EXPANSION_TRUST.__getitem__, EXPANSION_TRUST.all_names()):  # the research shelf's too
        assert set(inspect.signature(rule.__init__).parameters) - {"self"} == set(rule.option_checks), rule.name


def test_a_rule_without_value_expansion_warns_only_when_passed():
    with pytest.warns(UserWarning, match="no effect with horizon=1"):
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=1, expansion_trust="in_range"))
    with warnings.catch_warnings(record=True) as caught:  # the presets' rule is not the user's doing
        warnings.simplefilter("always")
        model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=1))
    assert model.expansion_trust == "in_range"
    assert not [w for w in caught if "no effect with horizon" in str(w.message)]


def test_rl_zoo3_passes_the_option_from_the_hyperparameters(tmp_path):
    overrides = dict(buffer_size=1000, expansion_trust="in_range", expansion_trust_kwargs=dict(bound=3.0))
    manager = experiment_manager("tqc_svg", "Pendulum-v1", tmp_path, overrides)
    manager.read_hyperparameters()
    model, _saved = manager.setup_experiment()
    try:
        assert isinstance(model.expansion_trust_rule, InRangeTrust) and model.expansion_trust_rule.out_of_range_bound == 3.0
    finally:
        model.env.close()
