"""
RL Baselines3 Zoo integration: ``sac_svg``, ``invariant_sac_svg``, ``tqc_svg`` and ``invariant_tqc_svg`` as rl-zoo3 algorithms.

rl-zoo3 has no plugin mechanism; its documented way to add an algorithm is to put it into the shared
dictionaries before its own ``train()`` / ``enjoy()`` parse their arguments. :func:`register` does that:

- ``rl_zoo3.utils.ALGOS`` (read by ``train.py``, ``enjoy.py`` and ``exp_manager.py``, all the same dict),
- ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` (``-optimize``) and ``HYPERPARAMS_CONVERTER``
  (``--trial-id``, loading a trial of a stored study).

It also lets ``--hyperparams preset:cpu`` replace the yml entry's sizes (see :mod:`sb3_invariant_mbrl.zoo.preset_params`).

``enjoy.py``'s hard-coded list of off-policy algorithms (which get ``buffer_size=1``) is a local variable
that cannot be extended; ``python -m sb3_invariant_mbrl.zoo enjoy`` passes ``buffer_size=1`` itself
(see :mod:`sb3_invariant_mbrl.zoo.__main__`).
"""

import importlib
import warnings
from pathlib import Path

from stable_baselines3.common.base_class import BaseAlgorithm

#: rl-zoo3 algorithm name -> ``"module:Class"`` of this package.
ALGORITHMS: dict[str, str] = {
    "sac_svg": "sb3_invariant_mbrl.algorithms.sac_svg:SACSVG",
    "invariant_sac_svg": "sb3_invariant_mbrl.algorithms.invariant_sac_svg:InvariantSACSVG",
    "tqc_svg": "sb3_invariant_mbrl.algorithms.tqc_svg:TQCSVG",
    "invariant_tqc_svg": "sb3_invariant_mbrl.algorithms.tqc_svg:InvariantTQCSVG",
}

_PACKAGE_HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams"
_REPO_HYPERPARAMS = Path(__file__).resolve().parents[2] / "zoo_hyperparams"


def hyperparams_dirs() -> list[Path]:
    """Where the default yml files are looked up, in order: shipped with the package, then the repository's."""
    return [_PACKAGE_HYPERPARAMS, _REPO_HYPERPARAMS]


def default_conf_file(algo: str) -> Path:
    """The ``zoo_hyperparams/<algo>.yml`` used when ``--conf-file`` is not given."""
    for folder in hyperparams_dirs():
        path = folder / f"{algo}.yml"
        if path.is_file():
            return path
    searched = ", ".join(str(folder) for folder in hyperparams_dirs())
    raise FileNotFoundError(f"No hyperparameter file {algo}.yml in {searched}; pass --conf-file.")


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """Import the class registered as ``name`` (a key of :data:`ALGORITHMS`, e.g. ``"tqc_svg"``)."""
    module_name, class_name = ALGORITHMS[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def register() -> list[str]:
    """
    Add this package's algorithms to rl-zoo3's tables (idempotent) and return the names registered.

    An algorithm whose module cannot be imported is skipped with a warning, so that the others stay usable.
    """
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_invariant_mbrl.zoo import preset_params
    from sb3_invariant_mbrl.zoo.hyperparams_opt import CONVERTERS, SAMPLERS

    preset_params.install()

    registered = []
    for name in ALGORITHMS:
        try:
            cls = algorithm_class(name)
        except ImportError as error:
            warnings.warn(f"rl-zoo3 algorithm {name!r} is not available: {error}", stacklevel=2)
            continue
        utils.ALGOS[name] = cls
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = SAMPLERS[name]
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = CONVERTERS[name]
        registered.append(name)
    return registered


__all__ = ["ALGORITHMS", "algorithm_class", "default_conf_file", "hyperparams_dirs", "register"]
