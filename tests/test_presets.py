"""Presets ("paper" / "cpu") and the warning about a CPU run's projected cost."""

import copy
import dataclasses
import inspect
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from torch import nn

from sb3_invariant_mbrl import SACSVG, TQCSVG, InvariantSACSVG
from sb3_invariant_mbrl.algorithms import cost_estimate
from sb3_invariant_mbrl.algorithms.cost_estimate import RunCostWarning, with_cost_estimate
from sb3_invariant_mbrl.algorithms.expansion_trust import EXPANSION_TRUST
from sb3_invariant_mbrl.algorithms.presets import (
    FROM_PRESET,
    PRESET_ARGUMENTS,
    SAC_SVG_PRESETS,
    PresetArguments,
    resolved_arguments,
)
from sb3_invariant_mbrl.trainers import InvariantModelTrainer
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from tests.conftest import experiment_manager, tiny_sac_svg_kwargs

SMALL = dict(buffer_size=1000, device="cpu")


def widths(module: nn.Module) -> list[int]:
    """Output widths of the Linear layers of a module, in order."""
    return [layer.out_features for layer in module.modules() if isinstance(layer, nn.Linear)]


def built_sizes(model: SACSVG) -> dict:
    """What the preset decided, read from the networks that were built, not from the stored arguments."""
    dynamics = model.model_trainer.rollout_model
    return dict(
        learning_rate=model.learning_rate,
        batch_size=model.batch_size,
        ent_coef=model.ent_coef,
        net_arch=widths(model.actor.latent_pi),
        critic_arch=widths(model.critic.qf0)[:-1],
        model_batch_size=model.model_trainer.batch_size,
        model_gradient_steps=model.model_gradient_steps,
        value_expansion_starts=model.value_expansion_starts,
        encoder=widths(dynamics.encoder),
        gru=(dynamics.gru.hidden_size, dynamics.gru.num_layers),
        decoder=widths(dynamics.decoder)[:-1],
        reward=widths(model.world_model.reward_model)[:-1],
        termination=widths(model.world_model.termination_model)[:-1],
    )


# The values the docstring and the README promise, spelled out (a table edited by mistake fails here).
DOCUMENTED = {
    "paper": dict(
        learning_rate=1e-4,
        batch_size=1024,
        ent_coef="auto_0.1",
        net_arch=[512] * 4,
        critic_arch=[512] * 4,
        model_batch_size=512,
        model_gradient_steps=4,
        value_expansion_starts=10_000,
        encoder=[512, 512, 512],
        gru=(512, 2),
        decoder=[],
        reward=[512, 512],
        termination=[512, 512],
    ),
    "cpu": dict(
        learning_rate=3e-4,
        batch_size=256,
        ent_coef="auto",
        net_arch=[128, 128],
        critic_arch=[128, 128],
        model_batch_size=256,
        model_gradient_steps=1,
        value_expansion_starts=2000,
        encoder=[64, 64],
        gru=(64, 1),
        decoder=[],
        reward=[64, 64],
        termination=[64],
    ),
}


@pytest.mark.parametrize("preset", ["paper", "cpu"])
def test_preset_builds_the_documented_sizes(preset):
    model = SACSVG("Pendulum-v1", preset=preset, **SMALL)
    assert model.preset == preset
    assert built_sizes(model) == DOCUMENTED[preset]


def test_paper_preset_is_the_default_and_matches_the_signature_defaults():
    model = SACSVG("Pendulum-v1", **SMALL)
    assert built_sizes(model) == DOCUMENTED["paper"]
    parameters = inspect.signature(SACSVG.__init__).parameters
    assert parameters["preset"].default == "paper"
    for key, value in SAC_SVG_PRESETS["paper"].items():
        # FROM_PRESET: resolved at construction (so that "given" can be told apart), to the paper's value
        assert parameters[key].default is FROM_PRESET, key
        if key not in ("policy_kwargs", "dynamics_kwargs", *SMALL):
            built, expected = getattr(model, key), list(value) if isinstance(value, tuple) else value
            assert (list(built) if isinstance(value, tuple) else built) == expected, key


def test_every_argument_a_preset_sets_defaults_to_from_preset_and_is_resolved():
    fields = [field.name for field in dataclasses.fields(PresetArguments) if field.name != "given"]
    assert sorted(fields) == sorted(PRESET_ARGUMENTS)
    for cls in (SACSVG, TQCSVG):
        parameters = inspect.signature(cls.__init__).parameters
        for table in cls.presets.values():
            assert set(table) <= set(PRESET_ARGUMENTS)
        assert [name for name in parameters if parameters[name].default is FROM_PRESET] == [
            name for name in parameters if name in PRESET_ARGUMENTS
        ]
    assert pickle.loads(pickle.dumps(FROM_PRESET)) is FROM_PRESET  # a pickled signature default stays the sentinel
    resolved = resolved_arguments(SACSVG, env="Pendulum-v1", preset="cpu", batch_size=1024)
    assert FROM_PRESET not in resolved.values() and resolved["model_trainer"] == "mle"
    assert (resolved["batch_size"], resolved["learning_rate"]) == (1024, SAC_SVG_PRESETS["cpu"]["learning_rate"])

    # the paper's model is RecurrentDynamics' own defaults, so dynamics_kwargs={} means the same model
    dynamics_defaults = {
        k: p.default
        for k, p in inspect.signature(RecurrentDynamics.__init__).parameters.items()
        if k in SAC_SVG_PRESETS["paper"]["dynamics_kwargs"]
    }
    assert dynamics_defaults == SAC_SVG_PRESETS["paper"]["dynamics_kwargs"]


def test_explicit_arguments_win_and_dicts_merge_key_by_key():
    model = SACSVG(
        "MlpPolicy",
        "Pendulum-v1",
        5e-4,  # a positional argument is explicit too
        preset="cpu",
        batch_size=1024,  # explicit, although equal to the paper's (and the signature's) default
        policy_kwargs=dict(activation_fn=nn.Tanh),
        dynamics_kwargs=dict(gru_hidden=16),
        **SMALL,
    )
    sizes = built_sizes(model)
    assert (model.learning_rate, sizes["batch_size"]) == (5e-4, 1024)
    assert sizes["net_arch"] == [128, 128] and model.policy.activation_fn is nn.Tanh
    assert sizes["gru"] == (16, 1) and sizes["encoder"] == [64, 64]
    assert sizes["model_gradient_steps"] == 1 and sizes["value_expansion_starts"] == 2000


def test_invariant_preset_sizes_its_critic_for_the_trainer_in_use():
    cpu_critic = InvariantModelTrainer.preset_kwargs["cpu"]
    model = InvariantSACSVG("Pendulum-v1", preset="cpu", model_trainer_kwargs=dict(invariance_weight=2.0), **SMALL)
    assert widths(model.model_trainer.critic) == [*cpu_critic["critic_hidden"], cpu_critic["critic_output_dim"]] == [64, 32]
    assert model.model_trainer.invariance_weight == 2.0
    assert built_sizes(model)["gru"] == (64, 1)
    assert widths(InvariantSACSVG("Pendulum-v1", **SMALL).model_trainer.critic) == [512, 128]
    assert widths(SACSVG("Pendulum-v1", preset="cpu", model_trainer="invariant", **SMALL).model_trainer.critic) == [64, 32]
    # the MLE trainer has no critic: the invariant trainer's keys must not reach it
    assert (
        type(InvariantSACSVG("Pendulum-v1", preset="cpu", model_trainer="mle", **SMALL).model_trainer).__name__
        == "MLEModelTrainer"
    )


def test_unknown_preset_is_a_clear_error():
    with pytest.raises(ValueError, match=r"Unknown preset 'gpu'. Available: \['cpu', 'paper'\]"):
        SACSVG("Pendulum-v1", preset="gpu")


def test_preset_survives_save_and_load(tmp_path):
    model = SACSVG("Pendulum-v1", preset="cpu", **SMALL)
    model.save(tmp_path / "model.zip")
    loaded = SACSVG.load(tmp_path / "model.zip", device="cpu")
    assert loaded.preset == "cpu" and built_sizes(loaded) == DOCUMENTED["cpu"]


# ---------------------------------------------------------------- the cost warning


class StopAt(BaseCallback):
    """Ends learn() at ``steps`` environment steps, so that a long requested run costs a few hundred steps."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.steps


def fake_clock(monkeypatch, model: SACSVG, seconds_per_step: float) -> None:
    """The estimate's clock reads ``seconds_per_step`` per environment step taken: a steady, known cost."""
    monkeypatch.setattr(cost_estimate, "now", lambda: model.num_timesteps * seconds_per_step)


def cost_warnings(model: SACSVG, total_timesteps: int, stop_at: int = 150) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(total_timesteps, callback=StopAt(stop_at), reset_num_timesteps=False)
    return [str(w.message) for w in caught if issubclass(w.category, RunCostWarning)]


def test_warns_once_for_a_long_projected_run_on_cpu(monkeypatch):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    fake_clock(monkeypatch, model, 5.0)
    messages = cost_warnings(model, 10_000)
    assert len(messages) == 1, messages
    message = messages[0]
    assert "5000 ms" in message and "learn(10,000)" in message and "about 14 h" in message  # 5 s x 10k steps
    assert "preset='cpu'" in message and "device='cuda'" in message and "cost_warning_hours=None" in message
    assert model.num_timesteps == 150
    assert cost_warnings(model, 10_000, stop_at=300) == []  # once per model, not once per learn()


def test_quiet_for_a_short_run_at_the_same_cost(monkeypatch):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    fake_clock(monkeypatch, model, 5.0)
    assert cost_warnings(model, 200, stop_at=200) == []  # 200 steps x 5 s: 17 minutes
    assert cost_warnings(model, 10_000, stop_at=350) != []  # the same model and clock, asked for 10k more steps


@pytest.mark.parametrize("settings", [dict(cost_warning_hours=None), dict(preset="cpu"), dict(cost_warning_hours=20.0)])
def test_quiet_when_silenced_for_the_cpu_preset_or_under_the_threshold(monkeypatch, settings):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(**settings))
    fake_clock(monkeypatch, model, 5.0)
    assert cost_warnings(model, 10_000) == []


def test_no_estimate_on_a_gpu():
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    callback = StopAt(10)
    assert (
        isinstance(with_cost_estimate(model, callback), BaseCallback) and with_cost_estimate(model, callback) is not callback
    )
    model.device = th.device("cuda")
    assert with_cost_estimate(model, callback) is callback and with_cost_estimate(model, None) is None


# ---------------------------------------------------------------- rl-zoo3: -params preset:cpu


@pytest.mark.parametrize("algo", ["sac_svg", "invariant_sac_svg"])
def test_zoo_params_preset_replaces_the_yml_sizes_and_keeps_the_rest(algo, tmp_path, capsys):
    """``-params preset:cpu model_gradient_steps:2`` on a MuJoCo entry that spells out the paper's sizes."""
    overrides = {"preset": "cpu", "model_gradient_steps": 2, "buffer_size": 1000}
    manager = experiment_manager(algo, "HalfCheetah-v4", tmp_path, overrides)
    model, saved = manager.setup_experiment()
    try:
        assert built_sizes(model) == {**DOCUMENTED["cpu"], "model_gradient_steps": 2}  # the yml's 2 x 512 decoder too
        assert model.target_entropy_schedule is not None and model.tau == 0.005  # the entry's other keys stay
        # what is printed and saved (config.yml) is what the run uses: the preset's values, the yml's and the
        # command line's over them
        cpu = SAC_SVG_PRESETS["cpu"]
        assert saved["preset"] == "cpu" and saved["model_gradient_steps"] == 2
        assert (saved["learning_rate"], saved["batch_size"], saved["policy_kwargs"]) == (3e-4, 256, dict(net_arch=[128, 128]))
        assert saved["dynamics_kwargs"] == cpu["dynamics_kwargs"]  # the yml's 2 x 512 decoder replaced too
        assert model.learning_rate == saved["learning_rate"] and model.batch_size == saved["batch_size"]
        printed = capsys.readouterr().out
        assert "('learning_rate', 0.0003)" in printed and "0.0001" not in printed and "Default hyperparameters" not in printed
        assert "Loading hyperparameters from" in printed  # rl-zoo3's other lines stay
        with open(Path(manager.params_path) / "config.yml") as file:
            assert yaml.load(file, Loader=yaml.UnsafeLoader)["batch_size"] == 256
        if algo == "invariant_sac_svg":
            assert widths(model.model_trainer.critic) == [64, 32]
            assert saved["model_trainer_kwargs"] == {"invariance_weight": 1.0, **InvariantModelTrainer.preset_kwargs["cpu"]}
    finally:
        model.env.close()


@pytest.mark.parametrize("yml_rule", ["disagreement", None])
def test_zoo_params_preset_keeps_the_yml_trust_rule_a_choice_not_a_size(yml_rule, tmp_path):
    """``-params preset:cpu`` on a yml entry that names a trust rule and a size: the size goes, the rule stays."""
    entry = dict(n_timesteps=100, policy="MlpPolicy", preset="cpu", batch_size=1024, buffer_size=1000)
    if yml_rule is not None:
        entry["expansion_trust"] = yml_rule
    config = tmp_path / "sac_svg.yml"
    config.write_text(yaml.safe_dump({"Pendulum-v1": entry}))
    manager = experiment_manager("sac_svg", "Pendulum-v1", tmp_path, {"preset": "cpu"}, config=config)
    model, saved = manager.setup_experiment()
    try:
        expected = yml_rule or SAC_SVG_PRESETS["cpu"]["expansion_trust"]  # without one in the yml: the preset's
        assert model.expansion_trust == saved["expansion_trust"] == expected
        assert isinstance(model.expansion_trust_rule, EXPANSION_TRUST[expected])  # the rule the agent trains with
        assert model.batch_size == saved["batch_size"] == SAC_SVG_PRESETS["cpu"]["batch_size"] != entry["batch_size"]
    finally:
        model.env.close()


# ---------------------------------------------------------------- benchmarks/presets_vs_sac.py tables


def test_benchmark_tables_from_partial_records():
    from benchmarks import presets_vs_sac as bench

    timing = [
        dict(algorithm=a, env="Humanoid-v4", repeat=r, steps=300, seconds_per_step=s)
        for a, values in {"SAC": [0.020, 0.030], "SACSVG-cpu": [0.050, 0.090], "InvariantSACSVG-cpu": [0.070, 0.061]}.items()
        for r, s in enumerate(values)
    ]
    rows = {
        line.split(" | ")[0].strip("| "): line for line in bench.timing_lines(timing, ["Humanoid-v4"]) if line.startswith("| ")
    }
    assert "| 50.0 | 2.50x |" in rows["SACSVG-cpu"] and rows["SACSVG-cpu"].endswith("| met |")  # best of repeats: 50 / 20
    assert "| 61.0 | 3.05x |" in rows["InvariantSACSVG-cpu"] and rows["InvariantSACSVG-cpu"].endswith("| missed |")
    learning = [
        dict(
            algorithm="SAC",
            env="HalfCheetah-v4",
            seed=0,
            checkpoints=[10_000, 20_000],
            returns=[1.0, 100.0],
            seconds_per_step=0.01,
        ),
        dict(
            algorithm="SACSVG-cpu",
            env="HalfCheetah-v4",
            seed=0,
            checkpoints=[10_000, 20_000],
            returns=[5.0, 90.0],
            seconds_per_step=0.02,
        ),
    ]
    text = "\n".join(bench.learning_lines(learning, ["HalfCheetah-v4", "Humanoid-v4"], [0, 1]))
    assert "SACSVG-cpu: mean return 90 at 20k (1 seed), below SAC's 100 (1 seed)" in text
    assert (
        "Not run yet on HalfCheetah-v4: SAC seed 1, SACSVG-cpu seed 1, InvariantSACSVG-cpu seed 0, InvariantSACSVG-cpu seed 1."
        in text
    )
    assert "Humanoid-v4: no learning run done yet (all 6 to do)." in text


def test_a_trainer_instance_keeps_its_sizes_under_any_preset():
    from sb3_invariant_mbrl.trainers import MLEModelTrainer

    trainer = MLEModelTrainer(
        dynamics_kwargs=dict(encoder_hidden=(8,), latent_dim=8, gru_hidden=8, gru_layers=1), batch_size=16
    )
    for preset in ("paper", "cpu"):
        model = SACSVG("Pendulum-v1", preset=preset, model_trainer=copy.deepcopy(trainer), **SMALL)
        assert model.model_trainer.batch_size == 16 and model.model_trainer.rollout_model.gru_hidden == 8


class TaggedReplayBuffer(ReplayBuffer):
    """SB3's buffer under another class, to see that ``replay_buffer_class`` builds the buffer."""


@pytest.mark.parametrize("cls", [SACSVG, TQCSVG])
def test_every_constructor_argument_reaches_the_model(cls):
    """The explicit pass-through of SACSVG's and TQCSVG's ``__init__``: an argument left out would keep SB3's default."""
    given = dict(
        learning_rate=2e-4,
        buffer_size=777,
        learning_starts=11,
        batch_size=33,
        tau=0.01,
        gamma=0.9,
        gradient_steps=2,
        ent_coef=0.3,
        target_update_interval=3,
        horizon=2,
        reward_net_arch=[7],
        termination_net_arch=[5],
        model_learning_rate=2e-3,
        model_batch_size=9,
        model_gradient_steps=3,
        model_horizon=2,
        model_max_grad_norm=0.5,
        value_expansion_starts=13,
        expansion_trust=None,
        obs_std_bounds=(0.2, 5.0),
        cost_warning_hours=None,
        stats_window_size=7,
        verbose=0,
        seed=3,
    )
    if cls is TQCSVG:
        given["top_quantiles_to_drop_per_net"] = 3
    given.update(sde_sample_freq=3, use_sde_at_warmup=True, tensorboard_log="runs-not-written")
    noise = NormalActionNoise(mean=np.zeros(1), sigma=np.full(1, 0.1))
    model = cls(
        "Pendulum-v1",
        preset="cpu",
        device="cpu",
        train_freq=2,
        action_noise=noise,
        replay_buffer_class=TaggedReplayBuffer,
        replay_buffer_kwargs=dict(handle_timeout_termination=False),  # SB3's default is True
        **given,
    )
    assert model.train_freq.frequency == 2
    assert model.action_noise is noise
    assert type(model.replay_buffer) is TaggedReplayBuffer and not model.replay_buffer.handle_timeout_termination
    for name, value in given.items():
        built = getattr(model, name) if hasattr(model, name) else getattr(model, f"_{name}")  # SB3 hides a few
        assert (list(built) if isinstance(built, (list, tuple)) else built) == (
            list(value) if isinstance(value, (list, tuple)) else value
        ), name
