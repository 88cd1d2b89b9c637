"""
The spurious-correlation experiment (the paper's Section 7.1 and Figure 4): predict one state variable of
Humanoid, by default the left knee's position, from inputs where groups of joints are masked.

Masking a joint zeroes its position and velocity entries of the model's input at every model step. The model
works on normalized states, so a zero is the variable's training mean: the masked input carries no
information about the sample. Only the network's input is masked: the model still predicts (and is fit by
multi-step MSE on) the whole state, which an open-loop rollout needs to take its next step, and the delta
model's skip connection ``x_{t+1} = x_t + dec(...)`` still adds the current value of each variable, so masking
takes a joint out of what the network can use to predict every change. The error is scored on the target
variable only.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from torch import nn
from tqdm import tqdm

from sb3_invariant_mbrl.buffers import chronological_size
from sb3_invariant_mbrl.evaluation import PredictionError
from sb3_invariant_mbrl.offline.errors import OfflineInputError
from sb3_invariant_mbrl.offline.evaluate import FitConfig, fit_and_score, held_out_windows, training_windows
from sb3_invariant_mbrl.offline.replay import ReplayBufferError, time_split
from sb3_invariant_mbrl.trainers.mle import MLEModelTrainer
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics

#: The paper's masking schemes (appendix "Spurious Correlation"): joints whose qpos and qvel are masked.
HUMANOID_SCHEMES: dict[str, tuple[str, ...]] = {
    "No_Mask": (),
    "Mask": ("left_shoulder1", "left_shoulder2", "left_elbow"),
    "Mask_2": ("left_hip_x", "left_hip_y", "left_hip_z", "left_knee"),
}

#: Columns of the ``mask`` CSV.
MASK_FIELDS = ("scheme", "seed", "updates", "horizon", "error", "raw_error")

_QPOS_WIDTH = {
    mujoco.mjtJoint.mjJNT_FREE: 7,
    mujoco.mjtJoint.mjJNT_BALL: 4,
    mujoco.mjtJoint.mjJNT_SLIDE: 1,
    mujoco.mjtJoint.mjJNT_HINGE: 1,
}
_QVEL_WIDTH = {
    mujoco.mjtJoint.mjJNT_FREE: 6,
    mujoco.mjtJoint.mjJNT_BALL: 3,
    mujoco.mjtJoint.mjJNT_SLIDE: 1,
    mujoco.mjtJoint.mjJNT_HINGE: 1,
}


@dataclass(frozen=True)
class JointIndices:
    """Where a joint's generalized positions and velocities sit in the observation vector."""

    name: str
    qpos: tuple[int, ...]
    qvel: tuple[int, ...]

    @property
    def all(self) -> tuple[int, ...]:
        return self.qpos + self.qvel


def excluded_positions(env: gym.Env) -> int:
    """Leading qpos entries left out of the observation (the x, y position of the torso by default)."""
    return 2 if getattr(env.unwrapped, "_exclude_current_positions_from_observation", True) else 0


def joint_observation_indices(env: gym.Env, joint_names: Sequence[str]) -> dict[str, JointIndices]:
    """
    Observation indices of each joint's qpos and qvel entries, read from the MuJoCo model.

    Gymnasium's Humanoid (v4, v5) observation starts with ``qpos[n_excluded:]`` followed by ``qvel``;
    joint ``j``'s position entries are ``qpos[jnt_qposadr[j] : +width]``, its velocities ``qvel[jnt_dofadr[j] : +width]``.
    The layout is checked against a real observation after a reset.

    :raise OfflineInputError: For an env without a MuJoCo model, a joint the model does not have, or an env whose
        observation is not laid out so.
    """
    if not isinstance(getattr(env.unwrapped, "model", None), mujoco.MjModel):
        raise OfflineInputError(
            f"{env.spec.id if env.spec else env} is not a MuJoCo env; the mask experiment reads joints from a MuJoCo Humanoid."
        )
    model = env.unwrapped.model
    excluded = excluded_positions(env)
    _check_layout(env, excluded)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    indices = {}
    for name in joint_names:
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if joint < 0:
            raise OfflineInputError(f"The MuJoCo model has no joint {name!r}; its joints are {names}.")
        kind = mujoco.mjtJoint(model.jnt_type[joint])
        qpos = [int(model.jnt_qposadr[joint]) + k - excluded for k in range(_QPOS_WIDTH[kind])]
        if min(qpos) < 0:
            raise OfflineInputError(
                f"Joint {name!r}'s position is excluded from the observation (exclude_current_positions_from_observation)."
            )
        velocity_start = model.nq - excluded
        qvel = [velocity_start + int(model.jnt_dofadr[joint]) + k for k in range(_QVEL_WIDTH[kind])]
        indices[name] = JointIndices(name, tuple(qpos), tuple(qvel))
    return indices


def _check_layout(env: gym.Env, excluded: int) -> None:
    observation, _ = env.reset(seed=0)
    data, model = env.unwrapped.data, env.unwrapped.model
    n_positions = model.nq - excluded
    expected = [*data.qpos[excluded:], *data.qvel]
    if len(observation) < len(expected) or not all(abs(a - b) < 1e-9 for a, b in zip(observation[: len(expected)], expected)):
        raise OfflineInputError(
            f"{env.spec.id if env.spec else env}: the observation does not start with qpos[{excluded}:] ({n_positions} "
            "entries) "
            "then qvel, so joint indices cannot be mapped; the mask experiment supports Gymnasium's MuJoCo Humanoid layout."
        )


class InputMask(nn.Module):
    """Zeroes the masked state entries of a ``[x, u]`` input (actions are never masked)."""

    keep: th.Tensor

    def __init__(self, obs_dim: int, action_dim: int, masked: Sequence[int]) -> None:
        super().__init__()
        keep = th.ones(obs_dim + action_dim)
        keep[list(masked)] = 0.0
        self.register_buffer("keep", keep)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        return inputs * self.keep


def mask_dynamics_inputs(dynamics: RecurrentDynamics, masked: Sequence[int]) -> RecurrentDynamics:
    """Put an :class:`InputMask` in front of the model's encoder (in place); ``rollout`` is unchanged."""
    mask = InputMask(dynamics.obs_dim, dynamics.action_dim, masked).to(dynamics.decoder[0].weight.device)
    dynamics.encoder = nn.Sequential(mask, dynamics.encoder)
    return dynamics


class MaskedMLEModelTrainer(MLEModelTrainer):
    """
    The MLE trainer with some state variables zeroed in the model's input (see the module docstring).

    :param masked_inputs: Observation indices the model does not see.
    :param kwargs: See :class:`MLEModelTrainer`.
    """

    def __init__(self, masked_inputs: Sequence[int] = (), **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.masked_inputs = tuple(int(i) for i in masked_inputs)

    def make_dynamics(self) -> RecurrentDynamics:
        return mask_dynamics_inputs(super().make_dynamics(), self.masked_inputs)


def make_env(env_id: str) -> gym.Env:
    """``gym.make(env_id)``, with an unknown or unbuildable id reported as :class:`OfflineInputError`."""
    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        raise OfflineInputError(
            f"Cannot make env {env_id!r} ({error}); pass the Humanoid env id the buffer was collected on, e.g. Humanoid-v4."
        ) from error


def masked_indices(env: gym.Env, schemes: dict[str, Sequence[str]]) -> dict[str, tuple[int, ...]]:
    """Observation indices each scheme masks (positions and velocities of its joints)."""
    joints = joint_observation_indices(env, sorted({name for names in schemes.values() for name in names}))
    return {scheme: tuple(sorted(i for name in names for i in joints[name].all)) for scheme, names in schemes.items()}


def mask_experiment(
    buffer: ReplayBuffer,
    env_id: str = "Humanoid-v4",
    target_joint: str = "left_knee",
    schemes: Sequence[str] = tuple(HUMANOID_SCHEMES),
    seeds: Sequence[int] = (0, 1, 2),
    horizons: Sequence[int] = (3, 5),
    train_size: int | None = None,
    test_size: int = 1000,
    config: FitConfig = FitConfig(),  # noqa: B008 (a frozen dataclass: one shared default is safe)
    eval_every: int | None = None,
    max_test_windows: int = 2000,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """
    Fit one masked model per scheme and seed on the first ``train_size`` transitions (all but the held-out
    ones by default) and score the target joint's position error on the last ``test_size`` transitions,
    every ``eval_every`` updates and at the end.

    :return: Rows with the columns of :data:`MASK_FIELDS`.
    """
    unknown = [scheme for scheme in schemes if scheme not in HUMANOID_SCHEMES]
    if unknown:
        raise OfflineInputError(f"Unknown masking schemes {unknown}; choose from {sorted(HUMANOID_SCHEMES)}.")
    env = make_env(env_id)
    try:
        if env.observation_space.shape != tuple(buffer.obs_shape):
            raise ReplayBufferError(
                f"The buffer's observations have shape {tuple(buffer.obs_shape)} but {env_id}'s have "
                f"{env.observation_space.shape}; "
                "pass the --env the buffer was collected on."
            )
        target = joint_observation_indices(env, [target_joint])[target_joint].qpos
        masks = masked_indices(env, {scheme: HUMANOID_SCHEMES[scheme] for scheme in schemes})
    finally:
        env.close()
    length = max(horizons)
    n_transitions = buffer.n_envs * chronological_size(buffer)
    split = time_split(buffer, train_size or n_transitions - test_size, test_size, "end")
    test_windows = held_out_windows(buffer, split.test, length, max_test_windows)
    training_windows(buffer, length, split.train)
    rows: list[dict[str, Any]] = []
    runs = [(scheme, seed) for scheme in schemes for seed in seeds]
    with tqdm(total=len(runs) * config.updates, desc="mask", unit="update", disable=not progress, mininterval=2.0) as bar:
        for scheme, seed in runs:
            bar.set_postfix(scheme=scheme, seed=seed, refresh=False)

            def record(updates: int, error: PredictionError, scheme: str = scheme, seed: int = seed) -> None:
                for horizon in horizons:
                    row = {"scheme": scheme, "seed": seed, "updates": updates, "horizon": horizon}
                    rows.append(
                        {**row, "error": float(error.normalized[horizon - 1]), "raw_error": float(error.raw[horizon - 1])}
                    )

            fit_and_score(
                MaskedMLEModelTrainer,
                buffer,
                split,
                seed,
                config,
                length,
                test_windows,
                variables=target,
                bar=bar,
                score_every=eval_every,
                on_score=record,
                masked_inputs=masks[scheme],
            )
    return rows
