"""
Say what a run will cost: time the first training steps of ``learn()`` on a CPU and warn once when the
projected time for ``total_timesteps`` is long.

The projection is measured, not guessed: after ``skip_steps`` training steps (the first calls pay one-off
costs), the wall time of the next ``measure_steps`` environment steps gives the seconds per step, and the
projected total is the time spent so far plus that rate times the steps left. Until ``value_expansion_starts``
the actor uses SAC's loss, which is cheaper than the value expansion after it, so the projection of a run
that starts value expansion later is a lower bound.
"""

import time
import warnings
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_invariant_mbrl.algorithms.presets import CPU_SIZED_PRESETS

#: Default threshold of the warning, in projected hours (``cost_warning_hours``).
DEFAULT_WARNING_HOURS = 3.0


class RunCostWarning(UserWarning):
    """A CPU run's projected time is long; filter it with ``warnings.simplefilter("ignore", RunCostWarning)``."""


def now() -> float:
    """The clock of the estimate (module-level, so that tests can replace it)."""
    return time.perf_counter()


def format_duration(seconds: float) -> str:
    """``"78 h"``, ``"2.5 h"``, ``"12 min"``: a duration to the precision a projection deserves."""
    hours = seconds / 3600
    if hours >= 10:
        return f"{hours:.0f} h"
    if hours >= 1:
        return f"{hours:.1f} h"
    return f"{seconds / 60:.0f} min"


class RunCostEstimator(BaseCallback):
    """
    Measures the seconds per environment step over the first training steps and warns (once, via
    :class:`RunCostWarning`) when the projected time of the ``learn()`` call exceeds ``warning_hours``.

    :param warning_hours: Threshold in hours of projected wall time.
    :param skip_steps: Training steps left out of the measurement (warm-up of the first updates).
    :param measure_steps: Environment steps the rate is measured over.
    """

    def __init__(self, warning_hours: float = DEFAULT_WARNING_HOURS, skip_steps: int = 2, measure_steps: int = 10) -> None:
        super().__init__()
        self.warning_hours = warning_hours
        self.skip_steps = skip_steps
        self.measure_steps = measure_steps
        self.seconds_per_step: float | None = None
        self.projected_seconds: float | None = None
        self._learn_start = 0.0
        self._window_start: tuple[float, int] | None = None

    def _on_training_start(self) -> None:
        self._learn_start = now()
        self._window_start = None

    def _on_step(self) -> bool:
        if self.seconds_per_step is not None:
            return True
        steps = self.model.num_timesteps
        if steps < self.model.learning_starts + self.skip_steps:
            return True  # random warm-up steps, or the first training steps: not representative
        if self._window_start is None:
            self._window_start = (now(), steps)
            return True
        start_time, start_steps = self._window_start
        if steps - start_steps < self.measure_steps:
            return True
        current = now()
        self.seconds_per_step = (current - start_time) / (steps - start_steps)
        remaining = max(self.model._total_timesteps - steps, 0)
        self.projected_seconds = (current - self._learn_start) + remaining * self.seconds_per_step
        if self.projected_seconds > 3600 * self.warning_hours:
            self._warn()
        return True

    def _warn(self) -> None:
        model = self.model
        name = type(model).__name__
        warnings.warn(
            f"{name}: a training step takes {1000 * self.seconds_per_step:.0f} ms on this CPU "  # type: ignore[operator]
            f"(measured over {self.measure_steps} steps), so "
            f"learn({model._total_timesteps - model._num_timesteps_at_start:,}) "
            f"will take about {format_duration(self.projected_seconds)} in all "  # type: ignore[arg-type]
            f"(preset={model.preset!r}, sized for a GPU). On a CPU use {name}(env, preset='cpu'), or run on a GPU "
            f"with {name}(env, device='cuda'); silence this with cost_warning_hours=None.",
            RunCostWarning,
            stacklevel=2,
        )
        model._run_cost_warned = True


def with_cost_estimate(model: Any, callback: MaybeCallback) -> MaybeCallback:
    """
    ``callback`` plus a :class:`RunCostEstimator` when ``model`` trains on a CPU, has not warned yet and its
    ``cost_warning_hours`` is not None; otherwise ``callback`` unchanged.
    """
    hours = getattr(model, "cost_warning_hours", None)
    if hours is None or model.device.type != "cpu" or getattr(model, "_run_cost_warned", False):
        return callback
    if getattr(model, "preset", None) in CPU_SIZED_PRESETS:
        return callback
    estimator = RunCostEstimator(warning_hours=hours)
    if callback is None:
        return estimator
    if isinstance(callback, list):
        return CallbackList([*callback, estimator])
    if not isinstance(callback, BaseCallback):
        callback = ConvertCallback(callback)
    return CallbackList([callback, estimator])
