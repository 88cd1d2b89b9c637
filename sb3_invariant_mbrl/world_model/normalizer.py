"""Running observation statistics, kept as registered buffers so SB3's ``weights_only`` load restores them."""

from typing import Any

import numpy as np
import torch as th
from torch import nn

#: The buffers whose reads bring the statistics up to date first.
_STATISTICS = frozenset({"count", "sum", "sum_sq", "mean", "std"})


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
        # the running sums are accumulated on the host (with the same float64 torch operations as on a CPU device)
        # and pushed to the buffers, hence the device, only when the statistics are read: a per-step update
        # costs no device transfer or synchronization
        self._host_sums = tuple(buffer.detach().clone() for buffer in (self.count, self.sum, self.sum_sq))
        self._pending = False

    def __getattr__(self, name: str) -> Any:
        if name in _STATISTICS and self.__dict__.get("_pending"):
            self.flush()  # a read of a statistic sees every update so far
        return super().__getattr__(name)

    @th.no_grad()
    def update(self, batch: np.ndarray | th.Tensor) -> None:
        """Add a batch of observations, shape ``(n, dim)``, to the statistics (on the host; see :meth:`flush`)."""
        count, total, total_sq = self._host_sums
        values = th.as_tensor(batch, device="cpu").reshape(-1, total.shape[0]).to(th.float64)
        self._host_sums = (count + values.shape[0], total + values.sum(dim=0), total_sq + (values**2).sum(dim=0))
        self._pending = True

    @th.no_grad()
    def flush(self) -> None:
        """Bring the buffers (sums, ``mean`` and ``std``) up to date with every :meth:`update` so far."""
        if not self._pending:
            return
        self._pending = False
        count, total, total_sq = self._host_sums
        mean = total / count  # on the host: float64 IEEE operations, the same numbers on any device
        var = (total_sq / count - mean**2).clamp(min=0.0)
        values = (count, total, total_sq, mean, var.sqrt().clamp(self.min_std, self.max_std))
        for name, value in zip(("count", "sum", "sum_sq", "mean", "std"), values):
            buffer = self._buffers[name]
            if buffer.device.type == "cuda":  # from pinned memory, without blocking the host on the device's queue
                buffer.copy_(value.to(buffer.dtype).pin_memory(), non_blocking=True)
            else:
                buffer.copy_(value.to(buffer.dtype))

    def _save_to_state_dict(self, destination: dict, prefix: str, keep_vars: bool) -> None:
        self.flush()
        super()._save_to_state_dict(destination, prefix, keep_vars)

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args: Any, **kwargs: Any) -> None:
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._host_sums = tuple(buffer.detach().cpu().clone() for buffer in (self.count, self.sum, self.sum_sq))
        self._pending = False

    def normalize(self, observations: th.Tensor) -> th.Tensor:
        """``(x - mean) / std`` in the statistics' dtype (float32), whatever the observations' dtype (MuJoCo's is float64)."""
        self.flush()
        return (observations.to(self.mean.dtype) - self.mean) / self.std

    def denormalize(self, normalized: th.Tensor) -> th.Tensor:
        self.flush()
        return normalized * self.std + self.mean

    def copy_statistics_to(self, other: "ObservationStatistics") -> None:
        """Write the current mean and std into another holder of statistics (an input layer); device to device, no sync."""
        self.flush()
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
