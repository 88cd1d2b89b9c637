"""Cheap wall-clock accounting of where training time goes, read by the benchmarks."""

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch as th


class PhaseTimer:
    """
    Accumulates wall seconds per named phase. On a GPU, phases are timed without synchronizing by default, so
    they show where the Python side waits rather than kernel time; with ``synchronize=True`` (the benchmarks'
    ``--device cuda``) the device is synchronized at both ends of every phase, so each phase gets its own
    kernel time (at the cost of the overlap the asynchronous launches would give).

    :param synchronize: Synchronize the CUDA device around every measured phase (ignored without CUDA).
    """

    def __init__(self, synchronize: bool = False) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.synchronize = synchronize

    def _sync(self) -> None:
        if self.synchronize and th.cuda.is_available():
            th.cuda.synchronize()

    @contextmanager
    def measure(self, phase: str) -> Iterator[None]:
        self._sync()
        start = time.perf_counter()
        try:
            yield
        finally:
            self._sync()
            self.seconds[phase] += time.perf_counter() - start

    def reset(self) -> None:
        self.seconds.clear()


def synchronize(device: th.device | str) -> None:
    """Wait for the CUDA device's queued work (nothing elsewhere), so that a wall-clock span covers its kernels."""
    if th.device(device).type == "cuda":
        th.cuda.synchronize()


@dataclass
class TrainingTime:
    """
    What :func:`time_training_steps` measured.

    :param seconds_per_step: Wall seconds per timed training env step (collection and gradient steps).
    :param seconds_per_model_update: Of which the world model's updates, per update (None without a world model).
    :param warmup_seconds: Wall seconds of the untimed training steps (first calls, and compilation where on).
    """

    seconds_per_step: float
    seconds_per_model_update: float | None
    warmup_seconds: float


def time_training_steps(model: Any, steps: int, warmup_steps: int = 20) -> TrainingTime:
    """
    Time ``steps`` training env steps of an SB3 off-policy ``model`` not trained yet, with **value expansion on in
    every timed step**: its ``learning_starts`` random steps run untimed, then ``value_expansion_starts`` (where the
    model has one) is set to the current step, then ``warmup_steps`` training steps run untimed (lazy allocation,
    compilation), then ``steps`` are timed. On a GPU the device is synchronized around the timed span and around
    every phase of the model's ``phase_timer``, so the model updates' share is kernel time.

    :param model: E.g. ``SAC``, ``SACSVG`` or ``InvariantSACSVG``, freshly built.
    :param steps: Timed env steps.
    :param warmup_steps: Untimed training steps before them.
    """
    device = model.device
    model.learn(model.learning_starts)  # random warm-up
    if hasattr(model, "value_expansion_starts"):
        model.value_expansion_starts = model.num_timesteps
    synchronize(device)
    start = time.perf_counter()
    model.learn(warmup_steps, reset_num_timesteps=False)
    synchronize(device)
    warmup_seconds = time.perf_counter() - start
    timer = getattr(model, "phase_timer", None)
    if timer is not None:
        timer.reset()
        timer.synchronize = th.device(device).type == "cuda"
    updates_before = model._n_updates
    synchronize(device)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    synchronize(device)
    per_step = (time.perf_counter() - start) / steps
    if getattr(model, "model_trainer", None) is None:
        return TrainingTime(per_step, None, warmup_seconds)
    model_updates = (model._n_updates - updates_before) * model.model_gradient_steps
    return TrainingTime(per_step, timer.seconds["model"] / max(model_updates, 1), warmup_seconds)
