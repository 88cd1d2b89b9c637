"""
Open-loop prediction error of a dynamics model: the one scoring function behind the test-error callback
and the offline evaluation.

From the real first state ``x_0`` of each window and its real actions, the model is rolled ``H`` steps
without ever seeing another real state; the ``k``-step error is the squared error of the ``k``-th predicted
state, averaged over windows and state variables. It is reported twice: on normalized states (the space the
model is trained in, so variables of every scale weigh alike) and in raw units (after denormalizing).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer


@dataclass(frozen=True)
class PredictionError:
    """
    ``k``-step open-loop errors for ``k = 1..H``.

    :param normalized: ``(H,)`` mean squared error on normalized states; entry ``k - 1`` is the ``k``-step error.
    :param raw: ``(H,)`` the same in the observation's own units.
    :param n_windows: Number of windows averaged over.
    """

    normalized: np.ndarray
    raw: np.ndarray
    n_windows: int

    @property
    def horizon(self) -> int:
        return len(self.normalized)


@th.no_grad()
def prediction_error(
    dynamics: DynamicsModel,
    windows: TransitionWindows,
    normalizer: RunningNormalizer,
    variables: Sequence[int] | None = None,
    chunk_size: int = 4096,
) -> PredictionError:
    """
    Score ``dynamics`` on ``windows`` of raw (unnormalized) observations, at every horizon up to their length.

    :param dynamics: The model; it works on states normalized by ``normalizer``.
    :param windows: Windows as read from the buffer, observations in raw units.
    :param normalizer: The statistics the model was trained with.
    :param variables: State variables to average over; all by default.
    :param chunk_size: Windows rolled at once (bounds memory, does not change the result).
    """
    horizon, n_windows = windows.length, windows.batch_size
    if n_windows == 0:
        raise ValueError("No windows to score the model on.")
    index = slice(None) if variables is None else th.as_tensor(list(variables), dtype=th.long)
    device = normalizer.mean.device
    squared_sums = th.zeros(2, horizon, dtype=th.float64, device=device)
    for lo in range(0, n_windows, chunk_size):
        observations = windows.observations[:, lo : lo + chunk_size].to(device)
        actions = windows.actions[:, lo : lo + chunk_size].to(device)
        targets = normalizer.normalize(observations[1:])
        predicted = dynamics.rollout(normalizer.normalize(observations[0]), horizon, actions=actions).states[1:]
        normalized_error = (predicted - targets)[..., index]
        raw_error = (normalizer.denormalize(predicted) - observations[1:])[..., index]
        for row, error in enumerate((normalized_error, raw_error)):
            squared_sums[row] += (error.double() ** 2).flatten(1).sum(dim=1)
    n_values = n_windows * (windows.observations.shape[-1] if variables is None else len(variables))
    errors = (squared_sums / n_values).cpu().numpy()
    return PredictionError(normalized=errors[0], raw=errors[1], n_windows=n_windows)


def evenly_spaced(n_items: int, at_most: int) -> np.ndarray:
    """Indices of at most ``at_most`` items spread evenly over ``n_items`` (all of them when fewer)."""
    if n_items <= at_most:
        return np.arange(n_items)
    return np.unique(np.linspace(0, n_items - 1, at_most).round().astype(int))
