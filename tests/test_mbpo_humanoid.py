"""MBPO's truncated 45-d Humanoid observation: the wrapper, its indices against the MuJoCo model, the registered ids."""

import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sb3_invariant_mbrl  # noqa: F401  (registers the env ids)
from sb3_invariant_mbrl.envs import MBPO_ENV_IDS, MBPOHumanoidObservation
from sb3_invariant_mbrl.envs.mbpo_humanoid import mbpo_observation_entries, mbpo_observation_indices
from sb3_invariant_mbrl.offline.mask import joint_observation_indices

pytestmark = pytest.mark.filterwarnings("ignore:.*is out of date")

V5_STATE_ONLY = {
    "include_cinert_in_observation": False,
    "include_cvel_in_observation": False,
    "include_qfrc_actuator_in_observation": False,
    "include_cfrc_ext_in_observation": False,
}


def _steps(env: gym.Env, n: int, seed: int = 0) -> list[tuple]:
    """Reset with ``seed`` and take ``n`` fixed pseudo-random actions: [(obs, reward, terminated, truncated), ...]."""
    actions = np.random.default_rng(seed).uniform(-0.4, 0.4, size=(n, *env.action_space.shape)).astype(np.float32)
    observation, _ = env.reset(seed=seed)
    out = [(observation, 0.0, False, False)]
    for action in actions:
        out.append(env.step(action)[:4])
    return out


@pytest.mark.parametrize("version", ["v4", "v5"])
def test_the_truncated_observation_is_qpos_without_x_y_then_qvel_read_from_the_mujoco_model(version):
    env = gym.make(f"HumanoidTruncatedObs-{version}")
    model, data = env.unwrapped.model, env.unwrapped.data
    assert (model.nq, model.nv) == (24, 23) and env.observation_space.shape == (45,)
    assert env.spec.max_episode_steps == 1000
    observation, _ = env.reset(seed=0)
    for _ in range(5):
        np.testing.assert_array_equal(observation, np.concatenate([data.qpos[2:], data.qvel]))
        observation, *_ = env.step(env.action_space.sample())
    entries = mbpo_observation_entries(env)
    assert [(e.source, e.source_index) for e in entries] == [("qpos", i) for i in range(2, 24)] + [
        ("qvel", i) for i in range(23)
    ]
    assert [e.name for e in entries[:5]] == ["root_z", "root_qw", "root_qx", "root_qy", "root_qz"]
    hinges = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(1, model.njnt)]
    assert len(hinges) == 17 and [e.name for e in entries[5:22]] == hinges == [e.name for e in entries[28:45]]
    # the same joint found through jnt_qposadr / jnt_dofadr in the full observation, as the mask experiment does
    full = gym.make(f"Humanoid-{version}")
    knee = joint_observation_indices(full, ["left_knee"])["left_knee"]
    by_name = {(e.source, e.name): e.index for e in entries}
    assert by_name[("qpos", "left_knee")] == knee.qpos[0] and by_name[("qvel", "left_knee")] == knee.qvel[0]
    assert full.observation_space.shape[0] > 45
    env.close()
    full.close()


@pytest.mark.parametrize("version", ["v4", "v5"])
def test_only_the_observation_changes(version):
    truncated, full = gym.make(f"HumanoidTruncatedObs-{version}"), gym.make(f"Humanoid-{version}")
    for (obs_t, *rest_t), (obs_f, *rest_f) in zip(_steps(truncated, 30), _steps(full, 30)):
        np.testing.assert_array_equal(obs_t, obs_f[:45])
        assert rest_t == rest_f  # reward, terminated, truncated
    truncated.close()
    full.close()


def test_v5_agrees_with_humanoid_v5_without_its_extra_observation_terms():
    ours, gymnasiums = gym.make("HumanoidTruncatedObs-v5"), gym.make("Humanoid-v5", **V5_STATE_ONLY)
    assert gymnasiums.observation_space.shape == (45,)
    for (a, *_), (b, *_) in zip(_steps(ours, 10), _steps(gymnasiums, 10)):
        np.testing.assert_array_equal(a, b)


def test_the_torso_position_kept_in_the_observation_is_still_left_out():
    env = gym.make("HumanoidTruncatedObs-v4", exclude_current_positions_from_observation=False)
    data = env.unwrapped.data
    observation, _ = env.reset(seed=1)
    np.testing.assert_array_equal(observation, np.concatenate([data.qpos[2:], data.qvel]))
    full = gym.make("Humanoid-v4", exclude_current_positions_from_observation=False)
    assert mbpo_observation_indices(full).tolist() == [*range(2, 24), *range(24, 47)]  # qpos[0:2] come first here


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "HalfCheetah-v4"])
def test_an_env_without_humanoids_layout_is_refused(env_id):
    with pytest.raises(ValueError, match="Humanoid-v4 and v5"):
        MBPOHumanoidObservation(gym.make(env_id))


def test_importing_the_package_registers_the_ids_without_torch_or_mujoco():
    code = (
        "import sys, gymnasium, sb3_invariant_mbrl\n"
        f"assert all(i in gymnasium.registry for i in {list(MBPO_ENV_IDS)!r})\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'stable_baselines3', 'mujoco')))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_wrapping_an_env_leaves_its_state_alone():
    base = gym.make("Humanoid-v5")
    base.reset(seed=2)
    qpos, qvel = base.unwrapped.data.qpos.copy(), base.unwrapped.data.qvel.copy()
    MBPOHumanoidObservation(base)  # reads the layout from a probe state
    np.testing.assert_array_equal(base.unwrapped.data.qpos, qpos)
    np.testing.assert_array_equal(base.unwrapped.data.qvel, qvel)
