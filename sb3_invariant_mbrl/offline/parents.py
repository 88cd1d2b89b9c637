"""
Learned parents: which inputs each trainer's model uses to predict each state variable.

For each trainer and seed, a model is fit from scratch on the oldest ``size`` transitions of a buffer (as in
``evaluate``) and its input sensitivity (:func:`sb3_invariant_mbrl.sensitivity.input_sensitivity`, of the
predicted change by default) is measured on the held-out last transitions. The matrices, one per fit, are kept
in one ``.npz`` file written after every fit, so an interrupted run resumes; the figures show the mean over seeds.
On a MuJoCo Humanoid, :func:`joint_sensitivity` sums one predicted joint's row over each joint's inputs
(the paper's Figure 4 asks which joints the left knee's model relies on).
"""

import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from tqdm import tqdm

from sb3_invariant_mbrl.buffers import chronological_size, gather_windows
from sb3_invariant_mbrl.offline.errors import OfflineInputError
from sb3_invariant_mbrl.offline.evaluate import FitConfig, fit_trainer, held_out_windows, training_windows
from sb3_invariant_mbrl.offline.mask import joint_observation_indices
from sb3_invariant_mbrl.offline.records import atomic_output
from sb3_invariant_mbrl.offline.replay import time_split
from sb3_invariant_mbrl.offline.shift import TrainerChoice
from sb3_invariant_mbrl.sensitivity import SensitivityOf, input_sensitivity
from sb3_invariant_mbrl.trainers import ModelTrainer


def run_key(label: str, seed: int) -> str:
    """The ``.npz`` entry of one fit."""
    return f"{label}__seed{seed}"


def run_label(key: str) -> str:
    """The trainer label of a :func:`run_key`."""
    return key.rsplit("__seed", 1)[0]


def run_seed(key: str) -> int:
    """The seed of a :func:`run_key`."""
    return int(key.rsplit("__seed", 1)[1])


def load_runs(path: str | Path) -> dict[str, np.ndarray]:
    """The matrices already in an ``.npz`` file of :func:`learned_parents` (empty when there is none)."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        with np.load(path) as stored:
            return {key: stored[key] for key in stored.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as error:  # not a whole .npz
        raise OfflineInputError(
            f"Cannot read the fits in {path} ({type(error).__name__}: {error}): the file is damaged or not a `parents` "
            "record. Move it away, or rerun without --resume (starts over)."
        ) from error


def save_runs(path: str | Path, runs: Mapping[str, np.ndarray]) -> Path:
    """Write every matrix to ``path`` (``.npz``, compressed), atomically so a crash keeps the old one."""
    with atomic_output(path, binary=True) as file:
        np.savez_compressed(file, **runs)
    return Path(path)


def mean_by_trainer(runs: Mapping[str, np.ndarray], labels: Sequence[str]) -> dict[str, np.ndarray]:
    """The mean matrix over seeds of each trainer label that has at least one fit."""
    means = {}
    for label in labels:
        matrices = [matrix for key, matrix in runs.items() if run_label(key) == label]
        if matrices:
            means[label] = np.mean(matrices, axis=0)
    return means


def learned_parents(
    buffer: ReplayBuffer,
    trainers: Mapping[str, TrainerChoice],
    seeds: Sequence[int],
    config: FitConfig,
    size: int | None = None,
    test_size: int = 1000,
    max_test_windows: int = 2000,
    of: SensitivityOf = "change",
    done: Mapping[str, np.ndarray] | None = None,
    on_run: Callable[[str, np.ndarray], None] | None = None,
    progress: bool = True,
    on_fit: Callable[[str, ModelTrainer], None] | None = None,
) -> dict[str, np.ndarray]:
    """
    Fit every (trainer label, seed) on the first ``size`` transitions (all but the held-out ones by default) and
    measure its input sensitivity on up to ``max_test_windows`` transitions of the last ``test_size``.

    :param done: Matrices already measured, by :func:`run_key`; those fits are skipped and kept.
    :param on_run: Called with ``(run_key, matrix)`` after each fit (e.g. to save it at once).
    :param on_fit: Called with ``(run_key, fitted trainer)`` after each fit (e.g. to keep a learned parent mask).
    :return: Every matrix, by :func:`run_key`.
    """
    n_transitions = buffer.n_envs * chronological_size(buffer)
    if size is None and test_size >= n_transitions:
        raise OfflineInputError(
            f"--test-size {test_size} leaves no training transitions: the buffer holds {n_transitions}. Use a smaller "
            "--test-size."
        )
    split = time_split(buffer, size or n_transitions - test_size, test_size, "end")
    training_windows(buffer, 1, split.train)
    starts, envs = held_out_windows(buffer, split.test, 1, max_test_windows)
    runs = dict(done or {})
    todo = [(label, seed) for label in trainers for seed in seeds if run_key(label, seed) not in runs]
    with tqdm(total=len(todo) * config.updates, desc="parents", unit="update", disable=not progress, mininterval=2.0) as bar:
        for label, seed in todo:
            bar.set_postfix(trainer=label, seed=seed, refresh=False)
            spec, options = trainers[label]
            trainer, normalizer = fit_trainer(spec, buffer, split.train, seed, config, 1, bar=bar, **options)
            windows = gather_windows(buffer, starts, envs, 1, device=normalizer.mean.device)
            runs[run_key(label, seed)] = input_sensitivity(trainer.rollout_model, windows, normalizer, of=of)
            if on_fit is not None:
                on_fit(run_key(label, seed), trainer)
            if on_run is not None:
                on_run(run_key(label, seed), runs[run_key(label, seed)])
    return runs


def hinge_joints(env: gym.Env) -> list[str]:
    """Names of the MuJoCo model's hinge joints (every Humanoid joint but the free root), in model order."""
    model = env.unwrapped.model  # type: ignore[attr-defined]
    return [
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    ]


def joint_sensitivity(matrix: np.ndarray, env: gym.Env, target_joint: str) -> dict[str, float]:
    """
    The row of ``target_joint``'s position in ``matrix``, summed over the inputs of each joint (its qpos and qvel
    entries), over the actions, and over every other input (Humanoid's centre-of-mass and contact terms).

    :raise OfflineInputError: For an env that is not a MuJoCo Humanoid-like layout, an unknown joint, or a matrix of
      another env.
    """
    if not isinstance(getattr(env.unwrapped, "model", None), mujoco.MjModel):
        raise OfflineInputError(
            f"{env.spec.id if env.spec else env} is not a MuJoCo env; the joint figure reads joints from its MuJoCo model."
        )
    obs_dim = int(np.prod(env.observation_space.shape))
    action_dim = int(np.prod(env.action_space.shape))
    if matrix.shape != (obs_dim, obs_dim + action_dim):
        raise OfflineInputError(
            f"The sensitivity matrix is {matrix.shape}, but {env.spec.id if env.spec else env} needs ({obs_dim}, "
            f"{obs_dim + action_dim}); pass the env the buffer was collected on."
        )
    joints = joint_observation_indices(env, sorted({*hinge_joints(env), target_joint}))
    row = matrix[joints[target_joint].qpos[0]]
    sums = {name: float(row[list(joints[name].all)].sum()) for name in hinge_joints(env)}
    used = {i for name in sums for i in joints[name].all}
    sums["actions"] = float(row[obs_dim:].sum())
    sums["other"] = float(row[[i for i in range(obs_dim) if i not in used]].sum())
    return sums


def check_stored_runs(runs: Mapping[str, np.ndarray], obs_dim: int, action_dim: int) -> None:
    """Refuse resumed matrices of another shape, so that a resumed file of another buffer is not mixed in."""
    for key, matrix in runs.items():
        if matrix.shape != (obs_dim, obs_dim + action_dim):
            raise OfflineInputError(
                f"The stored fit {key} has shape {matrix.shape}, not ({obs_dim}, {obs_dim + action_dim}): it is from another "
                "buffer; use another --output."
            )
