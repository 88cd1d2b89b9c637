"""World-model networks: torch modules only, no SB3 imports."""

from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel, RecurrentDynamics, Rollout, RolloutPolicy
from sb3_invariant_mbrl.world_model.heads import RewardModel, TerminationModel
from sb3_invariant_mbrl.world_model.normalizer import ObservationStatistics, RunningNormalizer

__all__ = [
    "ObservationStatistics",
    "DynamicsModel",
    "RecurrentDynamics",
    "RewardModel",
    "Rollout",
    "RolloutPolicy",
    "RunningNormalizer",
    "TerminationModel",
]
