"""SACSVG behaves like an SB3 algorithm, and with horizon 0 it is SB3's SAC."""

import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import FlattenExtractor

from sb3_invariant_mbrl import SACSVG, TargetEntropySchedule
from sb3_invariant_mbrl.algorithms.policies import NormalizedFlattenExtractor
from sb3_invariant_mbrl.algorithms.sac_svg import DEFAULT_TOTAL_TIMESTEPS
from tests.conftest import tiny_sac_svg_kwargs


def trained(steps: int = 250, env="Pendulum-v1", **overrides) -> SACSVG:
    model = SACSVG(env, **tiny_sac_svg_kwargs(**overrides))
    return model.learn(steps)


def logged(model) -> dict:
    return dict(model.logger.name_to_value)


# ---------------------------------------------------------------- construction


def test_constructor_accepts_env_id_alone_and_sb3_style_and_keywords():
    for model in (
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs()),
        SACSVG("MlpPolicy", "Pendulum-v1", **tiny_sac_svg_kwargs()),
        SACSVG(policy="MlpPolicy", env="Pendulum-v1", **tiny_sac_svg_kwargs()),
        SACSVG(env=gym.make("Pendulum-v1"), **tiny_sac_svg_kwargs()),
    ):
        assert model.observation_space.shape == (3,)
        assert isinstance(model.actor.features_extractor, NormalizedFlattenExtractor)


def test_learn_has_a_documented_default_number_of_steps():
    assert inspect.signature(SACSVG.learn).parameters["total_timesteps"].default == DEFAULT_TOTAL_TIMESTEPS == 200_000


def test_defaults_follow_the_reference():
    model = SACSVG("Pendulum-v1")
    assert (model.horizon, model.batch_size, model.model_batch_size, model.model_gradient_steps) == (3, 1024, 512, 4)
    assert model.learning_starts == 1000 and model.value_expansion_starts == 10_000
    assert model.learning_rate == 1e-4 and model.model_learning_rate == 1e-3 and model.tau == 0.005
    assert th.exp(model.log_ent_coef).item() == pytest.approx(0.1)
    assert model.policy.net_arch == [512] * 4


class ImageEnv(gym.Env):
    observation_space = spaces.Box(0, 255, shape=(3, 8, 8), dtype=np.uint8)
    action_space = spaces.Box(-1, 1, shape=(1,))


class DictEnv(gym.Env):
    observation_space = spaces.Dict({"a": spaces.Box(-1, 1, shape=(2,))})
    action_space = spaces.Box(-1, 1, shape=(1,))


@pytest.mark.parametrize(
    "make, kwargs, message",
    [
        (lambda: "CartPole-v1", {}, "continuous .*Box. actions only.*Discrete"),
        (ImageEnv, {}, "image observations are not supported"),
        (DictEnv, {}, "FlattenObservation"),
        (lambda: "Pendulum-v1", {"horizon": -1}, "horizon must be an integer >= 0"),
        (lambda: "Pendulum-v1", {"model_trainer": "nope"}, r"Unknown model_trainer .nope.. Available: .*mle"),
        (lambda: "Pendulum-v1", {"optimize_memory_usage": True}, "optimize_memory_usage=True drops next_observations"),
    ],
)
def test_bad_input_gets_a_clear_error(make, kwargs, message):
    with pytest.raises(ValueError, match=message):
        SACSVG(make(), **tiny_sac_svg_kwargs(**kwargs))


def test_model_trainer_can_be_a_name_a_class_or_an_instance():
    from sb3_invariant_mbrl import MLEModelTrainer

    by_class = SACSVG(
        "Pendulum-v1", **tiny_sac_svg_kwargs(model_trainer=MLEModelTrainer, model_trainer_kwargs={"detach_feedback": False})
    )
    assert by_class.model_trainer.detach_feedback is False
    instance = MLEModelTrainer(
        dynamics_kwargs=dict(gru_hidden=8, latent_dim=8, encoder_hidden=(8,), gru_layers=1), batch_size=8
    )
    without_trainer_settings = {
        k: v
        for k, v in tiny_sac_svg_kwargs(model_trainer=instance).items()
        if k not in ("dynamics_kwargs", "model_batch_size")
    }
    by_instance = SACSVG("Pendulum-v1", **without_trainer_settings)
    assert by_instance.model_trainer.model.gru_hidden == 8 and not instance.is_setup
    # the instance's own settings are what the algorithm reports (and its learning rate drives the heads)
    assert (by_instance.model_batch_size, by_instance.dynamics_kwargs["gru_hidden"]) == (8, 8)
    assert by_instance.world_model.head_optimizer.param_groups[0]["lr"] == instance.learning_rate


# ---------------------------------------------------------------- horizon 0 is SAC


@pytest.mark.parametrize("extractor", [NormalizedFlattenExtractor, FlattenExtractor])
def test_horizon_0_has_no_world_model_and_gives_sb3_sac_losses_on_the_same_batch(extractor):
    policy_kwargs = dict(net_arch=[32, 32], features_extractor_class=extractor)
    svg = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=0, learning_starts=300, policy_kwargs=policy_kwargs))
    svg.learn(300)  # collects 300 random steps, no gradient step yet
    assert svg.model_trainer is None and svg.world_model is None
    svg._sync_input_statistics()

    sac = SAC(
        "MlpPolicy",
        "Pendulum-v1",
        learning_rate=svg.learning_rate,
        batch_size=svg.batch_size,
        ent_coef="auto_0.1",
        policy_kwargs=policy_kwargs,
        seed=1,
        device="cpu",
    )
    sac.policy.load_state_dict(svg.policy.state_dict())
    sac.replay_buffer = svg.replay_buffer
    for algo in (svg, sac):
        algo.set_logger(configure(None, []))
    results = []
    for algo in (svg, sac):
        np.random.seed(123)
        th.manual_seed(123)
        algo.train(gradient_steps=3, batch_size=algo.batch_size)
        results.append((logged(algo), [p.detach().clone() for p in algo.policy.parameters()], algo.log_ent_coef.item()))
    (svg_log, svg_params, svg_alpha), (sac_log, sac_params, sac_alpha) = results
    for key in ("train/actor_loss", "train/critic_loss", "train/ent_coef_loss", "train/ent_coef"):
        assert svg_log[key] == sac_log[key], key
    assert svg_alpha == sac_alpha
    for ours, theirs in zip(svg_params, sac_params):
        assert th.equal(ours, theirs)
    assert "model" not in svg.phase_timer.seconds


# ---------------------------------------------------------------- training


def test_training_logs_model_reward_and_termination_losses_next_to_sac_figures():
    model = trained(250)
    values = logged(model)
    for key in (
        "train/model_loss",
        "train/reward_loss",
        "train/termination_loss",
        "train/actor_loss",
        "train/critic_loss",
        "train/ent_coef",
    ):
        assert key in values and np.isfinite(values[key]), key
    assert values["train/value_expansion"] == 1.0


def test_actor_uses_sac_loss_until_value_expansion_starts():
    model = trained(250, value_expansion_starts=10_000)
    assert logged(model)["train/value_expansion"] == 0.0


def test_observation_normalizer_tracks_the_buffer_and_reaches_every_network():
    model = trained(250)
    stored = model.replay_buffer.observations[: model.replay_buffer.pos, 0]
    np.testing.assert_allclose(model.obs_normalizer.mean.numpy(), stored.mean(axis=0), rtol=1e-4, atol=1e-5)
    expected_std = np.clip(stored.std(axis=0), 0.1, 10)
    np.testing.assert_allclose(model.obs_normalizer.std.numpy(), expected_std, rtol=1e-3)
    for network in (model.actor, model.critic, model.critic_target):
        np.testing.assert_allclose(network.features_extractor.statistics.std.numpy(), model.obs_normalizer.std.numpy())


def test_target_entropy_schedule_follows_the_reference_formula():
    schedule = TargetEntropySchedule(init=-2.0, final=-8.0, decay=0.0625)
    assert schedule(1.0) == -2.0 and schedule(0.0) == -8.0
    assert schedule(0.5) == pytest.approx(-8.0 + 6.0 * 0.5**0.0625)
    model = trained(300, target_entropy=(0.0, -2.0, 1.0))
    assert logged(model)["train/target_entropy"] == pytest.approx(-2.0 * (1 - 0.0), abs=0.02)


def test_non_finite_model_loss_skips_the_update_and_keeps_the_weights():
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    model.learn(150)
    before = {k: v.clone() for k, v in model.model_trainer.model.state_dict().items()}
    real_sampler = model.world_model.sampler

    def corrupted_sampler(batch_size):
        windows = real_sampler(batch_size)
        windows.observations[-1, 0, 0] = np.nan  # one bad value is enough to poison the loss
        return windows

    model.world_model.sampler = corrupted_sampler
    with pytest.warns(RuntimeWarning, match="skipped a model update"):
        model.train(gradient_steps=2, batch_size=16)
    for key, value in model.model_trainer.model.state_dict().items():
        assert th.equal(value, before[key]), key
    assert model.model_trainer.skipped_updates == 2 * model.model_gradient_steps


def test_same_seed_gives_the_same_run_on_cpu():
    first, second = trained(220), trained(220)
    for a, b in zip(first.policy.parameters(), second.policy.parameters()):
        assert th.equal(a, b)
    for a, b in zip(first.model_trainer.model.parameters(), second.model_trainer.model.parameters()):
        assert th.equal(a, b)


def test_vec_env_with_two_envs_callbacks_and_progress_bar():
    class CountSteps(BaseCallback):
        calls = 0

        def _on_step(self) -> bool:
            CountSteps.calls += 1
            return True

    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = SACSVG(env=env, **tiny_sac_svg_kwargs())
    model.learn(300, callback=CountSteps(), progress_bar=True)
    assert model.num_timesteps == 300 and CountSteps.calls == 150
    assert model.replay_buffer.n_envs == 2 and "train/model_loss" in logged(model)


def test_predict_set_env_and_evaluate_policy():
    model = trained(150, learning_starts=100)
    obs, _ = gym.make("Pendulum-v1").reset(seed=0)
    deterministic = [model.predict(obs, deterministic=True)[0] for _ in range(2)]
    np.testing.assert_array_equal(deterministic[0], deterministic[1])
    stochastic = [model.predict(obs, deterministic=False)[0] for _ in range(5)]
    assert len({float(a[0]) for a in stochastic}) > 1
    assert model.action_space.contains(deterministic[0])
    model.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=3))
    mean_reward, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=1)
    assert np.isfinite(mean_reward)


def test_device_auto_picks_cuda_when_present():
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(device="auto"))
    assert model.device.type == ("cuda" if th.cuda.is_available() else "cpu")
    assert next(model.model_trainer.model.parameters()).device.type == model.device.type


def test_target_entropy_schedule_with_total_steps_follows_env_steps_not_the_learn_call():
    schedule = TargetEntropySchedule.parse({"init": 0.0, "final": -2.0, "decay": 1.0, "total_steps": 1000})
    assert schedule.at(num_timesteps=250, progress_remaining=0.0) == pytest.approx(-0.5)
    assert schedule.at(num_timesteps=5000, progress_remaining=1.0) == pytest.approx(-2.0)
    model = trained(300, target_entropy={"init": 0.0, "final": -2.0, "total_steps": 1000})
    assert logged(model)["train/target_entropy"] == pytest.approx(-2.0 * 299 / 1000, abs=0.01)
    with pytest.raises(ValueError, match="target_entropy must be"):
        TargetEntropySchedule.parse({"init": 0.0, "finale": 1.0})
