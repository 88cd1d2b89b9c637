"""
Checkpoints of a benchmark learning run, so that a run killed at any point (``kill -9``, a machine that stops) resumes
from its last evaluation point when the same command runs again, and gives the record an unkilled run gives.

A checkpoint holds everything the rest of the run depends on:

- the agent itself, pickled whole (networks, optimizers, the world model and its trainer, the replay buffer, the
  step counters, the phase timers, the last observation), without its env and logger;
- the state of every layer of the training env and of the evaluation env (the VecEnv, the Monitor, Gymnasium's
  wrappers with their step counters, the MuJoCo ``MjData`` and the env's random generator): a Gymnasium env pickles
  as "make it again", which would lose the episode in progress;
- the global random generators (Python's, NumPy's, torch's);
- ``progress``: what the run has measured so far (its evaluations, elapsed times, logged values).

They live outside git, under :func:`checkpoint_root` (``SB3IM_CHECKPOINT_DIR``, by default ``runs/checkpoints`` in
the repository), one folder per record. Each is written to a temporary folder and renamed into place, so a kill
during the write leaves the previous checkpoint whole; an unreadable one is ignored (the run starts again).
A checkpoint from other library versions is not resumed: a run continued on another library set would mix two sets.
"""

import os
import pickle
import random
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from benchmarks.machine import REPO, VERSIONED, version_of

#: The environment variable that sets where checkpoints go.
CHECKPOINT_DIR_VARIABLE = "SB3IM_CHECKPOINT_DIR"
#: A layer's attributes that are not its state: the layers it wraps (captured on their own), a renderer.
_NOT_STATE_KEYS = frozenset({"env", "envs", "venv", "mujoco_renderer"})
_STEP_PREFIX = "step_"
#: The agent's attributes that its checkpoint leaves out and takes from a freshly built agent: its env (whose state
#: is saved apart) and its logger (open files).
_NOT_AGENT_STATE = ("env", "_logger")


def checkpoint_root() -> Path:
    """Where run checkpoints go: ``$SB3IM_CHECKPOINT_DIR``, or ``runs/checkpoints`` in the repository (git-ignored)."""
    return Path(os.environ.get(CHECKPOINT_DIR_VARIABLE) or REPO / "runs" / "checkpoints")


def _layers(env: Any) -> list[Any]:
    """Every layer of ``env``, outermost first: a VecEnv's sub-envs each with their wrappers, down to ``unwrapped``."""
    layers = [env]
    if isinstance(env, VecEnv):
        inner = getattr(env, "envs", None)
        if inner is None:
            raise TypeError(f"{type(env).__name__} keeps its envs in other processes: only a DummyVecEnv can be checkpointed")
        for sub_env in inner:
            layers += _layers(sub_env)
    elif isinstance(env, gym.Wrapper):
        layers += _layers(env.env)
    return layers


def _is_state(key: str, value: Any) -> bool:
    import mujoco

    return key not in _NOT_STATE_KEYS and not isinstance(value, (gym.Env, VecEnv, mujoco.MjModel))


def env_state(env: Any) -> bytes:
    """The state of every layer of ``env`` (see the module's docstring), pickled."""
    layers = _layers(env)
    return cloudpickle.dumps(
        dict(
            classes=[type(layer).__name__ for layer in layers],
            layers=[{k: v for k, v in vars(layer).items() if _is_state(k, v)} for layer in layers],
        )
    )


def restore_env_state(env: Any, state: bytes) -> None:
    """Put :func:`env_state`'s ``state`` back into ``env``, an env built the same way (the same wrappers)."""
    layers, saved = _layers(env), pickle.loads(state)
    classes = [type(layer).__name__ for layer in layers]
    if classes != saved["classes"]:
        raise ValueError(f"the env's layers are {classes}, the checkpoint's {saved['classes']}: not the same env")
    for layer, layer_state in zip(layers, saved["layers"]):
        vars(layer).update(layer_state)


def random_states() -> dict[str, Any]:
    """The global random generators' states: Python's, NumPy's and torch's (CPU)."""
    return dict(python=random.getstate(), numpy=np.random.get_state(), torch=th.get_rng_state())


def restore_random_states(states: dict[str, Any]) -> None:
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    th.set_rng_state(states["torch"])


def library_versions() -> dict[str, str | None]:
    return {name: version_of(name) for name in VERSIONED}


class RunCheckpoint:
    """
    The checkpoints of one run, in ``folder`` (one ``step_<n>`` subfolder per evaluation point kept: the newest).

    :param folder: The run's own folder (:meth:`for_record` names it after the run's record).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    @classmethod
    def for_record(cls, record_path: Path, root: Path | None = None) -> "RunCheckpoint":
        """The checkpoints of the run recorded at ``record_path``, under ``root`` (default :func:`checkpoint_root`)."""
        record_path = Path(record_path).resolve()
        try:
            relative = record_path.relative_to(REPO)
        except ValueError:
            relative = Path(*record_path.parts[1:])
        return cls((root or checkpoint_root()) / relative.with_suffix(""))

    def _steps(self) -> list[tuple[int, Path]]:
        found = []
        for path in self.folder.glob(f"{_STEP_PREFIX}*"):
            suffix = path.name[len(_STEP_PREFIX) :]
            if path.is_dir() and suffix.isdigit():
                found.append((int(suffix), path))
        return sorted(found)

    def save(self, model: Any, eval_env: Any, progress: dict[str, Any]) -> Path:
        """
        Save the run as it is now (at ``progress["done"]`` steps); older checkpoints of the run are removed after.

        :param model: The agent; its env and logger are left out of its pickle and restored as they were.
        :param eval_env: The evaluation env.
        :param progress: What the run measured so far (JSON-like); must hold ``done``, the steps trained.
        """
        step = int(progress["done"])
        final = self.folder / f"{_STEP_PREFIX}{step:09d}"
        temporary = self.folder / f".{final.name}.partial"
        shutil.rmtree(temporary, ignore_errors=True)
        temporary.mkdir(parents=True)
        env = model.env
        kept = {key: vars(model).pop(key) for key in _NOT_AGENT_STATE if key in vars(model)}
        try:
            agent = cloudpickle.dumps(model)
        finally:
            vars(model).update(kept)
        state = dict(
            agent=agent,
            train_env=env_state(env),
            eval_env=env_state(eval_env),
            random=random_states(),
            progress=progress,
            versions=library_versions(),
        )
        with open(temporary / "state.pkl", "wb") as file:
            pickle.dump(state, file, protocol=pickle.HIGHEST_PROTOCOL)
            file.flush()
            os.fsync(file.fileno())
        shutil.rmtree(final, ignore_errors=True)
        os.replace(temporary, final)
        for older_step, path in self._steps():
            if older_step < step:
                shutil.rmtree(path, ignore_errors=True)
        return final

    def load(self, fresh_agent: Callable[[], Any], eval_env: Any) -> tuple[Any, dict[str, Any]] | None:
        """
        The run as its newest readable checkpoint left it: ``(agent, progress)``, with ``eval_env`` put back in its
        state and the global random generators restored; None when there is none (then nothing is changed).

        :param fresh_agent: Builds the agent as the run did at its start; its env (a new one, put back in the saved
            state) and logger go to the restored agent.
        """
        for step, path in reversed(self._steps()):
            try:
                with open(path / "state.pkl", "rb") as file:
                    state = pickle.load(file)
                agent = pickle.loads(state["agent"])
            except Exception as error:  # a damaged checkpoint: try the one before, else start again
                warnings.warn(f"checkpoint {path} does not load ({type(error).__name__}: {error}): not resumed")
                continue
            if state["versions"] != library_versions():
                warnings.warn(f"checkpoint {path} was made with {state['versions']}: another library set, not resumed")
                return None
            shell = fresh_agent()
            vars(agent).update({key: vars(shell)[key] for key in _NOT_AGENT_STATE if key in vars(shell)})
            restore_env_state(agent.env, state["train_env"])
            restore_env_state(eval_env, state["eval_env"])
            restore_random_states(state["random"])
            progress = state["progress"]
            if int(progress["done"]) != step:
                warnings.warn(f"checkpoint {path} holds step {progress['done']}: not resumed")
                return None
            return agent, progress
        return None

    def delete(self) -> None:
        """Remove the run's checkpoints (once its record is saved)."""
        shutil.rmtree(self.folder, ignore_errors=True)
