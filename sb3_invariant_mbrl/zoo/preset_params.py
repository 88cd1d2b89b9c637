"""
``-params preset:cpu`` in rl-zoo3: the preset replaces the yml entry's sizes.

rl-zoo3 passes every hyperparameter to the constructor, where explicit arguments win over the preset; the
yml entries of the MuJoCo envs spell out the paper's sizes, so a bare pass-through would leave ``preset``
without effect. :func:`install` wraps ``ExperimentManager.read_hyperparameters``: for our algorithms, when
the command line's ``--hyperparams`` name a preset, the yml's values of the keys that preset sets are
dropped (for dict settings such as ``dynamics_kwargs``, only the preset's inner keys). Everything else in
the entry (run length, entropy schedule, env kwargs, callbacks, the invariance weight) stays, and every
other ``--hyperparams`` key still wins. The saved ``config.yml`` records the preset and the remaining keys.
"""

import functools
import inspect
from collections import OrderedDict
from typing import Any

from sb3_invariant_mbrl.algorithms.presets import preset_settings, strip_preset_settings


def preset_hyperparams(algorithm_class: type, hyperparams: dict[str, Any], command_line: dict[str, Any]) -> dict[str, Any]:
    """
    ``hyperparams`` (yml entry updated by the command line) without the yml's values of the keys that the
    command line's ``preset`` sets; unchanged when the command line names no preset.

    :param algorithm_class: The algorithm (its ``presets`` and ``trainer_presets`` tables are read).
    :param hyperparams: The hyperparameters as rl-zoo3 read them.
    :param command_line: The ``--hyperparams`` given on the command line.
    """
    if "preset" not in command_line:
        return hyperparams
    default_trainer = default_model_trainer(algorithm_class)
    owned = preset_settings(
        algorithm_class.presets,
        command_line["preset"],
        hyperparams.get("model_trainer", default_trainer),
        algorithm_class.trainer_presets,
    )
    from_yml = {key: _evaluated(key, value) for key, value in hyperparams.items() if key not in command_line}
    kept = strip_preset_settings(from_yml, owned)
    return {key: kept.get(key, value) for key, value in hyperparams.items() if key in command_line or key in kept}


def default_model_trainer(algorithm_class: type) -> Any:
    """The ``model_trainer`` default of the algorithm's constructor (``"invariant"`` for the invariant variants)."""
    return inspect.signature(algorithm_class.__init__).parameters["model_trainer"].default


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
        hyperparams, saved = original(self)
        if self.algo not in ALGORITHMS or not self.custom_hyperparams:
            return hyperparams, saved
        hyperparams = preset_hyperparams(algorithm_class(self.algo), hyperparams, self.custom_hyperparams)
        return hyperparams, OrderedDict((key, hyperparams[key]) for key in sorted(hyperparams))

    read_hyperparameters._applies_presets = True  # type: ignore[attr-defined]
    ExperimentManager.read_hyperparameters = read_hyperparameters  # type: ignore[method-assign]
