"""
Presets: named, coherent sets of defaults for the SAC-SVG family, chosen with one constructor argument.

``SACSVG(env, preset="cpu")`` takes every setting of the ``"cpu"`` table that the call does not give itself:
explicit arguments always win. The arguments a preset sets default to :data:`FROM_PRESET` in the constructors'
signatures, so an explicit value is told apart from a default even when they are equal. Dict-valued settings
(``policy_kwargs``, ``dynamics_kwargs``, ``model_trainer_kwargs``) are merged key by key, so
``policy_kwargs=dict(activation_fn=nn.Tanh)`` keeps the preset's ``net_arch``. Keyword arguments that only one trainer
accepts (the invariant trainer's critic) are that trainer class's ``preset_kwargs``, and apply only when it is used.

The constructors call :func:`apply_preset` first thing; :func:`resolved_arguments` gives what a call would run with,
building nothing.
"""

import copy
import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

from sb3_invariant_mbrl.trainers import ModelTrainer, trainer_class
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

#: The trust rule of both presets (the evidence: ``python -m benchmarks.expansion report``,
#: ``research/expansion_trust.md``). SAC-SVG's literal expansion is ``expansion_trust=None``.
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

#: Presets sized for a CPU: learn() does not warn about their projected cost.
CPU_SIZED_PRESETS = frozenset({"cpu"})


def preset_settings(presets: Mapping[str, Mapping[str, Any]], preset: str, model_trainer: Any = None) -> dict[str, Any]:
    """
    The settings of ``preset`` (a deep copy), with the ``model_trainer_kwargs`` that the trainer class of
    ``model_trainer`` sets for that preset (its ``preset_kwargs``) merged in.

    :param presets: The algorithm's tables, by preset name.
    :param preset: The preset's name.
    :param model_trainer: The ``model_trainer`` argument (name, class or instance) the preset is resolved for.
    """
    if preset not in presets:
        raise ValueError(f"Unknown preset {preset!r}. Available: {sorted(presets)} (e.g. preset='cpu' on a CPU).")
    settings = copy.deepcopy(dict(presets[preset]))
    if isinstance(model_trainer, ModelTrainer):  # its own sizes stand; SACSVG refuses settings it would ignore
        return {key: value for key, value in settings.items() if key not in INSTANCE_SETTINGS}
    extra = trainer_class(model_trainer).preset_kwargs.get(preset, {}) if model_trainer is not None else {}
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


class PresetDefault:
    """The type of :data:`FROM_PRESET`: one instance, which pickles as itself and reads ``FROM_PRESET``."""

    def __repr__(self) -> str:
        return "FROM_PRESET"

    def __reduce__(self) -> str:
        return "FROM_PRESET"


#: The default of every constructor argument a preset sets: "not given, take the preset's".
FROM_PRESET: Final = PresetDefault()

#: The constructor arguments a preset sets: every table's keys, and the trainer's ``model_trainer_kwargs``.
PRESET_ARGUMENTS = (*PAPER, "model_trainer_kwargs")


@dataclass
class PresetArguments:
    """
    The constructor arguments a preset sets, resolved by :func:`apply_preset`: the caller's where given (dicts merged
    into the preset's), the preset's elsewhere (None for a setting a ``ModelTrainer`` instance keeps for itself).

    :param given: The arguments the caller passed itself, as passed: the only ones a warning may name.
    """

    learning_rate: Any
    batch_size: Any
    ent_coef: Any
    policy_kwargs: Any
    model_batch_size: Any
    model_gradient_steps: Any
    value_expansion_starts: Any
    dynamics_kwargs: Any
    reward_net_arch: Any
    termination_net_arch: Any
    expansion_trust: Any
    model_trainer_kwargs: Any
    given: dict[str, Any] = field(default_factory=dict)


def apply_preset(
    presets: Mapping[str, Mapping[str, Any]], preset: str, model_trainer: Any, **arguments: Any
) -> PresetArguments:
    """
    Fill every argument left at :data:`FROM_PRESET` from the preset ``preset`` for ``model_trainer``; an argument
    given wins, and a dict given is merged into the preset's key by key (:func:`merge_explicit`).

    :param presets: The algorithm's tables, by preset name.
    :param preset: The preset's name (an unknown one is a one-line ``ValueError``).
    :param model_trainer: The trainer in use (name, class or instance).
    :param arguments: Every argument of :data:`PRESET_ARGUMENTS`, as the constructor received it.
    """
    given = {key: value for key, value in arguments.items() if value is not FROM_PRESET}
    settings = {key: None for key in PRESET_ARGUMENTS} | preset_settings(presets, preset, model_trainer)
    return PresetArguments(**merge_explicit({key: settings[key] for key in arguments}, given), given=given)


def resolved_arguments(cls: type, **given: Any) -> dict[str, Any]:
    """
    Every constructor argument ``cls(**given)`` runs with: the given ones, the preset's for those left at
    :data:`FROM_PRESET` (where ``cls`` has presets), the class's ``default_model_trainer`` for ``model_trainer=None``
    and the signature's defaults for the rest (``**kwargs`` under ``"kwargs"``). Builds nothing.
    """
    signature = inspect.signature(cls.__init__)
    bound = signature.bind_partial(None, **given)
    bound.apply_defaults()
    arguments = {key: value for key, value in bound.arguments.items() if key != next(iter(signature.parameters))}
    if arguments.get("model_trainer", "") is None and hasattr(cls, "default_model_trainer"):
        arguments["model_trainer"] = cls.default_model_trainer
    if hasattr(cls, "presets") and "preset" in arguments:
        own = {key: arguments[key] for key in PRESET_ARGUMENTS if key in arguments}
        resolved = apply_preset(cls.presets, arguments["preset"], arguments.get("model_trainer"), **own)
        arguments.update({key: getattr(resolved, key) for key in own})
    return arguments
