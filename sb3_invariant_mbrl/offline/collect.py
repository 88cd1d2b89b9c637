"""
Train an SB3 off-policy agent and save its replay buffer: the data the offline evaluation reads.

A long collection checkpoints itself (the agent and its buffer, every ``checkpoint_every`` steps, into
``<output>.partial/``), so that the same call after a kill resumes from the newest checkpoint instead of step 0; the
folder is deleted once the buffer is saved. A resumed buffer is not the one an unkilled run gives, bit for bit: the
episode in progress at the checkpoint ends there (stored as a time-limit truncation, so no window spans it) and the
random streams start again.
"""

import importlib
import json
import shutil
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from tqdm import tqdm

from sb3_invariant_mbrl.buffers import mark_episode_break
from sb3_invariant_mbrl.offline.errors import OfflineInputError

#: Env steps between two checkpoints of a collection (``collect_buffer``'s ``checkpoint_every`` default).
CHECKPOINT_EVERY = 10_000
_STEP_PREFIX = "step_"

#: ``--algo`` names: (module, class) of SB3's off-policy algorithms and sb3-contrib's TQC.
ALGORITHMS: dict[str, tuple[str, str]] = {
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "ddpg": ("stable_baselines3", "DDPG"),
    "tqc": ("sb3_contrib", "TQC"),
}


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    if name not in ALGORITHMS:
        raise OfflineInputError(f"Unknown algorithm {name!r}; choose one of {sorted(ALGORITHMS)}.")
    module, cls = ALGORITHMS[name]
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as error:
        raise OfflineInputError(f"--algo {name} needs the {module} package: pip install {module.replace('_', '-')}") from error


class TqdmProgress(BaseCallback):
    """A tqdm progress bar over environment steps, showing the mean return of the last 100 episodes."""

    def __init__(self, total_timesteps: int, disable: bool = False, initial: int = 0) -> None:
        super().__init__()
        self.total_timesteps = total_timesteps
        self.disable = disable
        self.initial = initial
        self.bar: Any = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(
            total=self.total_timesteps,
            initial=self.initial,
            desc="collect",
            unit="step",
            disable=self.disable,
            mininterval=5.0,
        )

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        if self.n_calls % 1000 == 0 and self.model.ep_info_buffer:
            returns = [info["r"] for info in self.model.ep_info_buffer]
            self.bar.set_postfix(ep_return=f"{sum(returns) / len(returns):.1f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class CollectCheckpoints(BaseCallback):
    """
    Every ``every`` env steps, the agent and its replay buffer into ``folder/step_<n>/`` (written under a temporary
    name and renamed, so that a kill during the write leaves the previous checkpoint whole), with ``settings``; the
    older checkpoints are then deleted.
    """

    def __init__(self, folder: Path, every: int, settings: dict[str, Any]) -> None:
        super().__init__()
        self.folder, self.every, self.settings = folder, every, settings
        self.next_save = 0

    def _on_training_start(self) -> None:
        self.next_save = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:  # after the step's transition is stored (on_step comes before)
        if self.model.num_timesteps >= self.next_save:
            self.save()
            self.next_save = (self.model.num_timesteps // self.every + 1) * self.every

    def save(self) -> None:
        steps = self.model.num_timesteps
        final = self.folder / f"{_STEP_PREFIX}{steps:09d}"
        temporary = self.folder / f".{final.name}.writing"
        shutil.rmtree(temporary, ignore_errors=True)
        temporary.mkdir(parents=True)
        self.model.save(temporary / "agent.zip")
        self.model.save_replay_buffer(temporary / "buffer.pkl")
        (temporary / "settings.json").write_text(json.dumps(dict(self.settings, num_timesteps=steps)))
        temporary.rename(final)
        for older in self.folder.glob(f"{_STEP_PREFIX}*"):
            if older != final:
                shutil.rmtree(older, ignore_errors=True)


def newest_checkpoint(folder: Path, settings: dict[str, Any]) -> Path | None:
    """
    The newest whole checkpoint in ``folder`` (None: none); one made with other ``settings`` is refused in one line,
    so that a different collection never continues it.
    """
    found = sorted(path for path in folder.glob(f"{_STEP_PREFIX}*") if (path / "settings.json").is_file())
    if not found:
        return None
    saved = json.loads((found[-1] / "settings.json").read_text())
    differ = sorted(key for key in settings if saved.get(key) != settings[key])
    if differ:
        raise OfflineInputError(
            f"{folder} holds a partial collection made with other {', '.join(differ)}: give the same settings to resume "
            "it, or delete that folder to start again."
        )
    return found[-1]


def collect_buffer(
    env_id: str,
    steps: int,
    output: str | Path,
    algo: str = "sac",
    seed: int = 0,
    n_envs: int = 1,
    buffer_size: int | None = None,
    learning_starts: int | None = None,
    algo_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    device: str = "cpu",
    output_format: str = "sb3",
    checkpoint_every: int | None = CHECKPOINT_EVERY,
) -> Path:
    """
    Train ``algo`` on ``env_id`` for ``steps`` environment steps and save its replay buffer.

    :param buffer_size: Transitions the buffer keeps; ``steps`` by default (nothing is overwritten).
    :param learning_starts: Random-action steps before learning; the algorithm's default if None. Setting it
        to ``steps`` makes a buffer of uniformly random actions without any gradient step.
    :param algo_kwargs: Further constructor arguments of the algorithm (e.g. ``policy_kwargs``).
    :param output_format: ``"sb3"``: ``output`` is the file SB3's ``save_replay_buffer`` writes; ``"minari"``:
        ``output`` is a Minari dataset id, written to Minari's local storage (checked before training; see
        :mod:`sb3_invariant_mbrl.offline.minari_io`).
    :param checkpoint_every: Env steps between checkpoints (see the module docstring), into ``<output>.partial/``
        (``<dataset id>.partial/`` in the working directory for Minari); None: none, and nothing is resumed.
    :return: The path written (SB3 adds ``.pkl`` when missing), or the Minari dataset's directory.
    """
    if output_format not in ("sb3", "minari"):
        raise ValueError(f"output_format must be 'sb3' or 'minari', got {output_format!r}.")
    if output_format == "minari":
        from sb3_invariant_mbrl.offline import minari_io

        minari_io.check_new_dataset_id(str(output))
    cls = algorithm_class(algo)
    if output_format == "sb3":
        output = Path(output)
        if output.suffix != ".pkl":
            output = output.with_name(output.name + ".pkl")
        output.parent.mkdir(parents=True, exist_ok=True)  # before the training, not after it
        folder = output.with_name(output.name + ".partial")
    else:
        folder = Path(str(output).replace("/", "__") + ".partial")
    settings = dict(
        env=env_id,
        steps=steps,
        algo=algo,
        seed=seed,
        n_envs=n_envs,
        buffer_size=buffer_size,
        learning_starts=learning_starts,
        algo_kwargs=algo_kwargs or {},
    )
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    checkpoint = newest_checkpoint(folder, json.loads(json.dumps(settings))) if checkpoint_every else None
    if checkpoint is not None:  # resume: the agent, its buffer, its step count; the episode in progress ends here
        model = cls.load(checkpoint / "agent.zip", env=env, device=device)
        model.load_replay_buffer(checkpoint / "buffer.pkl")
        mark_episode_break(model.replay_buffer)
    else:
        kwargs: dict[str, Any] = {"buffer_size": buffer_size or steps, "seed": seed, "device": device, **(algo_kwargs or {})}
        if learning_starts is not None:
            kwargs["learning_starts"] = learning_starts
        model = cls("MlpPolicy", env, **kwargs)
    done = model.num_timesteps
    callbacks: list[BaseCallback] = [TqdmProgress(steps, disable=not progress, initial=done)]
    if checkpoint_every:
        callbacks.append(CollectCheckpoints(folder, checkpoint_every, json.loads(json.dumps(settings))))
    model.learn(total_timesteps=steps - done, callback=callbacks, reset_num_timesteps=checkpoint is None)
    if output_format == "minari":
        env.close()
        description = (
            f"{steps} steps of SB3's {cls.__name__} on {env_id} (seed {seed}, {n_envs} envs), "
            "written by sb3_invariant_mbrl's offline collect"
        )
        written = minari_io.write_minari_dataset(
            model.replay_buffer, str(output), env_id, algorithm_name=f"SB3 {cls.__name__}", description=description
        )
    else:
        model.save_replay_buffer(output)
        env.close()
        written = output
    shutil.rmtree(folder, ignore_errors=True)
    return written
