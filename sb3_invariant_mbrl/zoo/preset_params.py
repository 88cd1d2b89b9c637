"""
``-params preset:cpu`` in rl-zoo3: the preset replaces the yml entry's sizes.

rl-zoo3 passes every hyperparameter to the constructor, where explicit arguments win over the preset; the
yml entries of the MuJoCo envs spell out the paper's sizes, so a bare pass-through would leave ``preset``
without effect. :func:`install` wraps ``ExperimentManager.read_hyperparameters``: for our algorithms, when
the command line's ``--hyperparams`` name a preset, the yml's values of the keys that preset sets are
dropped (for dict settings such as ``dynamics_kwargs``, only the preset's inner keys). Everything else in
the entry (run length, entropy schedule, env kwargs, callbacks, the invariance weight, the trust rule) stays, and every
other ``--hyperparams`` key still wins. What rl-zoo3 prints as the run's hyperparameters and saves as
``config.yml`` are the resolved values (the preset's, then the yml's and the command line's over them), as
the constructor will resolve them; the constructor itself gets the preset's name and the remaining keys.
"""

import contextlib
import functools
import io
from collections import OrderedDict
from pprint import pprint
from typing import Any

from sb3_invariant_mbrl.algorithms.presets import merge_explicit, preset_settings, strip_preset_settings

#: Preset settings that are choices rather than sizes: a yml entry's value of them stays under ``-params preset:...``.
PRESET_CHOICES = ("expansion_trust",)

#: The line with which rl-zoo3's ``read_hyperparameters`` prints the hyperparameters it read.
ZOO_HYPERPARAMETERS_HEADING = "Default hyperparameters for environment"


def preset_hyperparams(algorithm_class: type, hyperparams: dict[str, Any], command_line: dict[str, Any]) -> dict[str, Any]:
    """
    ``hyperparams`` (yml entry updated by the command line) without the yml's values of the keys that the
    command line's ``preset`` sets; unchanged when the command line names no preset.

    :param algorithm_class: The algorithm (its ``presets`` tables and ``default_model_trainer`` are read).
    :param hyperparams: The hyperparameters as rl-zoo3 read them.
    :param command_line: The ``--hyperparams`` given on the command line.
    """
    if "preset" not in command_line:
        return hyperparams
    owned = {key: value for key, value in _preset_owned(algorithm_class, hyperparams).items() if key not in PRESET_CHOICES}
    from_yml = {key: _evaluated(key, value) for key, value in hyperparams.items() if key not in command_line}
    kept = strip_preset_settings(from_yml, owned)
    return {key: kept.get(key, value) for key, value in hyperparams.items() if key in command_line or key in kept}


def resolved_hyperparams(algorithm_class: type, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    The values the constructor will use for ``hyperparams`` (the output of :func:`preset_hyperparams`): its
    preset's settings with the given keys over them (dicts merged key by key, as the constructor merges).
    """
    if "preset" not in hyperparams:
        return dict(hyperparams)
    given = {key: _evaluated(key, value) for key, value in hyperparams.items()}
    return merge_explicit(_preset_owned(algorithm_class, hyperparams), given)


def _preset_owned(algorithm_class: type, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """The settings the preset named in ``hyperparams`` fills in, for the trainer in use."""
    model_trainer = hyperparams.get("model_trainer") or algorithm_class.default_model_trainer
    return preset_settings(algorithm_class.presets, hyperparams["preset"], model_trainer)


def _evaluated(key: str, value: Any) -> Any:
    """rl-zoo3 keeps ``policy_kwargs`` as a string until it evaluates it (in its own namespace): do the same."""
    if key == "policy_kwargs" and isinstance(value, str):
        from rl_zoo3 import exp_manager

        return eval(value, vars(exp_manager))
    return value


def install() -> None:
    """Wrap ``ExperimentManager.read_hyperparameters`` (idempotent) so that a command-line preset takes effect."""
    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_invariant_mbrl.zoo import ALGORITHMS, algorithm_class

    original = ExperimentManager.read_hyperparameters
    if getattr(original, "_applies_presets", False):
        return

    @functools.wraps(original)
    def read_hyperparameters(self: ExperimentManager) -> tuple[dict[str, Any], dict[str, Any]]:
        if self.algo not in ALGORITHMS or "preset" not in (self.custom_hyperparams or {}):
            return original(self)
        with contextlib.redirect_stdout(io.StringIO()) as printed:  # it prints the yml's values, not the run's
            hyperparams, _ = original(self)
        algorithm = algorithm_class(self.algo)
        hyperparams = preset_hyperparams(algorithm, hyperparams, self.custom_hyperparams)
        resolved = resolved_hyperparams(algorithm, hyperparams)
        saved = OrderedDict((key, resolved[key]) for key in sorted(resolved))
        print(printed.getvalue().split(ZOO_HYPERPARAMETERS_HEADING)[0], end="")
        print(f"Hyperparameters of the run (preset {hyperparams['preset']!r} resolved, as saved in config.yml):")
        pprint(saved)
        return hyperparams, saved

    read_hyperparameters._applies_presets = True  # type: ignore[attr-defined]
    ExperimentManager.read_hyperparameters = read_hyperparameters  # type: ignore[method-assign]
