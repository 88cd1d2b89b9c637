"""sb3_invariant_mbrl: model-based RL with model-invariant world models, in the Stable-Baselines3 world."""

from sb3_invariant_mbrl.algorithms.entropy import TargetEntropySchedule
from sb3_invariant_mbrl.algorithms.invariant_sac_svg import InvariantSACSVG
from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG
from sb3_invariant_mbrl.trainers import InvariantModelTrainer, MLEModelTrainer, ModelTrainer, register_trainer

__version__ = "0.1.0"

__all__ = [
    "SACSVG",
    "InvariantModelTrainer",
    "InvariantSACSVG",
    "MLEModelTrainer", "ModelTrainer", "TargetEntropySchedule", "__version__", "register_trainer"]
