"""
MBPO's truncated Humanoid observation: ``qpos[2:]`` then ``qvel``, 45 numbers, as in MBPO's
``HumanoidTruncatedObs`` env and the SAC-SVG reference's ``mbpo_humanoid`` (and so the paper's Humanoid runs).

Gymnasium's Humanoid-v4 (376 numbers) and v5 (348) observe ``qpos[2:]`` (22) and ``qvel`` (23) first, then
``cinert``, ``cvel``, ``qfrc_actuator`` and ``cfrc_ext``; the truncated observation keeps the first 45 entries::

    obs[0]      qpos[2]      root z (torso height)
    obs[1:5]    qpos[3:7]    root orientation quaternion (w, x, y, z)
    obs[5:22]   qpos[7:24]   the 17 hinge joints, abdomen_z ... left_elbow, in the model's joint order
    obs[22:25]  qvel[0:3]    root linear velocity
    obs[25:28]  qvel[3:6]    root angular velocity
    obs[28:45]  qvel[6:23]   the 17 hinge joint velocities, same order

The indices are not hard-coded: :func:`mbpo_observation_indices` reads them from the MuJoCo model
(``nq``, ``nv``) and checks them against the env's own observation. The registered ids
``HumanoidTruncatedObs-v4`` and ``-v5`` are Humanoid-v4 / v5 (same dynamics, reward, termination and
1000-step limit) with only the observation truncated; for v5 the same observation also comes from
``gym.make("Humanoid-v5", include_cinert_in_observation=False, include_cvel_in_observation=False,
include_qfrc_actuator_in_observation=False, include_cfrc_ext_in_observation=False)``.
"""

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Registered id -> the Gymnasium Humanoid it truncates.
MBPO_ENV_IDS: dict[str, str] = {"HumanoidTruncatedObs-v4": "Humanoid-v4", "HumanoidTruncatedObs-v5": "Humanoid-v5"}

#: Leading qpos entries MBPO leaves out: the torso's x and y position.
MBPO_EXCLUDED_QPOS = 2

_FREE_QPOS = ("x", "y", "z", "qw", "qx", "qy", "qz")
_FREE_QVEL = ("vx", "vy", "vz", "wx", "wy", "wz")


@dataclass(frozen=True)
class ObservationEntry:
    """One kept entry: ``obs[index]`` of the truncated observation is ``<source>[source_index]`` of MuJoCo's data."""

    index: int
    source: str
    source_index: int
    name: str


def _excluded_positions(env: gym.Env) -> int:
    return 2 if getattr(env.unwrapped, "_exclude_current_positions_from_observation", True) else 0


def mbpo_observation_indices(env: gym.Env) -> np.ndarray:
    """
    Indices of the wrapped env's observation that make MBPO's truncated observation (``qpos[2:]``, ``qvel``).

    :param env: A Gymnasium MuJoCo Humanoid (v4 or v5), wrapped or not.
    :raise ValueError: When the env's observation does not start with ``qpos[k:]`` then ``qvel``.
    """
    unwrapped = env.unwrapped
    model, data = getattr(unwrapped, "model", None), getattr(unwrapped, "data", None)
    if model is None or data is None or not hasattr(unwrapped, "_get_obs"):
        raise ValueError(
            f"{env} is not a Gymnasium MuJoCo env; MBPO's truncated observation is defined for Humanoid-v4 and v5."
        )
    excluded = _excluded_positions(env)
    qpos_start = MBPO_EXCLUDED_QPOS - excluded  # where qpos[2] sits in the observation
    velocity_start = model.nq - excluded
    indices = np.concatenate([np.arange(qpos_start, velocity_start), velocity_start + np.arange(model.nv)])
    observation, expected = _observation_of_a_distinct_state(unwrapped)
    if observation.ndim != 1 or len(observation) < indices[-1] + 1 or not np.array_equal(observation[indices], expected):
        raise ValueError(
            f"{env.spec.id if env.spec else env}: the observation does not start with qpos[{excluded}:] then qvel, so MBPO's "
            "truncated observation (qpos[2:], qvel) cannot be read from it; it is defined for Gymnasium's Humanoid-v4 and v5."
        )
    return indices


def _observation_of_a_distinct_state(unwrapped: Any) -> tuple[np.ndarray, np.ndarray]:
    """The env's observation with every qpos and qvel entry set to a different value (then restored), and MBPO's."""
    data = unwrapped.data
    qpos, qvel = data.qpos.copy(), data.qvel.copy()
    try:
        data.qpos[:] = 1.0 + np.arange(len(qpos)) / 64
        data.qvel[:] = -1.0 - np.arange(len(qvel)) / 64
        return np.asarray(unwrapped._get_obs()), np.concatenate([data.qpos[MBPO_EXCLUDED_QPOS:], data.qvel])
    finally:
        data.qpos[:], data.qvel[:] = qpos, qvel


def mbpo_observation_entries(env: gym.Env) -> list[ObservationEntry]:
    """What each entry of the truncated observation is, named from the MuJoCo model's joints."""
    import mujoco

    model = env.unwrapped.model
    qpos_names, qvel_names = [""] * model.nq, [""] * model.nv
    for joint in range(model.njnt):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        free = model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE
        for k, suffix in enumerate(_FREE_QPOS if free else ("",)):
            qpos_names[model.jnt_qposadr[joint] + k] = f"{name}_{suffix}" if suffix else name
        for k, suffix in enumerate(_FREE_QVEL if free else ("",)):
            qvel_names[model.jnt_dofadr[joint] + k] = f"{name}_{suffix}" if suffix else name
    sources = [("qpos", i, qpos_names[i]) for i in range(MBPO_EXCLUDED_QPOS, model.nq)] + [
        ("qvel", i, qvel_names[i]) for i in range(model.nv)
    ]
    return [ObservationEntry(index, *source) for index, source in enumerate(sources)]


class MBPOHumanoidObservation(gym.ObservationWrapper):
    """
    Keep only MBPO's 45 entries (``qpos[2:]``, ``qvel``) of a Gymnasium Humanoid's observation.

    :param env: Humanoid-v4 or Humanoid-v5 (any ``exclude_current_positions_from_observation``).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.indices = mbpo_observation_indices(env)
        space = env.observation_space
        assert isinstance(space, spaces.Box)
        self.observation_space = spaces.Box(space.low[self.indices], space.high[self.indices], dtype=space.dtype)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation[self.indices]


def make_truncated_humanoid(base_id: str, **kwargs: Any) -> gym.Env:
    """The env class of ``base_id`` (built without its registered wrappers) with :class:`MBPOHumanoidObservation`."""
    spec = gym.spec(base_id)
    creator = spec.entry_point if callable(spec.entry_point) else gym.envs.registration.load_env_creator(spec.entry_point)
    return MBPOHumanoidObservation(creator(**{**spec.kwargs, **kwargs}))


def register_mbpo_envs() -> list[str]:
    """Register :data:`MBPO_ENV_IDS` with Gymnasium (again harmlessly); return the ids."""
    for env_id, base_id in MBPO_ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            env_id,
            entry_point="sb3_invariant_mbrl.envs.mbpo_humanoid:make_truncated_humanoid",
            kwargs={"base_id": base_id},
            max_episode_steps=gym.spec(base_id).max_episode_steps,
        )
    return list(MBPO_ENV_IDS)
