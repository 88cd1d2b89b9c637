"""SAC-SVG's target-entropy schedule."""

from dataclasses import dataclass


@dataclass(frozen=True)
class TargetEntropySchedule:
    """
    The SAC-SVG reference's ``target(step) = final + (init - final) * (1 - step / total_steps) ** decay``.

    :param init: Target entropy at the start of training.
    :param final: Target entropy at the end of training.
    :param decay: Exponent of the decay; smaller values stay near ``init`` longer.
    :param total_steps: Steps over which the target moves from ``init`` to ``final`` (the reference's run
        length, e.g. 1M for Hopper). None: the length of the current ``learn()`` call (SB3's progress).
    """

    init: float
    final: float
    decay: float = 1.0
    total_steps: int | None = None

    def __call__(self, progress_remaining: float) -> float:
        """The target at a given ``1 - step / total_steps`` (clipped at 0)."""
        return self.final + (self.init - self.final) * max(progress_remaining, 0.0) ** self.decay

    def at(self, num_timesteps: int, progress_remaining: float) -> float:
        """The target after ``num_timesteps`` steps, or at SB3's progress when ``total_steps`` is None."""
        if self.total_steps is None:
            return self(progress_remaining)
        return self(1.0 - num_timesteps / self.total_steps)

    @classmethod
    def parse(cls, value: "TargetEntropySchedule | tuple | list | dict") -> "TargetEntropySchedule":
        """Accept a schedule, an ``(init, final[, decay[, total_steps]])`` sequence or a dict with those keys (yml files)."""
        if isinstance(value, cls):
            return value
        if isinstance(value, dict) and {"init", "final"} <= set(value) <= {"init", "final", "decay", "total_steps"}:
            return cls(**value)
        if isinstance(value, (tuple, list)) and len(value) in (2, 3, 4):
            return cls(*value)
        raise ValueError(
            "target_entropy must be 'auto', a float, or a schedule (init, final[, decay[, total_steps]]) / "
            f"dict(init=, final=, decay=, total_steps=); got {value!r}."
        )


def parse_target_entropy(
    spec: "str | float | TargetEntropySchedule | tuple | list | dict",
    action_dim: int,
    num_timesteps: int = 0,
    progress_remaining: float = 1.0,
) -> tuple[float, TargetEntropySchedule | None]:
    """
    The constructor's ``target_entropy`` as ``(target now, schedule or None)``: ``"auto"`` is ``-action_dim``, a
    number stands, and a schedule's target now is its value at ``num_timesteps`` (its start when new, where training
    stopped after a load).
    """
    if isinstance(spec, str):
        if spec != "auto":
            raise ValueError(f"target_entropy must be 'auto', a float or a schedule, got {spec!r}.")
        return float(-action_dim), None
    if isinstance(spec, (int, float)):
        return float(spec), None
    schedule = TargetEntropySchedule.parse(spec)
    return schedule.at(num_timesteps, progress_remaining), schedule
