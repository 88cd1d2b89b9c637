"""SAC-SVG's target-entropy schedule."""

from dataclasses import dataclass


@dataclass(frozen=True)
class TargetEntropySchedule:
    """
    ``target(progress) = final + (init - final) * progress_remaining ** decay``, the SAC-SVG reference's
    ``final + (init - final) * (1 - step / total_steps) ** decay`` written with SB3's progress remaining
    (1 at the start of ``learn()``, 0 at its end).

    :param init: Target entropy at the start of training.
    :param final: Target entropy at the end of training.
    :param decay: Exponent of the decay; larger values reach ``final`` sooner.
    """

    init: float
    final: float
    decay: float = 1.0

    def __call__(self, progress_remaining: float) -> float:
        return self.final + (self.init - self.final) * max(progress_remaining, 0.0) ** self.decay

    @classmethod
    def parse(cls, value: "TargetEntropySchedule | tuple | list | dict") -> "TargetEntropySchedule":
        """Accept a schedule, an ``(init, final[, decay])`` sequence or a dict with those keys (yml files)."""
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            return cls(**value)
        if isinstance(value, (tuple, list)) and len(value) in (2, 3):
            return cls(*map(float, value))
        raise ValueError(
            f"target_entropy must be 'auto', a float, or a schedule (init, final[, decay]) / dict(init=, final=, decay=); got {value!r}."
        )
