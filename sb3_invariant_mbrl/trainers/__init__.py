"""How a world model is fit: the pluggable part. Trainers are chosen by name, by class or as an instance."""

from typing import Any

from sb3_invariant_mbrl.registry import Registry, moved_to_research
from sb3_invariant_mbrl.trainers.base import ModelTrainer, WindowSampler
from sb3_invariant_mbrl.trainers.causal import CausalModelTrainer, FactoredModelTrainer
from sb3_invariant_mbrl.trainers.invariant import InvariantModelTrainer
from sb3_invariant_mbrl.trainers.mle import MLEModelTrainer

#: Trainer names accepted by ``model_trainer=``: ``"mle"`` (SACSVG's default), ``"invariant"`` (the paper's trainer,
#: InvariantSACSVG's default), ``"causal"`` (a factored model with learned parents) and ``"factored"`` (the factored
#: model with every edge). The research shelf's (``"invariant_literal"``, ``"invariant_living"``) are found by name too.
TRAINERS: Registry[type[ModelTrainer]] = Registry(
    "model_trainer",
    {
        "mle": MLEModelTrainer,
        "invariant": InvariantModelTrainer,
        "causal": CausalModelTrainer,
        "factored": FactoredModelTrainer,
    },
    research=("invariant_literal", "invariant_living"),
)

#: The trainers that moved to the research shelf, for old imports and save files.
__getattr__ = moved_to_research(
    __name__,
    dict.fromkeys(("LiteralInvariantModelTrainer", "LivingInvariantModelTrainer"), "sb3_invariant_mbrl.research.trainers"),
)


def register_trainer(name: str, trainer_class: type[ModelTrainer]) -> None:
    """Make ``model_trainer=name`` build ``trainer_class``."""
    TRAINERS.register(name, trainer_class)


def trainer_class(spec: str | type[ModelTrainer] | ModelTrainer) -> type[ModelTrainer]:
    """
    The class a ``model_trainer`` spec builds (a name, a class or an instance), without building it: an unknown name
    or another kind of spec is one ``ValueError`` / ``TypeError`` line naming what is valid.
    """
    if isinstance(spec, ModelTrainer):
        return type(spec)
    if isinstance(spec, str):
        if spec not in TRAINERS:
            raise ValueError(TRAINERS.unknown(spec, ", a ModelTrainer subclass or an instance"))
        return TRAINERS[spec]
    if isinstance(spec, type) and issubclass(spec, ModelTrainer):
        return spec
    raise TypeError(
        f"model_trainer must be a name in {sorted(TRAINERS)}, a ModelTrainer subclass or an instance, got {spec!r}."
    )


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
    return trainer_class(spec)(**kwargs)


__all__ = [
    "TRAINERS",
    "CausalModelTrainer",
    "FactoredModelTrainer",
    "InvariantModelTrainer",
    "MLEModelTrainer",
    "ModelTrainer",
    "WindowSampler",
    "make_trainer",
    "register_trainer",
    "trainer_class",
]
