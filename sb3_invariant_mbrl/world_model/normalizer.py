"""Running observation statistics, kept as registered buffers so SB3's ``weights_only`` load restores them."""

import numpy as np
import torch as th
from torch import nn


class RunningNormalizer(nn.Module):
    """
    Running mean and standard deviation of observations, with the standard deviation clipped to
    ``[min_std, max_std]`` (the SAC-SVG reference uses ``[0.1, 10]``) so that constant dimensions, such as
    the always-zero entries of Humanoid-v4's observation, do not blow up.

    ``normalize`` and ``denormalize`` are exact inverses (no clipping of the normalized value), which lets
    the actor consume model-predicted states through the same normalizing input layer as real ones.

    :param dim: Size of the observation vector.
    :param min_std: Floor on the standard deviation.
    :param max_std: Ceiling on the standard deviation.
    """

    count: th.Tensor
    mean: th.Tensor
    std: th.Tensor

    def __init__(self, dim: int, min_std: float = 0.1, max_std: float = 10.0) -> None:
        super().__init__()
        self.min_std = min_std
        self.max_std = max_std
        self.register_buffer("count", th.zeros((), dtype=th.float64))
        self.register_buffer("sum", th.zeros(dim, dtype=th.float64))
        self.register_buffer("sum_sq", th.zeros(dim, dtype=th.float64))
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    @th.no_grad()
    def update(self, batch: np.ndarray | th.Tensor) -> None:
        """Add a batch of observations, shape ``(n, dim)``, to the statistics."""
        values = th.as_tensor(batch, device=self.sum.device).reshape(-1, self.sum.shape[0]).to(th.float64)
        self.count += values.shape[0]
        self.sum += values.sum(dim=0)
        self.sum_sq += (values**2).sum(dim=0)
        mean = self.sum / self.count
        var = (self.sum_sq / self.count - mean**2).clamp(min=0.0)
        self.mean.copy_(mean.to(self.mean.dtype))
        self.std.copy_(var.sqrt().clamp(self.min_std, self.max_std).to(self.std.dtype))

    def normalize(self, observations: th.Tensor) -> th.Tensor:
        """``(x - mean) / std`` in the statistics' dtype (float32), whatever the observations' dtype (MuJoCo's is float64)."""
        return (observations.to(self.mean.dtype) - self.mean) / self.std

    def denormalize(self, normalized: th.Tensor) -> th.Tensor:
        return normalized * self.std + self.mean

    def copy_statistics_to(self, other: "ObservationStatistics") -> None:
        """Write the current mean and std into another holder of statistics (an input layer)."""
        other.mean.copy_(self.mean)
        other.std.copy_(self.std)


class ObservationStatistics(nn.Module):
    """A read-only copy of ``mean`` and ``std`` that a network normalizes its input with."""

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return (observations - self.mean) / self.std
