"""How a world model is fit: the pluggable part. Trainers are chosen by name, by class or as an instance."""

from typing import Any

from sb3_invariant_mbrl.trainers.base import ModelTrainer, WindowSampler
from sb3_invariant_mbrl.trainers.causal import CausalModelTrainer, FactoredModelTrainer
from sb3_invariant_mbrl.trainers.invariant import (
    InvariantModelTrainer,
    LiteralInvariantModelTrainer,
    LivingInvariantModelTrainer,
)
from sb3_invariant_mbrl.trainers.mle import MLEModelTrainer

#: Trainer names accepted by ``model_trainer=``.
TRAINERS: dict[str, type[ModelTrainer]] = {
    "mle": MLEModelTrainer,
    "invariant": InvariantModelTrainer,
    "invariant_literal": LiteralInvariantModelTrainer,
    "invariant_living": LivingInvariantModelTrainer,
    "causal": CausalModelTrainer,
    "factored": FactoredModelTrainer,
}


def register_trainer(name: str, trainer_class: type[ModelTrainer]) -> None:
    """Make ``model_trainer=name`` build ``trainer_class``."""
    TRAINERS[name] = trainer_class


def make_trainer(spec: str | type[ModelTrainer] | ModelTrainer, **kwargs: Any) -> ModelTrainer:
    """
    Build a trainer from a name in :data:`TRAINERS`, a :class:`ModelTrainer` subclass (called with
    ``kwargs``) or an instance that has not been set up (used as is; ``kwargs`` must then be empty).
    """
    if isinstance(spec, ModelTrainer):
        if spec.is_setup:
            raise ValueError("This ModelTrainer instance is already set up; pass a fresh instance or its class.")
        if kwargs:
            raise ValueError(
                f"model_trainer_kwargs {sorted(kwargs)} cannot be applied to a trainer instance; pass its class instead."
            )
        return spec
    if isinstance(spec, str):
        if spec not in TRAINERS:
            raise ValueError(
                f"Unknown model_trainer {spec!r}. Available: {sorted(TRAINERS)}, a ModelTrainer subclass or an instance."
            )
        return TRAINERS[spec](**kwargs)
    if isinstance(spec, type) and issubclass(spec, ModelTrainer):
        return spec(**kwargs)
    raise TypeError(
        f"model_trainer must be a name in {sorted(TRAINERS)}, a ModelTrainer subclass or an instance, got {spec!r}."
    )


__all__ = [
    "TRAINERS",
    "CausalModelTrainer",
    "FactoredModelTrainer",
    "InvariantModelTrainer",
    "LiteralInvariantModelTrainer",
    "LivingInvariantModelTrainer",
    "MLEModelTrainer",
    "ModelTrainer",
    "WindowSampler",
    "make_trainer",
    "register_trainer",
]
