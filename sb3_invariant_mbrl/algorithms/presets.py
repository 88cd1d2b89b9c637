"""
Presets: named, coherent sets of defaults for the SAC-SVG family, chosen with one constructor argument.

``SACSVG(env, preset="cpu")`` takes every setting of the ``"cpu"`` table that the call does not give itself:
explicit arguments always win. Dict-valued settings (``policy_kwargs``, ``dynamics_kwargs``,
``model_trainer_kwargs``) are merged key by key, so ``policy_kwargs=dict(activation_fn=nn.Tanh)`` keeps the
preset's ``net_arch``. Keyword arguments of a trainer that only one trainer accepts (the invariant trainer's
critic) sit in :data:`TRAINER_PRESETS`, keyed by trainer name, and apply only when that trainer is used.

An algorithm opts in by decorating its ``__init__`` with :func:`uses_presets` (its signature must have a
``preset`` parameter) and naming its tables in the class attributes ``presets`` and ``trainer_presets``;
a subclass with more arguments (e.g. a TQC variant) extends the tables and decorates its own ``__init__``.
"""

import copy
import functools
import inspect
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, TypeVar

from sb3_invariant_mbrl.trainers import TRAINERS, ModelTrainer
from sb3_invariant_mbrl.trainers.base import REFERENCE_BATCH_SIZE
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics

#: Settings whose value is a dict of keyword arguments: merged key by key with the preset's.
DICT_SETTINGS = ("policy_kwargs", "dynamics_kwargs", "model_trainer_kwargs")

#: Settings a ``ModelTrainer`` instance keeps for itself: a preset does not fill them when one is passed.
INSTANCE_SETTINGS = (
    "dynamics_kwargs",
    "model_learning_rate",
    "model_batch_size",
    "model_max_grad_norm",
    "model_trainer_kwargs",
)

#: The reference's dynamics model: ``RecurrentDynamics``' own defaults (their one home).
REFERENCE_DYNAMICS: dict[str, Any] = {
    name: parameter.default
    for name, parameter in inspect.signature(RecurrentDynamics.__init__).parameters.items()
    if name in ("encoder_hidden", "latent_dim", "gru_hidden", "gru_layers", "decoder_hidden")
}

#: The trust rule of both presets, chosen by issue 24's evidence (``python -m benchmarks.expansion report``, the rule
#: fixed before the runs; ``docs/expansion_trust.md``). SAC-SVG's literal expansion is ``expansion_trust=None``.
DEFAULT_EXPANSION_TRUST = "in_range"

#: The paper's configuration, the default: the SAC-SVG reference's and the invariance paper's Table 3 sizes
#: (actor and critic 4 x 512, GRU model of width 512 with 2 layers, 4 model updates per step). Sized for a GPU.
#: This table is the home of these values: the constructors' signature defaults read it, and the model's
#: sizes and batch size are read from their own homes (``RecurrentDynamics``, ``trainers.base``).
PAPER: dict[str, Any] = dict(
    learning_rate=1e-4,
    batch_size=1024,
    ent_coef="auto_0.1",
    policy_kwargs=dict(net_arch=[512, 512, 512, 512]),
    model_batch_size=REFERENCE_BATCH_SIZE,
    model_gradient_steps=4,
    value_expansion_starts=10_000,
    dynamics_kwargs=REFERENCE_DYNAMICS,
    reward_net_arch=(512, 512),
    termination_net_arch=(512, 512),
    expansion_trust=DEFAULT_EXPANSION_TRUST,
)

#: Sized for a CPU: the configuration of ``python -m benchmarks.compare_algorithms`` (SB3 SAC's learning rate, batch
#: and temperature, actor and critic 2 x 128, a GRU model of width 64 with 1 layer, one model update per step,
#: value expansion after 2000 steps).
CPU: dict[str, Any] = dict(
    learning_rate=3e-4,
    batch_size=256,
    ent_coef="auto",
    policy_kwargs=dict(net_arch=[128, 128]),
    model_batch_size=256,
    model_gradient_steps=1,
    value_expansion_starts=2000,
    dynamics_kwargs=dict(encoder_hidden=(64,), latent_dim=64, gru_hidden=64, gru_layers=1, decoder_hidden=()),
    reward_net_arch=(64, 64),
    termination_net_arch=(64,),
    expansion_trust=DEFAULT_EXPANSION_TRUST,
)

#: The presets of SACSVG and InvariantSACSVG, by name.
SAC_SVG_PRESETS: dict[str, dict[str, Any]] = {"paper": PAPER, "cpu": CPU}

#: TQC's quantile critics in both presets of TQCSVG: 2 critics of 25 quantiles (sb3-contrib's defaults and
#: rl-zoo3's on every MuJoCo env; the TQC paper used 5 critics, which would more than double the critic's cost).
#: ``top_quantiles_to_drop_per_net`` is a plain argument of TQCSVG (default 2, sb3-contrib's and rl-zoo3's).
TQC_QUANTILES: dict[str, Any] = dict(n_quantiles=25, n_critics=2)

#: The presets of TQCSVG and InvariantTQCSVG: SACSVG's, with TQC's quantile critics in ``policy_kwargs``.
TQC_SVG_PRESETS: dict[str, dict[str, Any]] = {
    name: {**settings, "policy_kwargs": {**settings["policy_kwargs"], **TQC_QUANTILES}}
    for name, settings in SAC_SVG_PRESETS.items()
}

#: Per trainer name, per preset: extra ``model_trainer_kwargs`` (the invariant trainer's critic ``g``:
#: Table 3's one hidden layer of 512 for the paper, one of 64 with 32 outputs on a CPU).
TRAINER_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "invariant": {
        "paper": dict(critic_hidden=(512,), critic_output_dim=128),
        "cpu": dict(critic_hidden=(64,), critic_output_dim=32),
    },
}
# the pseudocode's trainer and the living one have the same critic
TRAINER_PRESETS["invariant_literal"] = TRAINER_PRESETS["invariant_living"] = TRAINER_PRESETS["invariant"]

#: Presets sized for a CPU: learn() does not warn about their projected cost.
CPU_SIZED_PRESETS = frozenset({"cpu"})


def trainer_name(model_trainer: Any) -> str | None:
    """The registered name of a ``model_trainer`` spec (a name or a class); None for an instance or an unknown spec."""
    if isinstance(model_trainer, str):
        return model_trainer
    if isinstance(model_trainer, type) and issubclass(model_trainer, ModelTrainer):
        return next((name for name, cls in TRAINERS.items() if cls is model_trainer), None)
    return None


def preset_settings(
    presets: Mapping[str, Mapping[str, Any]],
    preset: str,
    model_trainer: Any = None,
    trainer_presets: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None,
) -> dict[str, Any]:
    """
    The settings of ``preset`` (a deep copy), with the trainer-specific ``model_trainer_kwargs`` of
    ``model_trainer`` merged in.

    :param presets: The algorithm's tables, by preset name.
    :param preset: The preset's name.
    :param model_trainer: The ``model_trainer`` argument (name, class or instance) the preset is resolved for.
    :param trainer_presets: Per trainer name, per preset, extra ``model_trainer_kwargs``.
    """
    if preset not in presets:
        raise ValueError(f"Unknown preset {preset!r}. Available: {sorted(presets)} (e.g. preset='cpu' on a CPU).")
    settings = copy.deepcopy(dict(presets[preset]))
    if isinstance(model_trainer, ModelTrainer):  # its own sizes stand; SACSVG refuses settings it would ignore
        settings = {key: value for key, value in settings.items() if key not in INSTANCE_SETTINGS}
    extra = (trainer_presets or {}).get(trainer_name(model_trainer) or "", {}).get(preset, {})
    if extra:
        settings["model_trainer_kwargs"] = {**settings.get("model_trainer_kwargs", {}), **copy.deepcopy(dict(extra))}
    return settings


def merge_explicit(settings: Mapping[str, Any], explicit: Mapping[str, Any]) -> dict[str, Any]:
    """``settings`` overridden by ``explicit``; dict-valued settings are merged key by key (explicit keys win)."""
    merged = dict(settings)
    for key, value in explicit.items():
        if key in DICT_SETTINGS and isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    return merged


def strip_preset_settings(settings: Mapping[str, Any], preset_keys: Mapping[str, Any]) -> dict[str, Any]:
    """
    ``settings`` without the keys a preset sets (for dict-valued settings, without the preset's inner keys;
    emptied dicts are dropped). The zoo uses it so that ``-params preset:cpu`` replaces the yml's sizes.
    """
    stripped = {}
    for key, value in settings.items():
        if key not in preset_keys:
            stripped[key] = value
        elif key in DICT_SETTINGS and isinstance(value, Mapping) and isinstance(preset_keys[key], Mapping):
            remaining = {k: v for k, v in value.items() if k not in preset_keys[key]}
            if remaining:
                stripped[key] = remaining
    return stripped


InitT = TypeVar("InitT", bound=Callable[..., None])

#: The instance the outermost preset-using ``__init__`` in progress builds, and the arguments its caller gave.
_CONSTRUCTING: ContextVar[tuple[Any, dict[str, Any]] | None] = ContextVar("preset_construction", default=None)


def explicit_arguments(instance: Any) -> dict[str, Any] | None:
    """
    During ``instance``'s preset-using ``__init__``, the arguments its caller gave (before the preset filled the
    others; ``**kwargs`` under ``"kwargs"``); None outside one. Lets a check speak only of what the user passed.
    """
    current = _CONSTRUCTING.get()
    return current[1] if current is not None and current[0] is instance else None


@contextmanager
def _constructing(instance: Any, given: dict[str, Any]) -> Iterator[None]:
    """Record ``given`` for ``instance`` unless an outer ``__init__`` (e.g. a subclass's) already recorded its caller's."""
    current = _CONSTRUCTING.get()
    if current is not None and current[0] is instance:
        yield
        return
    token = _CONSTRUCTING.set((instance, given))
    try:
        yield
    finally:
        _CONSTRUCTING.reset(token)


def uses_presets(init: InitT) -> InitT:
    """
    Decorate an algorithm's ``__init__`` so that arguments not given in the call come from its preset
    (``type(self).presets[preset]``, plus ``type(self).trainer_presets`` for the trainer in use).
    Only parameters of the decorated signature are filled; the signature itself is kept for ``inspect``.
    """
    signature = inspect.signature(init)
    if "preset" not in signature.parameters:
        raise TypeError(f"{init.__qualname__} needs a 'preset' parameter to use presets.")
    instance_parameter = next(iter(signature.parameters))  # ``self``

    @functools.wraps(init)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
        bound = signature.bind(self, *args, **kwargs)
        given = {key: value for key, value in bound.arguments.items() if key != instance_parameter}
        bound.arguments.update(preset_arguments(type(self), signature, given))
        with _constructing(self, given):
            init(*bound.args, **bound.kwargs)

    return wrapper  # type: ignore[return-value]


def preset_arguments(cls: type, signature: inspect.Signature, given: Mapping[str, Any]) -> dict[str, Any]:
    """
    The arguments of ``cls``'s constructor (``signature``) that its preset sets, with the ``given`` ones merged in
    (:func:`merge_explicit`): what :func:`uses_presets` puts into the call.
    """
    preset = given.get("preset", signature.parameters["preset"].default)
    trainer_parameter = signature.parameters.get("model_trainer")
    model_trainer = given.get("model_trainer", trainer_parameter.default if trainer_parameter else None)
    settings = preset_settings(cls.presets, preset, model_trainer, getattr(cls, "trainer_presets", None))  # type: ignore[attr-defined]
    settings = {key: value for key, value in settings.items() if key in signature.parameters}
    explicit = {key: value for key, value in given.items() if key in settings}
    return merge_explicit(settings, explicit)


def resolved_arguments(cls: type, **given: Any) -> dict[str, Any]:
    """
    Every constructor argument ``cls(**given)`` runs with: the given ones, the preset's where ``cls`` uses presets,
    and the signature's defaults for the rest (``**kwargs`` under ``"kwargs"``). Builds nothing.
    """
    signature = inspect.signature(cls.__init__)
    bound = signature.bind_partial(None, **given)
    instance_parameter = next(iter(signature.parameters))
    if "preset" in signature.parameters and hasattr(cls, "presets"):
        bound.arguments.update(preset_arguments(cls, signature, {k: v for k, v in given.items() if k in signature.parameters}))
    bound.apply_defaults()
    return {key: value for key, value in bound.arguments.items() if key != instance_parameter}
