"""The factored dynamics model and the causal trainer: the mask cuts inputs, discovery finds the testbed's parents."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_invariant_mbrl import SACSVG, TQCSVG
from sb3_invariant_mbrl.offline import shift
from sb3_invariant_mbrl.offline.evaluate import FitConfig
from sb3_invariant_mbrl.trainers import TRAINERS, CausalModelTrainer, make_trainer
from sb3_invariant_mbrl.trainers.causal import edge_agreement
from sb3_invariant_mbrl.world_model.factored import FactoredDynamics
from tests.conftest import experiment_manager, tiny_sac_svg_kwargs

SMALL = "SpuriousCorrelation-v0"


def small_parents() -> np.ndarray:
    return gym.make(SMALL).unwrapped.parents()


def masked_model(seed: int = 0) -> FactoredDynamics:
    th.manual_seed(seed)
    model = FactoredDynamics(3, 2, hidden=(8, 8))
    mask = np.array([[1, 0, 1, 1, 0], [0, 1, 0, 0, 1], [1, 1, 1, 0, 0]], dtype=bool)
    model.set_parent_mask(mask)
    return model


def test_the_mask_cuts_inputs_and_keeps_the_others():
    model = masked_model()
    mask = model.parent_mask.numpy() > 0
    inputs = th.randn(16, 5)
    base = model.delta(inputs).detach()
    for j in range(5):
        changed = inputs.clone()
        changed[:, j] += 3.0
        moved = (model.delta(changed).detach() - base).abs().amax(dim=0).numpy()
        for i in range(3):
            if mask[i, j]:
                assert moved[i] > 1e-4, f"variable {i} ignores its parent {j}"
            else:
                assert moved[i] == 0.0, f"variable {i} reads its masked input {j}"


def per_variable_deltas(model: FactoredDynamics, inputs: th.Tensor, masks: th.Tensor) -> th.Tensor:
    """The deltas computed one variable at a time, ``masks`` ``(obs_dim, batch, inputs)`` the masks each network sees."""
    deltas = []
    for i in range(model.obs_dim):
        x = inputs * masks[i]
        for layer, (weight, bias) in enumerate(zip(model.weights, model.biases)):
            x = x @ weight[i] + bias[i, 0] + (masks[i] @ model.indicator_weight[i] if layer == 0 else 0.0)
            if layer < len(model.weights) - 1:
                x = th.relu(x)
        deltas.append(x[:, 0])
    return th.stack(deltas, dim=1)


def test_batched_pass_equals_one_network_per_variable():
    model = masked_model(seed=1)
    with th.no_grad():
        model.indicator_weight.normal_()  # zero at initialization: make the mask bits' term count
    inputs = th.randn(7, 5)
    fixed = model.parent_mask.unsqueeze(1).expand(3, 7, 5)
    expected = per_variable_deltas(model, inputs, fixed)
    th.testing.assert_close(model.delta(inputs), expected)
    states, actions = inputs[:, :3], inputs[:, 3:]
    th.testing.assert_close(model.step(states, actions, model.initial_hidden(7))[0], states + expected)
    drops = (th.rand(3, 7, 5) < 0.6).float()
    th.testing.assert_close(model.delta(inputs, drops), per_variable_deltas(model, inputs, fixed * drops))
    steps = th.randn(2, 7, 5)  # one mask per window, broadcast over the steps of the windows
    th.testing.assert_close(
        model.delta(steps, drops.unsqueeze(1)),
        th.stack([per_variable_deltas(model, steps[t], fixed * drops) for t in range(2)]),
    )


def sparse_model(seed: int) -> FactoredDynamics:
    """30 state variables and 4 actions, each variable reading itself and 2 other random inputs (3 of 34 at most)."""
    th.manual_seed(seed)
    model = FactoredDynamics(30, 4, hidden=(8, 8))
    with th.no_grad():
        model.indicator_weight.normal_()
    mask = th.zeros(30, 34, dtype=th.bool)
    mask[th.arange(30), th.arange(30)] = True
    mask[th.arange(30).unsqueeze(1), th.randint(0, 34, (30, 2))] = True
    model.set_parent_mask(mask)
    return model


def test_a_sparse_mask_multiplies_only_the_kept_inputs_with_the_dense_products_values_and_gradients(monkeypatch):
    from sb3_invariant_mbrl.world_model import factored

    model = sparse_model(seed=2)
    kept = model.kept_inputs()
    assert kept is not None and kept.shape[1] <= 3
    inputs = th.randn(2, 6, 34)  # leading dims, as in a batch of windows
    expected = th.stack(
        [per_variable_deltas(model, inputs[t], model.parent_mask.unsqueeze(1).expand(30, 6, 34)) for t in range(2)]
    )
    output = model.delta(inputs)
    th.testing.assert_close(output, expected)
    output.square().sum().backward()
    sparse_grads = [p.grad.clone() for p in model.parameters()]
    model.zero_grad()
    monkeypatch.setattr(factored, "SPARSE_FIRST_LAYER_SHARE", -1.0)  # every mask counts as dense from now on
    model.set_parent_mask(model.parent_mask.clone())  # a new mask version: the choice is made again
    assert model.kept_inputs() is None
    model.delta(inputs).square().sum().backward()
    for sparse, dense in zip(sparse_grads, (p.grad for p in model.parameters())):
        th.testing.assert_close(sparse, dense)


def test_the_kept_inputs_follow_a_new_mask_and_a_loaded_one():
    model, other = sparse_model(seed=3), sparse_model(seed=4)
    inputs = th.randn(5, 34)
    model.delta(inputs)  # caches the first mask's columns
    for change in (
        lambda: model.set_parent_mask(other.parent_mask),
        lambda: model.load_state_dict(sparse_model(5).state_dict()),
    ):
        change()
        th.testing.assert_close(
            model.delta(inputs), per_variable_deltas(model, inputs, model.parent_mask.unsqueeze(1).expand(30, 5, 34))
        )
    model.set_parent_mask(th.ones(30, 34))
    assert model.kept_inputs() is None  # every input kept: the dense product


def test_rollout_is_memoryless_and_the_mask_is_saved():
    model = masked_model()
    assert model.initial_hidden(4).numel() == 0
    rollout = model.rollout(th.zeros(4, 3), 3, actions=th.ones(3, 4, 2))
    assert rollout.states.shape == (4, 4, 3)
    np.testing.assert_allclose(rollout.states[2].detach(), model.predict(rollout.states[1], th.ones(4, 2)).detach())
    copy = FactoredDynamics(3, 2, hidden=(8, 8))
    copy.load_state_dict(model.state_dict())
    assert th.equal(copy.parent_mask, model.parent_mask) and not th.all(copy.parent_mask == 1)
    with pytest.raises(ValueError, match="shape"):
        model.set_parent_mask(np.ones((3, 4), dtype=bool))


@pytest.fixture(scope="module")
def small_data():
    return shift.testbed_data(SMALL, [1000], 1000, 5, 300, seed=100)


def fit(small_data, updates: int, **options):
    config = FitConfig(updates=updates, batch_size=128)
    return shift.shift_run(("causal", options), small_data, 1000, 0, (1, 5), config)


def test_oracle_beats_dense_under_the_shift(small_data):
    def shifted_error(rows):
        return next(row["error"] for row in rows if row["test"] == "shifted" and row["horizon"] == 1)

    oracle_rows, _, oracle = fit(small_data, 300, discovery="oracle", mask=SMALL)
    dense_rows, _, dense = fit(small_data, 300, discovery="dense")
    np.testing.assert_array_equal(oracle.parent_mask(), small_parents())
    assert dense.parent_mask().all()
    assert shifted_error(oracle_rows) < 0.6 * shifted_error(dense_rows)


def test_drop_recovers_the_true_graph_on_the_small_testbed(small_data):
    _, _, trainer = fit(small_data, 600, discovery="drop", warmup_updates=500, reference_mask=SMALL)
    assert trainer.mask_fixed
    np.testing.assert_array_equal(trainer.parent_mask(), small_parents())


def test_gated_keeps_the_true_edges_and_closes_the_distractors_gates(small_data):
    _, _, trainer = fit(small_data, 600, discovery="gated", warmup_updates=500)
    learned, parents = trainer.parent_mask(), small_parents()
    assert edge_agreement(learned, parents)["recall"] == 1.0
    np.testing.assert_array_equal(learned[2:], parents[2:])  # the distractors' rows: only their own past


def test_defaults_through_update_alone_give_the_testbed_layout_and_metrics(small_data):
    from sb3_invariant_mbrl.buffers import chronological_rows
    from sb3_invariant_mbrl.learned_world_model import WorldModel
    from sb3_invariant_mbrl.offline.evaluate import window_sampler

    th.manual_seed(0)
    trainer = make_trainer("causal", batch_size=64, reference_mask=SMALL)
    sampler = window_sampler(small_data.train, 5, (0, 1000), np.random.default_rng(0))
    world_model = WorldModel(trainer, 4, 2, sampler=sampler, with_heads=False)
    world_model.observe(small_data.train.observations[chronological_rows(small_data.train, 0, 1000)].reshape(-1, 4))
    metrics = [world_model.update() for _ in range(trainer.warmup_updates + 1)]  # through the trainer's update() alone
    assert metrics[0]["n_edges"] == 24 and metrics[0]["mask_fixed"] == 0.0
    assert metrics[-1]["mask_fixed"] == 1.0
    learned = trainer.parent_mask()
    assert learned.dtype == bool and learned.shape == small_parents().shape
    assert metrics[-1]["n_edges"] == learned.sum()
    assert metrics[-1]["f1"] == pytest.approx(edge_agreement(learned, small_parents())["f1"])
    # N = 1000 with the data size untold (so the test scores 512 draws of the 100 held-out transitions): every true
    # edge and one extra (the calibration's bar, F1 >= 0.95, is at N >= 4000: the next tests)
    assert edge_agreement(learned, small_parents())["recall"] == 1.0 and metrics[-1]["f1"] >= 0.9


def test_edge_agreement_by_hand():
    reference = np.array([[True, False, True], [False, True, False]])
    learned = np.array([[True, True, False], [False, True, False]])
    scores = edge_agreement(learned, reference)
    assert scores["precision"] == pytest.approx(2 / 3) and scores["recall"] == pytest.approx(2 / 3)
    assert scores["f1"] == pytest.approx(2 / 3)


def test_bad_options_say_what_to_do():
    with pytest.raises(ValueError, match="needs mask"):
        CausalModelTrainer(discovery="oracle")
    with pytest.raises(ValueError, match="only for discovery='oracle'"):
        CausalModelTrainer(mask=SMALL)
    with pytest.raises(ValueError, match="Unknown discovery"):
        CausalModelTrainer(discovery="icp")
    trainer = CausalModelTrainer(discovery="oracle", mask=np.ones((2, 2), dtype=bool))
    with pytest.raises(ValueError, match="needs \\(4, 6\\)"):
        trainer.setup(4, 2)
    assert TRAINERS["causal"] is CausalModelTrainer


def test_a_mask_given_to_a_rule_that_finds_its_parents_names_the_rules_that_take_one(monkeypatch):
    from sb3_invariant_mbrl.research.discovery import OracleDiscovery
    from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES

    with pytest.raises(ValueError, match=r"^mask= \(the parents to use\) is only for discovery='oracle'\.$"):
        CausalModelTrainer(discovery="drop", mask=SMALL)  # 'oracle' is the research shelf's: found there

    class GivenParents(OracleDiscovery):
        """A user's own rule given the parents."""

    monkeypatch.setattr(DISCOVERY_RULES, "_core", dict(DISCOVERY_RULES._core))  # the registration is undone after
    DISCOVERY_RULES.register("given", GivenParents)
    with pytest.raises(ValueError, match=r"is only for discovery='given' or 'oracle'\.$"):
        CausalModelTrainer(discovery="drop", mask=SMALL)


@pytest.mark.parametrize("algorithm", [SACSVG, TQCSVG])
def test_svg_learns_with_the_causal_trainer_and_save_load_keeps_the_mask(tmp_path, algorithm):
    kwargs = tiny_sac_svg_kwargs(model_trainer_kwargs=dict(warmup_updates=40, reference_mask=SMALL))
    if algorithm is TQCSVG:
        kwargs["policy_kwargs"] = dict(net_arch=[32, 32], n_quantiles=5, n_critics=2)
    model = algorithm(SMALL, model_trainer="causal", horizon=2, **kwargs).learn(250)
    trainer = model.model_trainer
    assert isinstance(trainer, CausalModelTrainer) and trainer.mask_fixed
    assert int(trainer.discovery.updates_done) == 150
    assert trainer.parent_mask().sum() < trainer.parent_mask().size
    model.save(tmp_path / "model.zip")
    loaded = algorithm.load(tmp_path / "model.zip", env=gym.make(SMALL), device="cpu")
    np.testing.assert_array_equal(loaded.model_trainer.parent_mask(), trainer.parent_mask())
    assert loaded.model_trainer.mask_fixed and int(loaded.model_trainer.discovery.updates_done) == 150
    x0, actions = th.zeros(5, 4), th.ones(2, 5, 2)
    th.testing.assert_close(
        loaded.model_trainer.rollout_model.rollout(x0, 2, actions=actions).states,
        trainer.rollout_model.rollout(x0, 2, actions=actions).states,
    )


def test_a_yml_entry_builds_the_causal_trainer(tmp_path):
    """rl-zoo3 with ``model_trainer: causal`` (and its options) over the shipped sac_svg.yml entry."""
    overrides = {
        "buffer_size": 1000,
        "model_trainer": "causal",
        "model_trainer_kwargs": {"discovery": "gated", "warmup_updates": 200},
    }
    manager = experiment_manager("sac_svg", "Pendulum-v1", tmp_path, overrides)
    manager._preprocess_hyperparams(dict(manager.read_hyperparameters()[0]))
    model, _saved = manager.setup_experiment()
    try:
        trainer = model.model_trainer
        assert isinstance(trainer, CausalModelTrainer) and trainer.discovery_name == "gated"
        assert trainer.warmup_updates == 200 and trainer.parent_mask().shape == (3, 4)
    finally:
        model.env.close()


def test_self_edges_are_never_dropped_unless_asked():
    from sb3_invariant_mbrl.research.discovery import GatedDiscovery
    from sb3_invariant_mbrl.trainers.discovery import DropDiscovery

    th.manual_seed(0)
    kept = DropDiscovery(4, 2, keep_probability=0.5).warmup_mask(200, 0)
    assert kept.shape == (4, 200, 6)
    assert th.all(kept[th.arange(4), :, th.arange(4)] == 1.0) and kept.mean() < 0.7
    free = DropDiscovery(4, 2, keep_probability=0.5, keep_self_edges=False).warmup_mask(200, 0)
    assert free[th.arange(4), :, th.arange(4)].mean() < 0.7
    gates = GatedDiscovery(4, 2, initial_logit=-3.0).warmup_mask(200, 100)
    assert th.all(gates[th.arange(4), :, th.arange(4)] == 1.0) and gates.mean() < 0.5


def test_multi_step_warmup_loss_without_drops_is_the_mle_loss(small_data):
    from sb3_invariant_mbrl.learned_world_model import WorldModel
    from sb3_invariant_mbrl.offline.evaluate import window_sampler

    th.manual_seed(0)
    trainer = make_trainer("causal", warmup_loss="multi_step", detach_feedback=False)
    sampler = window_sampler(small_data.train, 5, (0, 1000), np.random.default_rng(0))
    world_model = WorldModel(trainer, 4, 2, sampler=sampler, with_heads=False)
    world_model.observe(small_data.train.observations[:1000].reshape(-1, 4))
    windows = world_model.sample(32)  # normalized, as the trainer sees them
    th.testing.assert_close(trainer.warmup_loss_of(windows, None), trainer.model_loss(windows.observations, windows.actions))
    drops = trainer.discovery.warmup_mask(32, 0)
    assert not th.isclose(trainer.warmup_loss_of(windows, drops), trainer.model_loss(windows.observations, windows.actions))


def test_offline_commands_take_the_causal_trainer(tmp_path, capsys):
    """``offline shift`` and ``offline evaluate`` with ``--trainers`` naming the causal trainer and its options."""
    from stable_baselines3.common.save_util import save_to_pkl

    from sb3_invariant_mbrl.offline.cli import main

    options = ["--updates", "30", "--seeds", "0", "--horizons", "1", "2", "--no-progress", "--batch-size", "16"]
    oracle = '{"oracle": {"discovery": "oracle", "mask": "SpuriousCorrelation-v0"}}'
    argv = ["shift", SMALL, "--sizes", "300", "--test-size", "200", "--trainers", "causal", "oracle=causal"]
    assert main([*argv, "--trainer-kwargs", oracle, "--output", str(tmp_path / "shift.csv"), *options]) == 0
    assert "oracle" in capsys.readouterr().out
    save_to_pkl(tmp_path / "buffer.pkl", shift.collect_testbed_buffer(SMALL, "behaviour", 600, 0))
    argv = ["evaluate", str(tmp_path / "buffer.pkl"), "--sizes", "300", "--test-size", "200", "--trainers", "causal"]
    assert main([*argv, "--output", str(tmp_path / "evaluate.csv"), *options]) == 0
    assert "causal" in (tmp_path / "evaluate.csv").read_text()
    capsys.readouterr()
    reference = '{"causal": {"reference_mask": "SpuriousCorrelation-v0"}}'
    argv = ["parents", str(tmp_path / "buffer.pkl"), "--test-size", "200", "--trainers", "causal", "mle"]
    argv += ["--trainer-kwargs", reference, "--output", str(tmp_path / "parents.npz"), "--updates", "30"]
    assert main([*argv, "--seeds", "0", "1", "--no-progress", "--batch-size", "16"]) == 0
    out = capsys.readouterr().out
    assert "causal: learned parent mask over 2 fits, 24.0 edges, precision 0.250, recall 1.000, f1 0.400" in out
    assert "mle: learned parent mask" not in out and (tmp_path / "parents_masks.png").exists()


def test_learned_masks_are_summarized_against_their_reference(tmp_path):
    from sb3_invariant_mbrl.offline import learned_masks

    reference = np.array([[True, False, True], [False, True, False]])
    masks = {
        "causal__seed0": reference.copy(),
        "causal__seed1": np.array([[True, True, True], [False, True, False]]),
        "causal" + learned_masks.REFERENCE_SUFFIX: reference,
        "dense__seed0": np.ones((2, 3), dtype=bool),
    }
    learned_masks.save_masks(tmp_path / "parents.npz", masks)
    shares, lines = learned_masks.summarize_masks(learned_masks.load_masks(tmp_path / "parents.npz"))
    np.testing.assert_allclose(shares["causal"], [[1.0, 0.5, 1.0], [0.0, 1.0, 0.0]])
    assert lines[0] == "causal: learned parent mask over 2 fits, 3.5 edges, precision 0.875, recall 1.000, f1 0.929"
    assert lines[1] == "dense: learned parent mask over 1 fits, 6.0 edges"
    (written,) = learned_masks.report_masks(masks, tmp_path / "parents.png", obs_dim=2)
    assert written == tmp_path / "parents_masks.png" and written.exists()
    assert learned_masks.report_masks({}, tmp_path / "parents.png", obs_dim=2) == []


def test_training_logs_the_graph_and_the_callback_scores_the_factored_model(tmp_path):
    import csv

    from stable_baselines3.common.logger import configure

    from sb3_invariant_mbrl.callbacks import ModelTestErrorCallback

    kwargs = tiny_sac_svg_kwargs(model_trainer_kwargs=dict(warmup_updates=50, reference_mask=SMALL))
    model = SACSVG(SMALL, model_trainer="causal", **kwargs)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, callback=ModelTestErrorCallback(eval_freq=100), log_interval=1)
    with (tmp_path / "progress.csv").open() as file:
        rows = list(csv.DictReader(file))
    logged = [row for row in rows if row.get("train/n_edges")]
    assert logged and all(0.0 <= float(row["train/f1"]) <= 1.0 for row in logged)
    assert float(logged[-1]["train/n_edges"]) == model.model_trainer.parent_mask().sum() < 24
    errors = [float(row["model_error/model/h1"]) for row in rows if row.get("model_error/model/h1")]
    assert errors and all(np.isfinite(errors))


#: Options refused at construction, each with a piece of its one-line message (issue 42).
BAD_CAUSAL_OPTIONS = [
    (dict(discovery="oracle", mask=np.full((3, 4), 0.3)), "mask must hold True/False .* got 0.3"),
    (dict(discovery="oracle", mask=[[2, 0, 0, 0]] * 3), "mask must hold True/False .* got 2"),
    (dict(discovery="oracle", mask=[["yes", "no", "no", "no"]] * 3), "mask must be a 2-D boolean array"),
    (dict(discovery="oracle", mask=[True, False]), "mask must be a 2-D boolean array .* shape \\(2,\\)"),
    (dict(discovery="oracle", mask=[[1, 0], [1]]), "mask must be a 2-D boolean array .* rows of unequal length"),
    (dict(discovery="oracle", mask="NoSuchEnv-v0"), "mask='NoSuchEnv-v0' is not a registered env id"),
    (dict(reference_mask="NoSuchEnv-v0"), "reference_mask='NoSuchEnv-v0' is not a registered env id"),
    (dict(warmup_updates=2.5), "warmup_updates must be an integer >= 1, got 2.5"),
    (dict(warmup_updates=0), "warmup_updates must be an integer >= 1, got 0"),
    (
        dict(discovery="gated", discovery_kwargs=dict(sparsity_price=-1.0)),
        "discovery_kwargs sparsity_price must be >= 0 \\(a number, nats per open edge\\)",
    ),
    (dict(discovery="gated", gate_learning_rate=-1.0), "gate_learning_rate must be > 0 \\(a number\\), got -1.0"),
    (dict(discovery="drop", discovery_kwargs=dict(drop_threshold=-1.0)), "drop_threshold must be >= 1 \\(a number"),
    (dict(discovery="drop", discovery_kwargs=dict(drop_threshold=0.0)), "drop_threshold must be >= 1 \\(a number"),
    (dict(discovery="drop", discovery_kwargs=dict(score_windows=0)), "score_windows must be an integer >= 1"),
    (dict(discovery="drop", discovery_kwargs=dict(score_windows=-3)), "score_windows must be an integer >= 1"),
    (dict(discovery_kwargs=dict(keep_probability=1.0)), "discovery_kwargs keep_probability must be a number in"),
    (dict(discovery="drop", discovery_kwargs=dict(foo=1)), "discovery_kwargs \\['foo'\\] are not options of the 'drop' rule"),
    (dict(discovery_kwargs=dict(drop_threshold=2.0)), "\\['drop_threshold'\\] are not options of the 'drop_test' rule"),
    (dict(discovery_kwargs=dict(score_windows=1)), "discovery_kwargs score_windows must be an integer >= 2, got 1"),
    (dict(discovery_kwargs=dict(min_rise=-0.1)), "discovery_kwargs min_rise must be >= 0"),
    (dict(discovery="dense", discovery_kwargs=dict(score_windows=3)), "are not options of the 'dense' rule"),
    (dict(discovery_kwargs=dict(warmup_updates=3)), "options of the causal trainer itself"),
    (dict(discovery_kwargs=["score_windows"]), "discovery_kwargs must be a dict of options"),
    (dict(discovery="gated", warmup_updates=50), "dense_updates must be below warmup_updates=50"),
    (dict(variable_hidden=[-4]), "variable_hidden must be a list of layer widths"),
    (dict(variable_hidden=[0]), "variable_hidden must be a list of layer widths"),
    (dict(variable_hidden=16), "variable_hidden must be a list of layer widths"),
    (dict(variable_hidden=[2.5]), "variable_hidden must be a list of layer widths"),
    (dict(variable_hidden="64"), "variable_hidden must be a list of layer widths"),
    (dict(dynamics_kwargs=dict(hidden=5)), "dynamics_kwargs hidden must be a list of layer widths"),
    (dict(dynamics_kwargs=dict(hiden=(8,))), "dynamics_kwargs \\['hiden'\\] are not options of FactoredDynamics"),
    (dict(keep_self_edges="no"), "keep_self_edges must be True or False"),
    (dict(warmup_loss="two_step"), "Unknown warmup_loss 'two_step'"),
]


@pytest.mark.parametrize(("options", "message"), BAD_CAUSAL_OPTIONS)
def test_bad_causal_options_are_refused_at_construction_in_one_line(options, message):
    with pytest.raises(ValueError, match=message) as error:
        CausalModelTrainer(**options)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("options", "unused"),
    [
        (dict(discovery="dense", warmup_updates=10), "warmup_updates=10 has no effect with discovery='dense'"),
        (dict(discovery="oracle", mask=SMALL, warmup_updates=10), "warmup_updates=10 has no effect with discovery='oracle'"),
        (dict(discovery="drop", gate_learning_rate=0.1), "gate_learning_rate=0.1 has no effect with discovery='drop'"),
        (dict(discovery="oracle", mask=np.zeros((4, 6), dtype=bool)), "mask has no edge at all"),
    ],
)
def test_options_the_rule_does_not_use_and_an_empty_mask_warn(options, unused):
    with pytest.warns(UserWarning, match=unused):
        CausalModelTrainer(**options)


def test_the_options_a_rule_uses_and_their_defaults_do_not_warn(recwarn):
    CausalModelTrainer(discovery="gated", warmup_updates=200, gate_learning_rate=0.1)
    CausalModelTrainer(discovery="oracle", mask=np.eye(4, 6, dtype=int))  # 0/1 integers are a boolean mask
    trainer = CausalModelTrainer(discovery="dense")
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]
    assert (trainer.warmup_updates, trainer.gate_learning_rate) == (500, 1e-2)


def test_every_option_of_every_rule_is_checked():
    """A new option of a rule (or of the trainer) cannot skip the checks: each has its entry in the checks' tables."""
    import inspect

    from sb3_invariant_mbrl.trainers.causal import CAUSAL_OPTION_CHECKS
    from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES, ParentDiscovery

    base = set(inspect.signature(ParentDiscovery.__init__).parameters)
    for rule in map(DISCOVERY_RULES.__getitem__, DISCOVERY_RULES.all_names()):  # the research shelf's too
        own = set(inspect.signature(rule.__init__).parameters) - base - {"kwargs", "mask"}
        assert own == set(rule.option_checks), rule.__name__
    trainer_options = set(inspect.signature(CausalModelTrainer.__init__).parameters) - {"self", "kwargs"}
    assert trainer_options == set(CAUSAL_OPTION_CHECKS)


@pytest.mark.parametrize("use", [lambda t: t.parent_mask(), lambda t: t.mask_fixed, lambda t: t.fix_mask(None)])
def test_a_trainer_not_set_up_says_so(use):
    with pytest.raises(ValueError, match="needs the trainer set up: call setup\\(obs_dim, action_dim\\) first"):
        use(make_trainer("causal"))


@pytest.mark.parametrize("trainer", ["causal", "factored"])
def test_recurrent_sizes_given_to_the_factored_trainers_warn_in_the_algorithm(trainer):
    kwargs = tiny_sac_svg_kwargs(buffer_size=200, learning_starts=10)
    with pytest.warns(UserWarning, match="dynamics_kwargs \\['encoder_hidden', 'gru_hidden', 'gru_layers', 'latent_dim'\\]"):
        SACSVG("Pendulum-v1", model_trainer=trainer, **kwargs)
    kwargs["dynamics_kwargs"] = dict(hidden=(8,))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = SACSVG("Pendulum-v1", model_trainer=trainer, **kwargs)
        SACSVG("Pendulum-v1", preset="cpu", model_trainer=trainer)  # the preset's recurrent sizes are not reported
    assert model.model_trainer.rollout_model.weights[0].shape[-1] == 8  # the size given, in the factored model


# ---------------------------------------------------------------- issue 40


def test_the_offline_fit_and_svg_tell_the_trainer_its_data_size(small_data):
    _, _, trainer = fit(small_data, 20, discovery="dense")
    assert trainer.data_size == 1000  # the training slice's transitions
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(model_trainer="factored", dynamics_kwargs=dict(hidden=(16,))))
    model.learn(300)
    assert model.model_trainer.data_size == 300  # the replay buffer's, before the last train() call


def test_the_factored_trainer_is_the_causal_model_with_every_edge():
    from sb3_invariant_mbrl.trainers import FactoredModelTrainer

    trainer = make_trainer("factored")
    trainer.setup(3, 1)
    assert TRAINERS["factored"] is FactoredModelTrainer and not TRAINERS.is_research("factored")
    assert isinstance(trainer, CausalModelTrainer) and trainer.discovery_name == "dense"
    assert trainer.parent_mask().all() and trainer.mask_fixed
    with pytest.raises(ValueError, match="discovery"):
        make_trainer("factored", discovery="bogus")


@pytest.mark.parametrize("options", [dict(), dict(discovery="drop_test")])
def test_the_default_rule_keeps_the_true_graph_on_the_small_testbed(options):
    data = shift.testbed_data(SMALL, [4000], 1000, 5, 300, seed=101)
    config = FitConfig(updates=520, batch_size=128)
    _, _, trainer = shift.shift_run(("causal", options), data, 4000, 0, (1,), config)
    assert trainer.discovery_name == "drop_test" and trainer.discovery.rise_scale == "variance"
    assert trainer.mask_fixed and trainer.discovery.scored_transitions() == 400  # 10% of 4000 held out
    np.testing.assert_array_equal(trainer.parent_mask(), small_parents())


def test_the_scored_transitions_grow_with_the_data_but_never_past_the_held_out_ones():
    from sb3_invariant_mbrl.research.discovery import TestedDropDiscovery

    rule = TestedDropDiscovery(2, 1, min_score_windows=100, max_score_windows=1000)
    assert rule.scored_transitions() == 100  # the data size unknown: the fewest
    sizes = []
    for data_size in (500, 4000, 15_000, 100_000):
        rule.set_data_size(data_size)
        sizes.append(rule.scored_transitions())
    assert sizes == [50, 200, 750, 1000]  # 10% held out, half of them scored, at least 100 where they exist
    assert TestedDropDiscovery(2, 1, score_windows=64).scored_transitions() == 64


def test_the_trainer_tells_the_rule_its_data_size_through_the_hook_before_the_test():
    trainer = make_trainer("causal", discovery="drop_test", warmup_updates=1, dynamics_kwargs=dict(hidden=(8,)))
    trainer.setup(2, 1)
    sample = toy_sampler({"second": False}, np.random.default_rng(0))
    trainer.set_data_size(3000)
    assert trainer.discovery.data_size is None  # told when the mask is chosen, not before
    trainer.fix_mask(sample)
    rule = trainer.discovery
    assert rule.data_size == 3000 and int(rule.tested_at_size) == 3000
    # every one of the 300 held-out transitions (10%), not the 512 of an unknown size
    assert rule.drop_errors(trainer.model, sample).full.shape[0] == 300


def test_held_out_transitions_are_always_the_same_and_never_fitted():
    from sb3_invariant_mbrl.buffers import TransitionWindows
    from sb3_invariant_mbrl.trainers.discovery import held_out

    rng = np.random.default_rng(0)
    actions = th.as_tensor(rng.uniform(-1, 1, size=(3, 20_000, 2)), dtype=th.float32)
    rewards = th.as_tensor(rng.normal(size=(3, 20_000)), dtype=th.float32)
    windows = TransitionWindows(th.zeros(4, 20_000, 1), actions, rewards, th.zeros(3, 20_000))
    chosen = held_out(windows, 0.1)
    assert 0.09 < float(chosen.float().mean()) < 0.11
    shuffled = th.randperm(20_000)
    again = TransitionWindows(windows.observations, actions[:, shuffled], rewards[:, shuffled], windows.terminated)
    assert th.equal(held_out(again, 0.1), chosen[shuffled])  # a property of the transition, not of its draw
    trainer = make_trainer("causal", discovery="drop_test")
    trainer.setup(1, 2)
    fitted = trainer.fitted_windows(windows)
    assert fitted.batch_size == int((~chosen).sum()) and not held_out(fitted, 0.1).any()
    dense = make_trainer("causal", discovery="dense")
    dense.setup(1, 2)
    assert dense.fitted_windows(windows) is windows


def toy_sampler(phase: dict, rng: np.random.Generator):
    """Windows of a 2-variable system: in phase 1 x0' = x0 + 0.5 x1 and the action does nothing; in phase 2 x0 is
    constant and x1' = x1 + u."""
    from sb3_invariant_mbrl.buffers import TransitionWindows

    def sample(batch: int) -> TransitionWindows:
        x = th.as_tensor(rng.normal(size=(batch, 2)), dtype=th.float32)
        u = th.as_tensor(rng.uniform(-1, 1, size=(batch, 1)), dtype=th.float32)
        if phase["second"]:
            nxt = th.stack([x[:, 0], x[:, 1] + u[:, 0]], dim=1)
        else:
            nxt = th.stack([x[:, 0] + 0.5 * x[:, 1], x[:, 1]], dim=1)
        nxt = nxt + 0.01 * th.randn_like(nxt)
        rewards = th.as_tensor(rng.normal(size=(1, batch)), dtype=th.float32)
        return TransitionWindows(th.stack([x, nxt]), u.unsqueeze(0), rewards, th.zeros(1, batch))

    return sample


def test_a_retest_brings_an_edge_back_and_lets_one_go():
    th.manual_seed(0)
    phase = {"second": False}
    trainer = make_trainer(
        "causal",
        discovery="drop_test",
        warmup_updates=150,
        discovery_kwargs=dict(retest_updates=150, max_score_windows=2000),
        batch_size=64,
        dynamics_kwargs=dict(hidden=(16, 16)),
    )
    trainer.setup(2, 1)
    sample = toy_sampler(phase, np.random.default_rng(0))
    trainer.set_data_size(20_000)
    for _ in range(300):
        first = trainer.update(sample)
    assert first["mask_fixed"] == 1.0
    np.testing.assert_array_equal(trainer.parent_mask(), [[True, True, False], [False, True, False]])
    phase["second"] = True
    trainer.set_data_size(30_000)  # grown by 1.5x: not yet due (retest_growth 2)
    trainer.update(sample)
    assert trainer.mask_fixed and int(trainer.discovery.retests) == 0
    trainer.set_data_size(40_000)
    during = trainer.update(sample)
    assert during["mask_fixed"] == 0.0 and during["n_edges"] == 6  # every edge back while it retests
    for _ in range(200):
        last = trainer.update(sample)
    assert int(trainer.discovery.retests) == 1 and last["mask_fixed"] == 1.0
    np.testing.assert_array_equal(trainer.parent_mask(), [[True, False, False], [False, True, True]])
    assert last["n_edges"] == 3


def test_svg_retests_the_mask_online_and_save_load_keeps_the_schedule(tmp_path):
    kwargs = tiny_sac_svg_kwargs(
        model_trainer="causal",
        model_trainer_kwargs=dict(
            discovery="drop_test", warmup_updates=50, discovery_kwargs=dict(retest_updates=20, min_score_windows=8)
        ),
        dynamics_kwargs=dict(hidden=(16,)),
    )
    model = SACSVG("Pendulum-v1", **kwargs)
    model.learn(700)
    trainer = model.model_trainer
    assert trainer.data_size == 700
    # the first test at 150 transitions (100 random steps, then 50 updates); a retest is due at twice the size of
    # the last test and tests after its 20 updates: due at 300 (tested at about 320), then at about 640
    tested_at = int(trainer.discovery.tested_at_size)
    assert int(trainer.discovery.retests) == 2 and 640 < tested_at < 700
    model.save(tmp_path / "causal")
    loaded = SACSVG.load(tmp_path / "causal", device="cpu")
    assert int(loaded.model_trainer.discovery.retests) == 2
    assert int(loaded.model_trainer.discovery.tested_at_size) == tested_at
    np.testing.assert_array_equal(loaded.model_trainer.parent_mask(), trainer.parent_mask())


def test_drop_test_floors_the_rise_by_the_error_or_by_the_change_variance(monkeypatch):
    from sb3_invariant_mbrl.research.discovery import DropErrors, TestedDropDiscovery

    # x0' is fit almost exactly (error 0.001), x1' poorly (0.5); dropping the action raises x0's error by 50% (0.05%
    # of its change's variance of 1) and x1's by 10% (5% of that variance); no other drop changes anything
    full = th.full((1000, 2), 0.001, dtype=th.float64) * th.tensor([1.0, 500.0], dtype=th.float64)
    full = full * th.as_tensor(np.random.default_rng(0).uniform(0.5, 1.5, size=(1000, 2)))
    dropped = full.unsqueeze(-1).repeat(1, 1, 3)
    dropped[:, :, 2] = full * th.tensor([1.5, 1.1], dtype=th.float64)
    errors = DropErrors(full, dropped, th.ones(2, dtype=th.float64))
    masks = {}
    for scale, floor in (("error", 0.2), ("variance", 0.01)):
        rule = TestedDropDiscovery(2, 1, min_rise=floor, rise_scale=scale)
        monkeypatch.setattr(rule, "drop_errors", lambda model, sample: errors)
        masks[scale] = rule.choose_mask(None, None).tolist()  # type: ignore[arg-type]
    assert masks["error"] == [[True, False, True], [False, True, False]]
    assert masks["variance"] == [[True, False, False], [False, True, True]]
    with pytest.raises(ValueError, match="rise_scale"):
        make_trainer("causal", discovery="drop_test", discovery_kwargs=dict(rise_scale="errors"))


def test_a_decaying_floor_keeps_a_small_measured_effect_once_the_data_grow(monkeypatch):
    from sb3_invariant_mbrl.trainers.tested_discovery import DropErrors, TestedDropDiscovery, decayed_floor

    assert decayed_floor(0.04, 16_000, 0.5, 4000) == pytest.approx(0.02)
    assert decayed_floor(0.04, 1000, 0.5, 4000) == pytest.approx(0.08)  # few data: a higher floor
    assert decayed_floor(0.04, None, 0.5, 4000) == decayed_floor(0.04, 16_000, 0.0, 4000) == 0.04
    # dropping the action raises x1's error by 3% of its change's variance (significant on 1000 transitions), and
    # dropping x0 raises x0's... nothing: only the edge a -> x1' is in question
    full = th.as_tensor(np.random.default_rng(0).uniform(0.5, 1.5, size=(1000, 2)))
    dropped = full.unsqueeze(-1).repeat(1, 1, 3)
    dropped[:, 1, 2] = full[:, 1] + 0.03
    errors = DropErrors(full, dropped, th.ones(2, dtype=th.float64))
    kept = {}
    for decay, data_size in ((0.0, 16_000), (0.5, 4000), (0.5, 16_000)):
        rule = TestedDropDiscovery(2, 1, floor_decay=decay)  # min_rise 0.04, the default
        rule.set_data_size(data_size)
        monkeypatch.setattr(rule, "drop_errors", lambda model, sample: errors)
        kept[(decay, data_size)] = bool(rule.choose_mask(None, None)[1, 2])  # type: ignore[arg-type]
    assert kept == {(0.0, 16_000): False, (0.5, 4000): False, (0.5, 16_000): True}
    with pytest.raises(ValueError, match="floor_decay"):
        make_trainer("causal", discovery="drop_test", discovery_kwargs=dict(floor_decay=-0.5))


def test_drop_test_measures_the_change_variance_on_its_held_out_transitions():
    from sb3_invariant_mbrl.research.discovery import TestedDropDiscovery

    rule = TestedDropDiscovery(2, 1, score_windows=4000, max_score_windows=4000)
    errors = rule.drop_errors(FactoredDynamics(2, 1, hidden=(8,)), toy_sampler({"second": False}, np.random.default_rng(1)))
    assert errors.full.shape == (4000, 2) and errors.dropped.shape == (4000, 2, 3)
    # x0 changes by 0.5 x1 (variance 0.25) and x1 by the noise alone (variance 1e-4)
    np.testing.assert_allclose(errors.change_variance.numpy(), [0.25, 1e-4], rtol=0.1)


def test_a_state_saved_before_the_rule_was_named_loads_into_the_old_default_and_a_named_rule_refuses_another():
    options = dict(warmup_updates=5, batch_size=16, dynamics_kwargs=dict(hidden=(8,)))
    th.manual_seed(0)
    old = make_trainer("causal", discovery="drop", **options)
    old.setup(2, 1)
    sample = toy_sampler({"second": False}, np.random.default_rng(0))
    for _ in range(8):
        old.update(sample)
    state = old.state_dict()
    assert state["discovery_rule"] == "drop"
    legacy = {key: value for key, value in state.items() if key != "discovery_rule"}  # as files saved before
    loaded = make_trainer("causal", **options)  # the default rule now: drop_test
    loaded.setup(2, 1)
    assert loaded.discovery_name == "drop_test"
    loaded.load_state_dict(legacy)
    assert loaded.discovery_name == "drop" and type(loaded.discovery).__name__ == "DropDiscovery" and loaded.mask_fixed
    np.testing.assert_array_equal(loaded.parent_mask(), old.parent_mask())
    for mine, theirs in zip(loaded.model.parameters(), old.model.parameters()):
        assert th.equal(mine, theirs)
    again = make_trainer("causal", **options)
    again.setup(2, 1)
    again.load_state_dict(loaded.state_dict())  # a new state names its rule
    assert again.discovery_name == "drop"
    named = make_trainer("causal", discovery="drop_test", **options)
    named.setup(2, 1)
    with pytest.raises(ValueError, match="saved with discovery='drop', not 'drop_test': build the trainer with") as error:
        named.load_state_dict(state)
    assert "\n" not in str(error.value)


def test_the_testbed_table_fits_the_fourth_rounds_choice_beside_the_default():
    from benchmarks.causal import CANDIDATE_RULE, DEFAULT_RULE, STAGES, trainer_choices

    assert {DEFAULT_RULE, CANDIDATE_RULE} <= set(STAGES["testbed"]["trainers"])
    choices = trainer_choices("SpuriousCorrelation-v0")
    for label, decay in ((DEFAULT_RULE, 0.0), (CANDIDATE_RULE, 0.5)):
        name, options = choices[label]
        trainer = make_trainer(name, **options)
        trainer.setup(2, 1)
        assert trainer.discovery_name == "drop_test" and trainer.discovery.floor_decay == decay
