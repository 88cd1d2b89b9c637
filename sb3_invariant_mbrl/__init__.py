"""
sb3_invariant_mbrl: model-based RL with model-invariant world models, in the Stable-Baselines3 world.

The public names are imported on first use, so that the numpy-only parts (``sb3_invariant_mbrl.tabular``)
load without torch or SB3. Importing the package registers its Gymnasium env ids (:mod:`sb3_invariant_mbrl.envs`,
which imports only gymnasium).
"""

import importlib
from typing import TYPE_CHECKING, Any

import sb3_invariant_mbrl.envs  # noqa: F401  (registers the env ids)

if TYPE_CHECKING:  # what type checkers and IDEs see
    from sb3_invariant_mbrl.algorithms.entropy import TargetEntropySchedule
    from sb3_invariant_mbrl.algorithms.invariant_sac_svg import InvariantSACSVG
    from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG
    from sb3_invariant_mbrl.algorithms.tqc_svg import TQCSVG, InvariantTQCSVG
    from sb3_invariant_mbrl.callbacks import ModelTestErrorCallback
    from sb3_invariant_mbrl.learned_world_model import WorldModel
    from sb3_invariant_mbrl.trainers import InvariantModelTrainer, MLEModelTrainer, ModelTrainer, register_trainer

__version__ = "0.1.0"


_PUBLIC = {
    "SACSVG": "sb3_invariant_mbrl.algorithms.sac_svg",
    "InvariantSACSVG": "sb3_invariant_mbrl.algorithms.invariant_sac_svg",
    "TQCSVG": "sb3_invariant_mbrl.algorithms.tqc_svg",
    "InvariantTQCSVG": "sb3_invariant_mbrl.algorithms.tqc_svg",
    "TargetEntropySchedule": "sb3_invariant_mbrl.algorithms.entropy",
    "ModelTrainer": "sb3_invariant_mbrl.trainers",
    "MLEModelTrainer": "sb3_invariant_mbrl.trainers",
    "InvariantModelTrainer": "sb3_invariant_mbrl.trainers",
    "register_trainer": "sb3_invariant_mbrl.trainers",
    "ModelTestErrorCallback": "sb3_invariant_mbrl.callbacks",
    "WorldModel": "sb3_invariant_mbrl.learned_world_model",
}

__all__ = [*_PUBLIC, "__version__"]


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'sb3_invariant_mbrl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
