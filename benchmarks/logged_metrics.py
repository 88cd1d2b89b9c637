"""
What an agent logs while it trains, kept for a benchmark record and averaged per checkpoint interval (issue 24's
diagnosis reads the value expansion's ``train/*`` terms and the callback's ``model_error/*``).

SB3 dumps its log only every few episodes, and a dump holds the last value recorded of each key, so the dumps see one
``train()`` call in hundreds. :class:`StepValues` reads the values of every ``train()`` call instead (at the next env
step, before any dump clears them); :class:`DumpRecorder` keeps what a callback dumps itself, as
``ModelTestErrorCallback`` does.
"""

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger

#: One observation: the step and the values then.
Observation = tuple[int, dict[str, float]]


def numeric_values(key_values: dict[str, Any], prefixes: tuple[str, ...]) -> dict[str, float]:
    return {
        key: float(value)
        for key, value in key_values.items()
        if key.startswith(prefixes) and isinstance(value, (int, float, np.floating, np.integer))
    }


class DumpRecorder(KVWriter):
    """An SB3 logger output that keeps every dump's numeric values with their step, in memory."""

    def __init__(self, prefixes: Sequence[str]) -> None:
        self.prefixes = tuple(prefixes)
        self.dumps: list[Observation] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        values = numeric_values(key_values, self.prefixes)
        if values:
            self.dumps.append((int(step), values))

    def close(self) -> None:
        pass


def recording_logger(prefixes: Sequence[str]) -> tuple[Logger, DumpRecorder]:
    """A logger with no other output than a :class:`DumpRecorder` of the keys that start with one of ``prefixes``."""
    recorder = DumpRecorder(prefixes)
    return Logger(folder=None, output_formats=[recorder]), recorder


class StepValues(BaseCallback):
    """
    At every env step, the logged values of the keys that start with one of ``prefixes`` that the last ``train()``
    call recorded (each call's values are read once: at the step after it, with ``train_freq=1``).
    """

    def __init__(self, prefixes: Sequence[str], observations: list[Observation]) -> None:
        super().__init__()
        self.prefixes = tuple(prefixes)
        self.observations = observations
        self._updates_seen = -1

    def _on_step(self) -> bool:
        updates = int(getattr(self.model, "_n_updates", 0))
        if updates != self._updates_seen:  # a train() call since the last read
            self._updates_seen = updates
            values = numeric_values(self.logger.name_to_value, self.prefixes)
            if values:
                self.observations.append((self.num_timesteps, values))
        return True


def interval_means(dumps: list[Observation], checkpoints: Sequence[int]) -> dict[str, list[float | None]]:
    """
    Per key, the mean of its dumped values in each checkpoint interval (``(previous checkpoint, checkpoint]``, the
    first from 0), None where it was not dumped in that interval.
    """
    keys = sorted({key for _, values in dumps for key in values})
    means: dict[str, list[float | None]] = {key: [] for key in keys}
    bounds = [0, *checkpoints]
    for low, high in zip(bounds[:-1], bounds[1:]):
        inside = [values for step, values in dumps if low < step <= high]
        for key in keys:
            found = [values[key] for values in inside if key in values]
            means[key].append(float(np.mean(found)) if found else None)
    return means
