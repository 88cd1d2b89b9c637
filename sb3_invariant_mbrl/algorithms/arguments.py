"""Checks of SACSVG's world-model arguments at construction, so that none is accepted and then ignored."""

import warnings
from dataclasses import dataclass, field
from typing import Any

from stable_baselines3.common.vec_env import VecNormalize

from sb3_invariant_mbrl.algorithms.expansion_trust import check_expansion_trust_options
from sb3_invariant_mbrl.option_checks import is_integer
from sb3_invariant_mbrl.trainers import ModelTrainer, trainer_class
from sb3_invariant_mbrl.trainers.base import REFERENCE_BATCH_SIZE, REFERENCE_LEARNING_RATE, REFERENCE_MAX_GRAD_NORM


@dataclass
class TrainerSettings:
    """
    What the dynamics-model trainer is built with; ``None`` in the constructor means "not given".

    :param dynamics_kwargs: Sizes of ``RecurrentDynamics``.
    :param learning_rate: Adam learning rate of the dynamics model(s) and of the reward and termination models.
    :param batch_size: Windows per dynamics-model update.
    :param max_grad_norm: Gradient-norm clip of each dynamics-model update.
    """

    dynamics_kwargs: dict[str, Any] = field(default_factory=dict)
    learning_rate: float = REFERENCE_LEARNING_RATE
    batch_size: int = REFERENCE_BATCH_SIZE
    max_grad_norm: float = REFERENCE_MAX_GRAD_NORM


#: Constructor argument -> field of :class:`TrainerSettings`.
TRAINER_ARGUMENTS = {
    "dynamics_kwargs": "dynamics_kwargs",
    "model_learning_rate": "learning_rate",
    "model_batch_size": "batch_size",
    "model_max_grad_norm": "max_grad_norm",
}


def check_world_model_arguments(
    horizon: int,
    model_trainer: Any,
    model_trainer_kwargs: dict[str, Any] | None,
    model_gradient_steps: Any,
    model_horizon: Any,
    base_name: str = "SAC",
    passed_trainer_kwargs: dict[str, Any] | None = None,
    passed_dynamics_kwargs: dict[str, Any] | None = None,
    **trainer_arguments: Any,
) -> TrainerSettings:
    """
    Raise a clear error for world-model arguments that would fail later or be silently ignored, and return
    the settings the trainer is built with.

    A ``ModelTrainer`` instance carries its own sizes, learning rate, batch size and clip, so none of the
    ``TRAINER_ARGUMENTS`` (nor ``model_trainer_kwargs``) may come with it; the settings are then read from the
    instance (its learning rate also drives the reward and termination models).

    :param base_name: The SB3 algorithm that ``horizon=0`` reproduces (``"SAC"``, ``"TQC"``), for the messages.
    :param passed_trainer_kwargs: The ``model_trainer_kwargs`` the caller passed, without those a preset added: the
        only ones ``horizon=0`` warns about (None: all of ``model_trainer_kwargs``).
    :param passed_dynamics_kwargs: The ``dynamics_kwargs`` the caller passed (not a preset's): a warning names those
        the trainer's model does not use (``ModelTrainer.ignored_dynamics_kwargs``).
    :param trainer_arguments: The constructor's ``TRAINER_ARGUMENTS``, ``None`` where not given.
    """
    if not is_integer(model_gradient_steps) or model_gradient_steps < 0:
        raise ValueError(
            f"model_gradient_steps must be an integer >= 0 (model updates per gradient step), got {model_gradient_steps!r}."
        )
    if model_horizon is not None and (not is_integer(model_horizon) or model_horizon < 1):
        raise ValueError(
            f"model_horizon must be an integer >= 1 (transitions per training window) or None, got {model_horizon!r}."
        )
    warn_about_ignored_dynamics_kwargs(trainer_class(model_trainer), passed_dynamics_kwargs or {})
    given = {name: value for name, value in trainer_arguments.items() if value is not None}
    unused = model_trainer_kwargs if passed_trainer_kwargs is None else passed_trainer_kwargs
    if horizon == 0 and unused:
        warnings.warn(
            f"horizon=0 is plain {base_name} with no world model: model_trainer_kwargs {sorted(unused)} are not used.",
            UserWarning,
            stacklevel=3,
        )
    if not isinstance(model_trainer, ModelTrainer):
        return TrainerSettings(**{TRAINER_ARGUMENTS[name]: value for name, value in given.items()})
    if given or model_trainer_kwargs:
        names = sorted([*given, *(["model_trainer_kwargs"] if model_trainer_kwargs else [])])
        raise ValueError(
            f"{names} cannot be applied to a ModelTrainer instance, which keeps its own settings: set them on the "
            "instance, or pass its class as model_trainer."
        )
    return TrainerSettings(
        dynamics_kwargs=dict(model_trainer.dynamics_kwargs),
        learning_rate=model_trainer.learning_rate,
        batch_size=model_trainer.batch_size,
        max_grad_norm=model_trainer.max_grad_norm,
    )


def warn_about_ignored_dynamics_kwargs(trainer: type[ModelTrainer], dynamics_kwargs: dict[str, Any]) -> None:
    """Warn where the caller's ``dynamics_kwargs`` size parts the ``trainer`` class's model does not have (factored)."""
    ignored = trainer.ignored_dynamics_kwargs(dynamics_kwargs)
    if ignored:
        warnings.warn(
            f"dynamics_kwargs {ignored} size a recurrent model, which {trainer.__name__} does not build: they are "
            "ignored (its model's sizes are dynamics_kwargs hidden, or model_trainer_kwargs variable_hidden).",
            UserWarning,
            stacklevel=4,
        )


def check_expansion_trust(
    expansion_trust: Any, expansion_trust_kwargs: dict[str, Any] | None, horizon: int, passed: bool = True
) -> None:
    """
    Refuse an unknown ``expansion_trust`` rule or options it does not take (one line naming the valid ones), and warn
    where no value expansion would use it (``horizon <= 1``), unless the rule is the preset's (``passed=False``).
    """
    if check_expansion_trust_options(expansion_trust, expansion_trust_kwargs) is not None and horizon <= 1 and passed:
        warnings.warn(
            f"expansion_trust={expansion_trust!r} has no effect with horizon={horizon}: value expansion needs horizon >= 2.",
            UserWarning,
            stacklevel=3,
        )


def check_buffer_holds_a_window(buffer_rows: int, n_envs: int, window_length: int, base_name: str = "SAC") -> None:
    """Refuse a replay buffer whose env columns are shorter than one model training window."""
    if buffer_rows < window_length:
        raise ValueError(
            f"buffer_size={buffer_rows * n_envs} keeps {buffer_rows} steps per env (n_envs={n_envs}), fewer than the "
            f"{window_length} transitions of one model training window (model_horizon, or horizon): the world model "
            f"would never be trained. Use buffer_size >= {window_length * n_envs}, or horizon=0 for plain {base_name}."
        )


def check_no_observation_normalization(
    normalize_vec: VecNormalize | None, needs_own_normalization: bool, algorithm: str = "SACSVG"
) -> None:
    """
    Refuse ``VecNormalize(norm_obs=True)``: SACSVG normalizes observations itself, and SB3 would hand the
    actor and critics VecNormalize's observations while the world model and the running statistics see raw ones.

    :param normalize_vec: The algorithm's ``VecNormalize`` wrapper, if any.
    :param needs_own_normalization: Whether the algorithm normalizes observations itself (a world model, or a
        ``NormalizedFlattenExtractor`` in the policy); plain SAC with another extractor may use VecNormalize.
    :param algorithm: The algorithm's class name, for the message.
    """
    if normalize_vec is None or not normalize_vec.norm_obs or not needs_own_normalization:
        return
    raise ValueError(
        f"VecNormalize(norm_obs=True) is not supported: {algorithm} normalizes observations itself (running mean and "
        "std shared by the world model, the actor and the critics). Use VecNormalize(norm_obs=False) (norm_reward "
        'is fine) or no VecNormalize; in rl-zoo3, normalize: "dict(norm_obs=False, norm_reward=True)".'
    )
