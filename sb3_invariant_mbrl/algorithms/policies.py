"""The input layer that gives SB3's actor and critics normalized observations."""

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_invariant_mbrl.world_model.normalizer import ObservationStatistics


class NormalizedFlattenExtractor(BaseFeaturesExtractor):
    """
    Flattens a vector observation and normalizes it with the algorithm's running statistics.

    The statistics live in an :class:`ObservationStatistics` child, a copy the algorithm refreshes before
    every training call, so they are part of the policy's ``state_dict``: acting, training and a saved-then-
    loaded policy all see the same normalization.
    """

    def __init__(self, observation_space: spaces.Box) -> None:
        dim = int(spaces.flatdim(observation_space))
        super().__init__(observation_space, features_dim=dim)
        self.flatten = nn.Flatten()
        self.statistics = ObservationStatistics(dim)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.statistics(self.flatten(observations))
