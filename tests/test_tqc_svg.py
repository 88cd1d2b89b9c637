"""TQCSVG: sb3-contrib's TQC with SAC-SVG's world model; with horizon 0 it is TQC, bit for bit."""

import csv
import inspect
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import TQC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

from sb3_invariant_mbrl import SACSVG, TQCSVG, InvariantTQCSVG, ModelTestErrorCallback
from sb3_invariant_mbrl.algorithms.policies import NormalizedFlattenExtractor
from sb3_invariant_mbrl.algorithms.value_expansion import sac_actor_loss
from sb3_invariant_mbrl.trainers import InvariantModelTrainer
from tests.conftest import tiny_sac_svg_kwargs
from tests.test_save_load import state_equal
from tests.test_zoo import TINY

#: Tiny critics: 2 critics of 5 quantiles, 1 dropped per critic (so that truncation matters).
QUANTILES = dict(n_quantiles=5, n_critics=2)


def tiny(**overrides):
    kwargs = tiny_sac_svg_kwargs(policy_kwargs=dict(net_arch=[32, 32], **QUANTILES), top_quantiles_to_drop_per_net=1)
    kwargs.update(overrides)
    return kwargs


def logged(model) -> dict:
    return dict(model.logger.name_to_value)


def widths(module: nn.Module) -> list[int]:
    return [layer.out_features for layer in module.modules() if isinstance(layer, nn.Linear)]


# ---------------------------------------------------------------- horizon 0 is TQC


@pytest.mark.parametrize("extractor", [NormalizedFlattenExtractor, FlattenExtractor])
def test_horizon_0_gives_sb3_contrib_tqc_losses_and_parameters_on_the_same_batch(extractor):
    policy_kwargs = dict(net_arch=[32, 32], features_extractor_class=extractor, **QUANTILES)
    svg = TQCSVG("Pendulum-v1", **tiny(horizon=0, learning_starts=300, policy_kwargs=policy_kwargs))
    svg.learn(300)  # 300 random steps, no gradient step yet
    assert svg.model_trainer is None and svg.world_model is None
    svg._sync_input_statistics()

    tqc = TQC(
        "MlpPolicy",
        "Pendulum-v1",
        learning_rate=svg.learning_rate,
        batch_size=svg.batch_size,
        ent_coef="auto_0.1",
        top_quantiles_to_drop_per_net=1,
        policy_kwargs=policy_kwargs,
        seed=1,
        device="cpu",
    )
    tqc.policy.load_state_dict(svg.policy.state_dict())
    tqc.replay_buffer = svg.replay_buffer
    ours, theirs = train_on_seeded_batches(svg), train_on_seeded_batches(tqc)
    for key in ("train/actor_loss", "train/critic_loss", "train/ent_coef_loss", "train/ent_coef"):
        assert ours["log"][key] == theirs["log"][key], key
    assert ours["log_alpha"] == theirs["log_alpha"]
    assert len(ours["parameters"]) == len(theirs["parameters"])  # actor, critics and target critics
    assert all(th.equal(a, b) for a, b in zip(ours["parameters"], theirs["parameters"]))


def train_on_seeded_batches(algo) -> dict:
    """Three gradient steps with the global RNGs seeded alike; what the step changed."""
    algo.set_logger(configure(None, []))
    np.random.seed(123)
    th.manual_seed(123)
    algo.train(gradient_steps=3, batch_size=algo.batch_size)
    parameters = [p.detach().clone() for p in [*algo.policy.parameters(), *algo.critic_target.parameters()]]
    return dict(log=logged(algo), parameters=parameters, log_alpha=algo.log_ent_coef.item())


def test_value_expansion_ends_on_the_mean_of_all_quantiles_of_all_critics():
    """With one action (H=1) the expansion is TQC's actor loss: untruncated mean over quantiles and critics."""
    model = TQCSVG("Pendulum-v1", **tiny(horizon=1))
    model.learn(150)
    data = model.replay_buffer.sample(64)
    actions, log_prob = model.actor.action_log_prob(data.observations)
    alpha = th.tensor(0.3)
    quantiles = model.critic(data.observations, actions)  # batch x critics x quantiles
    expected = sac_actor_loss(log_prob.reshape(-1, 1), quantiles.mean(dim=(1, 2)).reshape(-1, 1), alpha)
    got, _ = model._value_expansion(data.observations, actions, log_prob, alpha)
    assert th.allclose(got, expected, atol=1e-5)
    # a terminal value of the truncated mean or of the lowest critic would differ
    truncated = th.sort(quantiles.reshape(64, -1)).values[:, : quantiles.shape[1] * (quantiles.shape[2] - 1)].mean(dim=1)
    lowest = quantiles.mean(dim=2).min(dim=1).values
    for other in (truncated, lowest):
        assert not th.allclose(got, sac_actor_loss(log_prob.reshape(-1, 1), other.reshape(-1, 1), alpha), atol=1e-5)


# ---------------------------------------------------------------- construction


class CountSteps(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def _on_step(self) -> bool:
        self.calls += 1
        return True


@pytest.mark.parametrize(
    "make, kwargs, message",
    [
        (lambda: "CartPole-v1", {}, "continuous .*Box. actions only"),
        (lambda: "Pendulum-v1", {"horizon": -1}, r"horizon must be an integer >= 0 \(0 is plain TQC\)"),
        (lambda: "Pendulum-v1", {"model_trainer": "nope"}, "Unknown model_trainer"),
        (lambda: "Pendulum-v1", {"optimize_memory_usage": True}, "optimize_memory_usage=True drops next_observations"),
        (lambda: "Pendulum-v1", {"n_steps": 3}, "n_steps=3 gives n-step returns"),
        (
            lambda: "Pendulum-v1",
            {"top_quantiles_to_drop_per_net": -1},
            "top_quantiles_to_drop_per_net must be an integer >= 0",
        ),
        (lambda: "Pendulum-v1", {"top_quantiles_to_drop_per_net": 5}, "drops every one of the critic's 5 quantiles"),
        (lambda: "Pendulum-v1", {"policy_kwargs": dict(n_critics=0)}, r"^policy_kwargs n_critics must be an integer >= 1"),
        (lambda: "Pendulum-v1", {"policy_kwargs": dict(n_quantiles=0)}, r"^policy_kwargs n_quantiles must be an integer >= 1"),
        (lambda: "Pendulum-v1", {"policy_kwargs": dict(n_quantiles=2.5)}, "n_quantiles must be an integer >= 1, got 2.5"),
        (lambda: "Pendulum-v1", {"buffer_size": 2}, "fewer than the 3 transitions.*horizon=0 for plain TQC"),
        (
            lambda: VecNormalize(make_vec_env("Pendulum-v1")),
            {},
            r"VecNormalize\(norm_obs=True\) is not supported: TQCSVG normalizes",
        ),
    ],
)
def test_bad_input_gets_a_clear_error(make, kwargs, message):
    with pytest.raises(ValueError, match=message):
        TQCSVG(make(), **tiny(**kwargs))


def test_quantile_critics_are_checked_before_anything_is_built(monkeypatch):
    def built(self):
        raise AssertionError("_setup_model ran before the check")

    monkeypatch.setattr(TQC, "_setup_model", built)
    for policy_kwargs in (dict(n_critics=0), dict(n_quantiles=0), dict(n_quantiles=1)):
        with pytest.raises(ValueError, match="n_critics|n_quantiles"):
            TQCSVG("Pendulum-v1", **{**tiny(), "policy_kwargs": policy_kwargs})


def test_explicit_signature_documents_every_argument_and_matches_sacsvg():
    tqc = inspect.signature(TQCSVG.__init__).parameters
    sac = inspect.signature(SACSVG.__init__).parameters
    assert [name for name in tqc if name != "top_quantiles_to_drop_per_net"] == list(sac)
    assert all(tqc[name].default == sac[name].default for name in sac), "a default differs from SACSVG's"
    assert (
        tqc["top_quantiles_to_drop_per_net"].default
        == inspect.signature(TQC).parameters["top_quantiles_to_drop_per_net"].default
    )
    undocumented = [name for name in tqc if name != "self" and f":param {name}:" not in TQCSVG.__doc__]
    assert undocumented == []
    # the invariant variant: TQCSVG's constructor itself, only the trainer that model_trainer=None stands for changed
    assert InvariantTQCSVG.__init__ is TQCSVG.__init__ and tqc["model_trainer"].default is None
    assert (TQCSVG.default_model_trainer, InvariantTQCSVG.default_model_trainer) == ("mle", "invariant")
    assert isinstance(InvariantTQCSVG("Pendulum-v1", **tiny()).model_trainer, InvariantModelTrainer)


def test_horizon_0_warnings_name_tqc_not_sac():
    with pytest.warns(UserWarning, match=r"horizon=0 is plain TQC with no world model: model_trainer_kwargs"):
        model = TQCSVG("Pendulum-v1", **tiny(horizon=0, model_trainer_kwargs=dict(detach_feedback=True)))
    with pytest.warns(UserWarning, match="horizon=0 is plain TQC with no world model; no model error is logged"):
        model.learn(10, callback=ModelTestErrorCallback(eval_freq=5))


@pytest.mark.parametrize("preset", ["paper", "cpu"])
def test_presets_are_sacsvgs_with_tqc_quantile_critics(preset):
    tqc, sac = (cls("Pendulum-v1", preset=preset, buffer_size=1000, device="cpu") for cls in (TQCSVG, SACSVG))
    assert tqc.preset == preset and tqc.top_quantiles_to_drop_per_net == 2
    assert (tqc.critic.n_quantiles, tqc.critic.n_critics) == (25, 2)
    assert widths(tqc.critic.q_networks[0])[:-1] == widths(sac.critic.qf0)[:-1]
    assert widths(tqc.actor.latent_pi) == widths(sac.actor.latent_pi) == ([128, 128] if preset == "cpu" else [512] * 4)
    for attribute in (
        "learning_rate",
        "batch_size",
        "ent_coef",
        "model_batch_size",
        "model_gradient_steps",
        "value_expansion_starts",
        "dynamics_kwargs",
    ):
        assert getattr(tqc, attribute) == getattr(sac, attribute), attribute
    assert widths(tqc.model_trainer.rollout_model) == widths(sac.model_trainer.rollout_model)


# ---------------------------------------------------------------- learning and the SB3 API


def test_short_learn_on_two_envs_with_callbacks_and_the_model_error_callback(tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    counter = CountSteps()
    model = TQCSVG(env=env, **tiny())
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, callback=[counter, ModelTestErrorCallback(eval_freq=50)])
    assert model.num_timesteps == 300 and counter.calls == 150 and model.replay_buffer.n_envs == 2
    with (tmp_path / "progress.csv").open() as file:
        rows = list(csv.DictReader(file))
    scored = [row for row in rows if row.get("model_error/model/h1")]
    assert len(scored) >= 2 and all(np.isfinite(float(row["model_error/model/h1"])) for row in scored)
    last = rows[-1]
    assert float(last["train/value_expansion"]) == 1.0
    for key in ("train/model_loss", "train/reward_loss", "train/termination_loss", "train/actor_loss", "train/critic_loss"):
        assert np.isfinite(float(last[key])), key
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2, 1) and np.all(np.abs(actions) <= 2.0)


def test_same_seed_same_run_and_the_world_model_shapes_the_actor():
    def run(**overrides):
        return TQCSVG("Pendulum-v1", **tiny(**overrides)).learn(220)

    first, second, without_expansion = run(), run(), run(value_expansion_starts=10_000)
    for a, b in zip(first.policy.parameters(), second.policy.parameters()):
        assert th.equal(a, b)
    # the same model training, only the actor's loss differs: value expansion reaches the actor
    assert not all(th.equal(a, b) for a, b in zip(first.actor.parameters(), without_expansion.actor.parameters()))


def test_save_and_load_keep_the_trainer_state_and_the_predictions(tmp_path):
    model = InvariantTQCSVG("Pendulum-v1", **tiny(model_trainer_kwargs=dict(critic_hidden=(16,), critic_output_dim=8)))
    model.learn(200)
    model.save(tmp_path / "tqc_svg")
    loaded = InvariantTQCSVG.load(tmp_path / "tqc_svg", device="cpu")
    assert type(loaded) is InvariantTQCSVG and type(loaded.model_trainer).__name__ == "InvariantModelTrainer"
    assert (loaded.top_quantiles_to_drop_per_net, loaded.critic.n_quantiles, loaded.horizon) == (1, 5, 3)
    saved, restored = model.get_parameters(), loaded.get_parameters()
    assert set(saved["world_model"]) == {"normalizer", "trainer", "reward_model", "termination_model", "head_optimizer"}
    for part in ("world_model", "policy", "critic.optimizer"):
        assert part in saved and state_equal(saved[part], restored[part]), part
    assert saved["world_model"]["trainer"]["optimizer"]["state"], "the trainer's Adam state is part of what is saved"
    observations = np.stack([gym.make("Pendulum-v1").reset(seed=s)[0] for s in range(4)])
    np.testing.assert_array_equal(
        model.predict(observations, deterministic=True)[0], loaded.predict(observations, deterministic=True)[0]
    )
    loaded.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=1))
    loaded.learn(150, reset_num_timesteps=False)  # training goes on from the loaded state
    assert loaded.num_timesteps == 350 and np.isfinite(logged(loaded)["train/model_loss"])


def test_invariant_variant_fits_two_models_with_the_invariance_term():
    model = InvariantTQCSVG("Pendulum-v1", **tiny(model_trainer_kwargs=dict(critic_hidden=(16,), critic_output_dim=8)))
    assert isinstance(model, TQCSVG) and type(model.model_trainer).__name__ == "InvariantModelTrainer"
    model.learn(200)
    values = logged(model)
    assert values["train/value_expansion"] == 1.0
    assert any("invariance" in key and np.isfinite(value) for key, value in values.items()), sorted(values)


# ---------------------------------------------------------------- rl-zoo3


def test_zoo_trains_tqc_svg_with_the_cpu_preset_and_our_class_loads_it(tmp_path):
    command = [sys.executable, "-m", "sb3_invariant_mbrl.zoo", "train", "--algo", "tqc_svg", "--env", "Pendulum-v1", *TINY]
    command += ["-f", "tmp", "--verbose", "0", "-params", "preset:cpu", "learning_starts:100", "value_expansion_starts:200"]
    result = subprocess.run(
        command, cwd=tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=240
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    run = tmp_path / "tmp" / "tqc_svg" / "Pendulum-v1_1"
    model = TQCSVG.load(run / "Pendulum-v1.zip", device="cpu")
    assert type(model) is TQCSVG and model.num_timesteps == 300 and model.value_expansion_starts == 200
    # the CPU preset replaced the yml's Pendulum sizes (64-wide nets, lr 1e-3, model batch 64); the quantiles stay TQC's
    assert widths(model.actor.latent_pi) == [128, 128] and model.learning_rate == 3e-4 and model.model_batch_size == 256
    assert (model.critic.n_quantiles, model.critic.n_critics, model.top_quantiles_to_drop_per_net) == (25, 2, 2)
    with np.load(run / "evaluations.npz") as evaluations:
        assert list(evaluations["timesteps"]) == [150, 300]


def test_bare_preset_name_on_the_command_line_is_quoted_for_rl_zoo3():
    from sb3_invariant_mbrl.zoo.__main__ import with_quoted_names

    args = ["-params", "preset:cpu", "horizon:5", "preset:'paper'", "my_preset:cpu"]
    assert with_quoted_names(args) == ["-params", "preset:'cpu'", "horizon:5", "preset:'paper'", "my_preset:cpu"]
