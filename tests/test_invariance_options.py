"""The invariance term stays alive with the defaults, and each option of InvariantModelTrainer does what it says."""

import warnings

import numpy as np
import pytest
import torch as th
from test_invariant import OBS_DIM, linear_system, make_invariant, parameters_of, same

from sb3_invariant_mbrl.research.trainers import LITERAL_OPTIONS, LIVING_OPTIONS, LiteralInvariantModelTrainer
from sb3_invariant_mbrl.trainers import TRAINERS, InvariantModelTrainer
from sb3_invariant_mbrl.trainers.critics import CRITIC_UPDATES
from sb3_invariant_mbrl.trainers.losses import (
    all_variables_critic_input,
    contrastive_loss,
    invariance_loss,
    multistep_mse,
    variable_critic_input,
)

#: A living configuration for the option tests (the defaults keep the pseudocode's inert term, by evidence).
RELIC = dict(critic_update="relic", temperature=0.1, target_grad_ratio=0.1, variables="all")


def living(**kwargs) -> InvariantModelTrainer:
    return make_invariant(literal=False, **{**RELIC, **kwargs})


def run(trainer: InvariantModelTrainer, n_updates: int, seed: int = 0) -> dict[str, float]:
    th.manual_seed(seed)
    sample = linear_system()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(n_updates):
            trainer.update(sample)
    return trainer.diagnostics


# ---------------------------------------------------------------------- alive vs collapsed


@pytest.mark.parametrize("options", [RELIC, LIVING_OPTIONS], ids=["relic", "living_options"])
def test_living_options_keep_the_term_alive_after_hundreds_of_updates(options):
    diagnostics = run(make_invariant(literal=False, **options), 300)
    assert diagnostics["invariance_grad_ratio"] >= 1e-2
    assert diagnostics["invariance_raw_grad_ratio"] >= 1e-2  # not only held up by a huge weight
    assert diagnostics["critic_similarity_spread"] >= 0.03


def test_default_term_is_the_pseudocodes_and_is_flagged_inert():
    trainer = make_invariant(literal=False, inert_patience=5)
    assert (trainer.critic_update, trainer.temperature, trainer.target_grad_ratio, trainer.variables) == (
        "literal",
        1.0,
        None,
        "random",
    )
    assert trainer.update_models == "both"  # the one change to the pseudocode: equal update counts
    with pytest.warns(RuntimeWarning, match="inert"):
        th.manual_seed(0)
        sample = linear_system()
        for _ in range(300):
            trainer.update(sample)


def test_literal_pseudocode_critic_collapses_and_the_term_goes_inert():
    trainer = make_invariant(literal=True, diagnostics_every=1)
    start = run(trainer, 1)["critic_similarity_spread"]
    end = run(trainer, 299, seed=1)
    assert end["critic_similarity_spread"] < start / 5
    assert end["invariance_grad_ratio"] < 2e-3


def test_inert_term_warns_once():
    trainer = make_invariant(literal=True, inert_patience=3, inert_threshold=1.0)  # every measurement counts as inert
    sample = linear_system()
    th.manual_seed(0)
    with pytest.warns(RuntimeWarning, match="inert") as record:
        for _ in range(60):
            trainer.update(sample)
    assert sum("inert" in str(w.message) for w in record) == 1


def test_no_inert_warning_when_alive():
    trainer = living(inert_patience=3)
    sample = linear_system()
    th.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(60):
            trainer.update(sample)


# ---------------------------------------------------------------------- diagnostics and strength


def test_grad_ratio_measured_on_the_stepped_model_matches_an_independent_computation():
    trainer = living(target_grad_ratio=None, invariance_weight=0.5)
    th.manual_seed(3)
    windows = linear_system()(32)
    model, other = trainer.model_f, trainer.model_h
    x0, actions, targets = windows.observations[0], windows.actions, windows.observations[1:]
    predicted = model.rollout(x0, windows.length, actions=actions, detach_feedback=True).states[1:]
    with th.no_grad():
        other_predicted = other.rollout(x0, windows.length, actions=actions).states[1:]
    network = trainer.critic
    inv = invariance_loss(
        network(all_variables_critic_input(predicted)),
        network(all_variables_critic_input(other_predicted)),
        trainer.temperature,
    )
    params = list(model.parameters())
    norm = lambda loss: th.sqrt(sum((g**2).sum() for g in th.autograd.grad(loss, params, retain_graph=True)))  # noqa: E731
    expected = float(norm(inv) / norm(multistep_mse(predicted, targets)))
    trainer.update(lambda batch_size: windows)
    assert trainer.diagnostics["invariance_raw_grad_ratio"] == pytest.approx(expected, rel=1e-4)
    assert trainer.diagnostics["invariance_grad_ratio"] == pytest.approx(0.5 * expected, rel=1e-4)


def test_target_grad_ratio_sets_the_weight_and_respects_the_cap():
    trainer = living(target_grad_ratio=0.2, diagnostics_every=1)
    diagnostics = run(trainer, 5)
    assert diagnostics["invariance_weight"] == pytest.approx(0.2 / diagnostics["invariance_raw_grad_ratio"])
    assert trainer.weight == diagnostics["invariance_weight"]
    capped = run(living(target_grad_ratio=1e6, max_invariance_weight=3.0), 1)
    assert capped["invariance_weight"] == 3.0 and capped["invariance_grad_ratio"] < 1e6


def test_logged_grad_ratio_is_measured_with_the_stale_weight_not_the_re_chosen_one():
    # between measurements the chosen weight goes stale: the logged ratio must show it, not the target it is reset to
    trainer = living(target_grad_ratio=1.0, diagnostics_every=5)
    sample = linear_system()
    th.manual_seed(0)
    measured = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(60):
            weight_in_use = trainer.weight
            if "invariance_grad_ratio" in trainer.update(sample):
                measured.append((weight_in_use, dict(trainer.diagnostics)))
    later = measured[1:]  # the first measurement sees the constructor's weight, never chosen
    for weight_in_use, diagnostics in later:
        assert diagnostics["invariance_grad_ratio"] == pytest.approx(weight_in_use * diagnostics["invariance_raw_grad_ratio"])
        assert diagnostics["invariance_weight"] == pytest.approx(1.0 / diagnostics["invariance_raw_grad_ratio"])
    ratios = np.array([diagnostics["invariance_grad_ratio"] for _, diagnostics in later])
    assert np.abs(ratios - 1.0).max() > 0.05  # the stale weight misses the target somewhere
    chosen = [diagnostics["invariance_weight"] for _, diagnostics in measured]
    last = measured[-1][1]
    assert (last["invariance_weight_min"], last["invariance_weight_max"]) == (min(chosen[-10:]), max(chosen[-10:]))
    assert last["invariance_weight_min"] < last["invariance_weight_max"]
    resumed = living(target_grad_ratio=1.0, diagnostics_every=5)  # the range travels with a saved trainer
    resumed.load_state_dict(trainer.state_dict())
    assert list(resumed.recent_weights) == list(trainer.recent_weights) and resumed.weight == trainer.weight


def test_diagnostics_measured_every_n_updates():
    trainer = make_invariant(literal=False, diagnostics_every=4)
    sample = linear_system()
    th.manual_seed(0)
    measured = ["invariance_grad_ratio" in trainer.update(sample) for _ in range(8)]
    assert measured == [True, False, False, False, True, False, False, False]


def test_warmup_is_mle_only_then_the_term_acts():
    options = dict(critic_update="frozen")
    warm = living(warmup_updates=4, **options)
    plain = living(target_grad_ratio=None, invariance_weight=0.0, **options)
    plain.load_state_dict(warm.state_dict())
    plain.n_updates = 0
    run(warm, 4, seed=5)
    run(plain, 4, seed=5)
    assert same(parameters_of(warm.model_f), plain.model_f) and warm.diagnostics["invariance_weight"] == 0.0
    run(warm, 1, seed=6)
    run(plain, 1, seed=6)
    assert not same(parameters_of(warm.model_f), plain.model_f)


# ---------------------------------------------------------------------- critic rules


def test_frozen_critic_never_changes_but_the_models_learn():
    trainer = living(critic_update="frozen")
    critic, model = parameters_of(trainer.critic), parameters_of(trainer.model_f)
    run(trainer, 5)
    assert same(critic, trainer.critic) and not same(model, trainer.model_f)


def test_ema_critic_measures_through_a_moving_average():
    trainer = living(critic_update="ema", critic_momentum=0.9, update_models="random")  # one step per update
    target = trainer.critic_rule.target
    start = parameters_of(target)
    assert same(start, trainer.critic)
    run(trainer, 1)
    online = parameters_of(trainer.critic)
    for before, moved, new in zip(start, target.parameters(), online):
        assert th.allclose(moved, 0.9 * before + 0.1 * new, atol=1e-6)
    assert not same(start, target) and not same(online, target)
    assert set(trainer.state_dict()) >= {"critic", "critic_target"}


def test_relic_critic_is_trained_by_the_contrastive_loss():
    trainer = living(target_grad_ratio=None, invariance_weight=0.0)
    critic = parameters_of(trainer.critic)
    metrics = trainer.update(linear_system())
    assert "invariance_critic_loss" in metrics and not same(critic, trainer.critic)  # lambda = 0: only InfoNCE moved g


def test_contrastive_loss_hand_values():
    same_pairs = th.tensor([[1.0, 0.0], [0.0, 1.0]])
    # cos = identity matrix: each row's loss is log(e + 1) - 1, both directions alike
    assert contrastive_loss(same_pairs, same_pairs).item() == pytest.approx(np.log(np.e + 1) - 1, rel=1e-6)
    swapped = same_pairs.flip(0)
    assert contrastive_loss(same_pairs, swapped, temperature=0.5).item() == pytest.approx(np.log(np.exp(2) + 1), rel=1e-6)


def test_all_variables_input_stacks_each_variable():
    predictions = th.randn(3, 5, OBS_DIM)
    stacked = all_variables_critic_input(predictions)
    assert stacked.shape == (OBS_DIM, 3, 5, 1 + OBS_DIM)
    for i in range(OBS_DIM):
        assert th.equal(stacked[i], variable_critic_input(predictions, i))


def test_integer_variables_draw_that_many_distinct_variables_per_step():
    trainer = living(variables=2)
    th.manual_seed(0)
    draws = [trainer.draw_variables() for _ in range(20)]
    assert all(len(d) == 2 and len(set(d.tolist())) == 2 for d in draws)
    assert len({tuple(d.tolist()) for d in draws}) > 1  # random, not a fixed pair
    assert th.equal(living(variables=9).draw_variables(), th.arange(OBS_DIM))  # k >= obs_dim: all
    predictions = th.randn(3, 5, OBS_DIM)
    assert trainer.critic_inputs(predictions, draws[0]).shape == (2, 3, 5, 1 + OBS_DIM)


def test_temperature_divides_the_similarities():
    pred_1, pred_2 = th.randn(6, 4), th.randn(6, 4)
    doubled = invariance_loss(2 * pred_1, pred_2, temperature=0.5)
    assert doubled.item() != pytest.approx(invariance_loss(pred_1, pred_2).item())
    # scaling inputs does not change cosines, so only the temperature matters: tau = 0.5 equals cosines times 2
    unit = lambda p: p / p.norm(dim=-1, keepdim=True)  # noqa: E731
    phi_1, phi_2 = 2 * unit(pred_1) @ unit(pred_2).T, 2 * unit(pred_2) @ unit(pred_1).T
    expected = (phi_1.softmax(-1) * (phi_1.log_softmax(-1) - phi_2.log_softmax(-1))).sum(-1).mean()
    assert doubled.item() == pytest.approx(expected.item(), rel=1e-5)


# ---------------------------------------------------------------------- update schedule


def test_both_schedule_steps_each_model_on_its_own_minibatch_every_update():
    trainer = make_invariant(literal=False)
    assert trainer.model_steps_per_update == 1.0
    seen = []
    sample = linear_system()

    def recording(batch_size):
        windows = sample(batch_size)
        seen.append(windows.observations[0].clone())
        return windows

    for _ in range(3):
        before = {name: parameters_of(model) for name, model in (("f", trainer.model_f), ("h", trainer.model_h))}
        metrics = trainer.update(recording)
        assert not same(before["f"], trainer.model_f) and not same(before["h"], trainer.model_h)
        assert {"model_loss_f", "model_loss_h"} <= set(metrics)
    assert len(seen) == 6 and not th.equal(seen[0], seen[1])


def test_both_schedule_reports_each_models_loss_on_its_own_minibatch_before_its_step():
    import copy

    trainer = make_invariant(literal=False)
    sample, batches = linear_system(), []

    def recording(batch_size):
        batches.append(sample(batch_size))
        return batches[-1]

    trainer.update(recording)  # one update to move off the initial weights
    batches.clear()
    before = {"f": copy.deepcopy(trainer.model_f), "h": copy.deepcopy(trainer.model_h)}
    metrics = trainer.update(recording)
    for name, windows in zip(("f", "h"), batches):  # f steps on the first minibatch, h on the second
        with th.no_grad():
            predicted = (
                before[name]
                .rollout(
                    windows.observations[0], windows.length, actions=windows.actions, detach_feedback=trainer.detach_feedback
                )
                .states[1:]
            )
        assert metrics[f"model_loss_{name}"] == pytest.approx(
            multistep_mse(predicted, windows.observations[1:]).item(), rel=1e-5
        )


def test_literal_trainer_fixes_the_pseudocode_options():
    trainer = LiteralInvariantModelTrainer(temperature=0.5)
    assert TRAINERS["invariant_literal"] is LiteralInvariantModelTrainer
    for name, value in LITERAL_OPTIONS.items():
        if name != "temperature":
            assert getattr(trainer, name) == value
    assert trainer.temperature == 0.5 and trainer.model_steps_per_update == 0.5
    assert set(CRITIC_UPDATES.all_names()) == {"literal", "relic", "frozen", "ema"}


def test_living_trainer_name_fixes_the_living_options_and_saves_under_its_name(tmp_path, tiny_kwargs):
    from sb3_invariant_mbrl import SACSVG

    trainer = TRAINERS["invariant_living"](variables=2)
    for name, value in LIVING_OPTIONS.items():
        assert getattr(trainer, name) == (2 if name == "variables" else value)
    model = SACSVG("Pendulum-v1", **tiny_kwargs(model_trainer="invariant_living"))
    model.save(tmp_path / "living")
    loaded = SACSVG.load(tmp_path / "living")
    assert type(loaded.model_trainer).__name__ == "LivingInvariantModelTrainer"
    assert loaded.model_trainer.critic_update == "frozen" and loaded.model_trainer.target_grad_ratio == 1.0


@pytest.mark.parametrize(
    "bad",
    [
        dict(critic_update="nope"),
        dict(variables="some"),
        dict(variables=0),
        dict(variables=True),
        dict(update_models="one"),
        dict(temperature=0.0),
        dict(target_grad_ratio=-1.0),
        dict(critic_momentum=1.0),
        dict(warmup_updates=-1),
        dict(diagnostics_every=0),
    ],
)
def test_bad_options_raise(bad):
    with pytest.raises(ValueError):
        InvariantModelTrainer(**bad)


def test_schedule_survives_state_dict_round_trip():
    trainer = living(critic_update="ema")
    run(trainer, 3)
    fresh = living(critic_update="ema")
    fresh.load_state_dict(trainer.state_dict())
    assert fresh.n_updates == 3 and fresh.weight == trainer.weight
    assert same(parameters_of(trainer.critic_rule.target), fresh.critic_rule.target)
    old_file = {key: value for key, value in trainer.state_dict().items() if key != "schedule"}
    living(critic_update="ema").load_state_dict(old_file)  # files saved before the schedule existed


def test_a_raw_weight_keeps_the_logged_weight_range_across_a_round_trip():
    # with a raw lambda (no target_grad_ratio) the range of the last weights travels with the trainer too, so a
    # resumed run logs the range the uninterrupted one logs (here it still holds the warm-up's zeros)
    options = dict(target_grad_ratio=None, invariance_weight=0.5, warmup_updates=2, diagnostics_every=1)
    trainer = living(**options)
    run(trainer, 4)
    resumed = living(**options)
    resumed.load_state_dict(trainer.state_dict())
    assert list(resumed.recent_weights) == list(trainer.recent_weights) == [0.0, 0.0, 0.5, 0.5]


# ---------------------------------------------------------------------- equal update counts in the RL agents


def adam_steps(optimizer: th.optim.Optimizer, module: th.nn.Module) -> int:
    return int(optimizer.state[next(module.parameters())]["step"])


@pytest.mark.parametrize("trainer_kwargs, expected_fraction", [(dict(), 1.0), (dict(update_models="random"), 0.5)])
def test_actor_model_gets_as_many_updates_as_sacsvgs(tiny_kwargs, trainer_kwargs, expected_fraction):
    from sb3_invariant_mbrl import SACSVG, InvariantSACSVG

    kwargs = tiny_kwargs(model_gradient_steps=2, learning_starts=50)
    mle = SACSVG("Pendulum-v1", **kwargs)
    invariant = InvariantSACSVG("Pendulum-v1", model_trainer_kwargs=dict(critic_hidden=(16,), **trainer_kwargs), **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for agent in (mle, invariant):
            agent.learn(150)
    mle_steps = adam_steps(mle.model_trainer.optimizer, mle.model_trainer.rollout_model)
    invariant_steps = adam_steps(invariant.model_trainer.optimizer, invariant.model_trainer.rollout_model)
    assert mle_steps == 2 * 100  # two model updates per gradient step after learning_starts
    if expected_fraction == 1.0:
        assert invariant_steps == mle_steps
    else:  # the pseudocode's schedule: the actor's model is drawn about half the time
        assert 0.3 * mle_steps < invariant_steps < 0.7 * mle_steps
