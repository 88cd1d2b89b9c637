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
from typing import Any

import numpy as np
import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import is_integer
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


def as_float_tensor(name: str, value: Any, device: th.device) -> th.Tensor:
    """``value`` (a tensor, or a numpy array or nested list) as a float tensor on ``device``; refused in one line otherwise."""
    if isinstance(value, th.Tensor):
        return value.to(device)
    try:
        return th.as_tensor(np.asarray(value, dtype=np.float32), device=device)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a tensor or an array of numbers, got {type(value).__name__}.") from None


def check_rollout_inputs(
    observations: th.Tensor, actions: th.Tensor, dynamics: DynamicsModel, normalizer: RunningNormalizer, start: str
) -> None:
    """
    Refuse, in one line naming what was expected, start observations or actions whose shapes do not fit a rollout of
    ``dynamics`` (its observation width is the normaliser's; its action width its ``action_dim``, where it has one).

    :param observations: ``(batch, obs_dim)``.
    :param actions: ``(k, batch, action_dim)``, time first.
    :param start: How the caller names the start observations (e.g. ``"windows.observations[0]"``).
    """
    obs_dim, action_dim = int(normalizer.mean.shape[-1]), getattr(dynamics, "action_dim", actions.shape[-1])
    if observations.dim() != 2 or observations.shape[1] != obs_dim:
        raise ValueError(f"{start} must be (batch, obs_dim={obs_dim}), got shape {tuple(observations.shape)}.")
    expected = (observations.shape[0], action_dim)
    if actions.dim() != 3 or tuple(actions.shape[1:]) != expected:
        one_step = " (one step of a (batch, action_dim) tensor is actions[None])" if actions.dim() == 2 else ""
        raise ValueError(
            f"actions must be (k, batch={expected[0]}, action_dim={action_dim}), time first, got shape "
            f"{tuple(actions.shape)}{one_step}."
        )


def check_variables(variables: Sequence[int] | None, obs_dim: int) -> None:
    """Refuse an empty selection of state variables, or one naming a variable the model does not have."""
    if variables is None:
        return
    chosen = list(variables)
    if not chosen or not all(is_integer(index) and 0 <= index < obs_dim for index in chosen):
        raise ValueError(
            f"variables must be a non-empty list of state-variable indices in [0, {obs_dim}) (or None: all), got {chosen}."
        )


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
    :param windows: Windows as read from the buffer, observations in raw units (tensors, or numpy arrays); shapes that
        do not fit the model are refused in one line.
    :param normalizer: The statistics the model was trained with.
    :param variables: State variables to average over (indices); all by default.
    :param chunk_size: Windows rolled at once (bounds memory, does not change the result).
    """
    device = normalizer.mean.device
    all_observations = as_float_tensor("windows.observations", windows.observations, device)
    all_actions = as_float_tensor("windows.actions", windows.actions, device)
    if all_observations.dim() != 3:
        raise ValueError(f"windows.observations must be (T + 1, batch, obs_dim), got shape {tuple(all_observations.shape)}.")
    check_rollout_inputs(all_observations[0], all_actions, dynamics, normalizer, "windows.observations[0]")
    horizon, n_windows = int(all_actions.shape[0]), int(all_actions.shape[1])
    if n_windows == 0:
        raise ValueError("No windows to score the model on.")
    if horizon == 0 or all_observations.shape[0] != horizon + 1:
        raise ValueError(
            f"windows must hold T >= 1 transitions, observations (T + 1, ...) and actions (T, ...): got "
            f"{all_observations.shape[0]} observations and {horizon} actions per window."
        )
    check_variables(variables, int(all_observations.shape[-1]))
    index = slice(None) if variables is None else th.as_tensor(list(variables), dtype=th.long)
    squared_sums = th.zeros(2, horizon, dtype=th.float64, device=device)
    for lo in range(0, n_windows, chunk_size):
        observations = all_observations[:, lo : lo + chunk_size]
        actions = all_actions[:, lo : lo + chunk_size]
        targets = normalizer.normalize(observations[1:])
        predicted = dynamics.rollout(normalizer.normalize(observations[0]), horizon, actions=actions).states[1:]
        normalized_error = (predicted - targets)[..., index]
        raw_error = (normalizer.denormalize(predicted) - observations[1:])[..., index]
        for row, error in enumerate((normalized_error, raw_error)):
            squared_sums[row] += (error.double() ** 2).flatten(1).sum(dim=1)
    n_values = n_windows * (all_observations.shape[-1] if variables is None else len(list(variables)))
    errors = (squared_sums / n_values).cpu().numpy()
    return PredictionError(normalized=errors[0], raw=errors[1], n_windows=n_windows)


def evenly_spaced(n_items: int, at_most: int) -> np.ndarray:
    """Indices of at most ``at_most`` items spread evenly over ``n_items`` (all of them when fewer)."""
    if n_items <= at_most:
        return np.arange(n_items)
    return np.unique(np.linspace(0, n_items - 1, at_most).round().astype(int))
