"""SACSVG refuses arguments it would ignore or misread, and load() honours its overrides."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecNormalize

from sb3_invariant_mbrl import SACSVG, MLEModelTrainer, TargetEntropySchedule
from tests.conftest import tiny_sac_svg_kwargs

TINY_DYNAMICS = dict(encoder_hidden=(8,), latent_dim=8, gru_hidden=8, gru_layers=1)


def without(kwargs: dict, *names: str) -> dict:
    return {k: v for k, v in kwargs.items() if k not in names}


def instance_kwargs(**overrides) -> dict:
    """Tiny kwargs with a trainer instance, without the settings an instance keeps itself."""
    kwargs = without(tiny_sac_svg_kwargs(), "dynamics_kwargs", "model_batch_size")
    return {**kwargs, "model_trainer": MLEModelTrainer(dynamics_kwargs=TINY_DYNAMICS, batch_size=8), **overrides}


# ---------------------------------------------------------------- errors at construction


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"model_gradient_steps": -1}, "model_gradient_steps must be an integer >= 0"),
        ({"model_gradient_steps": 1.5}, "model_gradient_steps must be an integer >= 0"),
        ({"model_horizon": 2.5}, "model_horizon must be an integer >= 1"),
        ({"model_horizon": 0}, "model_horizon must be an integer >= 1"),
        ({"buffer_size": 2, "horizon": 3}, r"buffer_size=2 keeps 2 steps per env .* fewer than the 3 transitions"),
        ({"buffer_size": 10, "model_horizon": 11}, "Use buffer_size >= 11"),
        # a size of the causal model given to the recurrent one (issue 42's leftover): one line naming the options
        (
            {"dynamics_kwargs": dict(TINY_DYNAMICS, hidden=[16])},
            r"dynamics_kwargs \['hidden'\] are not options of MLEModelTrainer's RecurrentDynamics .* "
            r"model_trainer='causal' or 'factored'\)",
        ),
        (
            {"model_trainer": "invariant", "dynamics_kwargs": dict(TINY_DYNAMICS, gru_size=8)},
            r"dynamics_kwargs \['gru_size'\] are not options of InvariantModelTrainer's RecurrentDynamics \(its options: ",
        ),
    ],
)
def test_bad_world_model_arguments_fail_at_construction(overrides, message):
    with pytest.raises(ValueError, match=message):
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(**overrides))


def test_buffer_size_is_checked_per_env_column():
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    with pytest.raises(ValueError, match=r"keeps 2 steps per env \(n_envs=2\).*Use buffer_size >= 6"):
        SACSVG(env=env, **tiny_sac_svg_kwargs(buffer_size=5, horizon=3))
    assert SACSVG(env=env, **tiny_sac_svg_kwargs(buffer_size=6, horizon=3)).replay_buffer.buffer_size == 3
    assert (
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(buffer_size=2, horizon=0)).model_trainer is None
    )  # plain SAC has no window


@pytest.mark.parametrize(
    "setting",
    [
        {"dynamics_kwargs": TINY_DYNAMICS},
        {"model_learning_rate": 1e-3},  # even the default value: the instance's own would be used instead
        {"model_batch_size": 8},
        {"model_max_grad_norm": 2.0},
        {"model_trainer_kwargs": {"detach_feedback": False}},
    ],
)
def test_a_trainer_instance_refuses_settings_it_would_ignore(setting):
    (name,) = setting
    with pytest.raises(ValueError, match=rf"\['{name}'\] cannot be applied to a ModelTrainer instance"):
        SACSVG("Pendulum-v1", **instance_kwargs(**setting))


def test_horizon_0_warns_that_model_trainer_kwargs_are_unused():
    with pytest.warns(UserWarning, match=r"horizon=0 is plain SAC .* model_trainer_kwargs \['detach_feedbak'\] are not used"):
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=0, model_trainer_kwargs={"detach_feedbak": False}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(horizon=0))  # nothing to warn about


# ---------------------------------------------------------------- VecNormalize


def test_vec_normalize_of_observations_is_refused_at_construction_and_set_env():
    def vec_normalize(**kwargs):
        return VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), **kwargs)

    with pytest.raises(ValueError, match=r"VecNormalize\(norm_obs=True\) is not supported.*norm_obs=False"):
        SACSVG(env=vec_normalize(), **tiny_sac_svg_kwargs())
    with pytest.raises(ValueError, match="VecNormalize"):
        SACSVG(env=vec_normalize(), **tiny_sac_svg_kwargs(horizon=0))  # its normalizing extractor would see them too
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs())
    env = model.get_env()
    with pytest.raises(ValueError, match="VecNormalize"):
        model.set_env(vec_normalize())
    assert model.get_env() is env  # refused before it was taken
    # plain SAC with SB3's own extractor is SB3's SAC, VecNormalize included
    SACSVG(
        env=vec_normalize(),
        **tiny_sac_svg_kwargs(horizon=0, policy_kwargs=dict(net_arch=[8], features_extractor_class=FlattenExtractor)),
    )


def test_vec_normalize_of_rewards_only_trains_every_part_on_one_reward_scale():
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_obs=False, norm_reward=True)
    model = SACSVG(env=env, **tiny_sac_svg_kwargs()).learn(250)
    values = model.logger.name_to_value
    assert values["train/value_expansion"] == 1.0 and np.isfinite(values["train/reward_loss"])
    # the reward model is fit on the rewards the critic sees, VecNormalize's: far smaller than Pendulum's raw ones
    raw = model.replay_buffer.rewards[: model.replay_buffer.pos, 0]
    batch = model.replay_buffer.sample(64, env=model.get_vec_normalize_env())
    assert np.abs(batch.rewards.numpy()).mean() < 0.2 * np.abs(raw).mean()


def test_vec_normalize_is_refused_when_loading_onto_it(tmp_path):
    SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs()).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="VecNormalize"):
        SACSVG.load(tmp_path / "model.zip", env=VecNormalize(make_vec_env("Pendulum-v1", n_envs=1)))


# ---------------------------------------------------------------- load() overrides


SCHEDULE = {"init": 0.0, "final": -2.0, "decay": 1.0, "total_steps": 1000}


def test_target_entropy_after_load_is_the_schedule_where_training_stopped(tmp_path):
    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(target_entropy=SCHEDULE)).learn(300)
    model.save(tmp_path / "model.zip")
    loaded = SACSVG.load(tmp_path / "model.zip")
    expected = TargetEntropySchedule(**SCHEDULE).at(300, 0.0)
    assert loaded.target_entropy == pytest.approx(expected) == pytest.approx(-0.6)
    assert (
        SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(target_entropy=SCHEDULE)).target_entropy == 0.0
    )  # a new model starts at init


def test_load_honours_target_entropy_and_model_trainer_overrides(tmp_path):
    class OtherMLE(MLEModelTrainer):
        pass

    model = SACSVG("Pendulum-v1", **tiny_sac_svg_kwargs(target_entropy=SCHEDULE)).learn(150)
    model.save(tmp_path / "model.zip")
    loaded = SACSVG.load(tmp_path / "model.zip", env=gym.make("Pendulum-v1"), target_entropy=-3.0, model_trainer=OtherMLE)
    assert loaded.target_entropy == -3.0 and loaded.target_entropy_schedule is None
    assert type(loaded.model_trainer) is OtherMLE
    for ours, theirs in zip(model.model_trainer.model.parameters(), loaded.model_trainer.model.parameters()):
        assert (ours == theirs).all()  # the saved world model was loaded into the trainer given
    loaded.learn(120, reset_num_timesteps=False)
    assert loaded.logger.name_to_value["train/target_entropy"] == -3.0

    scheduled = SACSVG.load(tmp_path / "model.zip", target_entropy=(-1.0, -5.0, 1.0, 1000))
    assert scheduled.target_entropy == pytest.approx(-1.0 - 4.0 * 150 / 1000)
    with pytest.raises(ValueError, match="InvariantModelTrainer state has parts"):
        SACSVG.load(tmp_path / "model.zip", model_trainer="invariant")  # the saved MLE state does not fit
