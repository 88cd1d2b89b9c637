"""Train an SB3 off-policy agent and save its replay buffer: the data the offline evaluation reads."""

import importlib
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from tqdm import tqdm

from sb3_invariant_mbrl.offline.errors import OfflineInputError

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

    def __init__(self, total_timesteps: int, disable: bool = False) -> None:
        super().__init__()
        self.total_timesteps = total_timesteps
        self.disable = disable
        self.bar: Any = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total_timesteps, desc="collect", unit="step", disable=self.disable, mininterval=5.0)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        if self.n_calls % 1000 == 0 and self.model.ep_info_buffer:
            returns = [info["r"] for info in self.model.ep_info_buffer]
            self.bar.set_postfix(ep_return=f"{sum(returns) / len(returns):.1f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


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
    :return: The path written (SB3 adds ``.pkl`` when missing), or the Minari dataset's directory.
    """
    if output_format not in ("sb3", "minari"):
        raise ValueError(f"output_format must be 'sb3' or 'minari', got {output_format!r}.")
    if output_format == "minari":
        from sb3_invariant_mbrl.offline import minari_io

        minari_io.check_new_dataset_id(str(output))
    cls = algorithm_class(algo)
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    kwargs: dict[str, Any] = {"buffer_size": buffer_size or steps, "seed": seed, "device": device, **(algo_kwargs or {})}
    if learning_starts is not None:
        kwargs["learning_starts"] = learning_starts
    model = cls("MlpPolicy", env, **kwargs)
    model.learn(total_timesteps=steps, callback=TqdmProgress(steps, disable=not progress))
    if output_format == "minari":
        env.close()
        description = (
            f"{steps} steps of SB3's {cls.__name__} on {env_id} (seed {seed}, {n_envs} envs), "
            "written by sb3_invariant_mbrl's offline collect"
        )
        return minari_io.write_minari_dataset(
            model.replay_buffer, str(output), env_id, algorithm_name=f"SB3 {cls.__name__}", description=description
        )
    output = Path(output)
    if output.suffix != ".pkl":
        output = output.with_name(output.name + ".pkl")
    output.parent.mkdir(parents=True, exist_ok=True)
    model.save_replay_buffer(output)
    env.close()
    return output
