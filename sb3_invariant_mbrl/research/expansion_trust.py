"""
The value expansion's research trust rules (``expansion_trust=``), registered into
:data:`~sb3_invariant_mbrl.algorithms.expansion_trust.EXPANSION_TRUST` on import. Neither beat ``"in_range"`` in the
measurements (``research/``).

- ``"disagreement"`` (STEVE's, Buckman et al. 2018): ``w_h`` proportional to ``1 / (Var_h + eps)``, ``Var_h`` the
  variance of ``J_h`` across the critic ensemble (SAC: its Q-networks; TQC: each critic's mean quantile) and, with
  ``include_models=True``, across the trainer's dynamics models too (the invariant trainer's ``f`` and ``h``).
- ``"error"`` (MVE-like, Feinberg et al. 2018): one horizon for every sample, ``1 +`` the number of consecutive
  ``k``-step open-loop errors of the rollout model on the newest transitions within ``tolerance``, measured again
  every ``refresh_every`` env steps.
"""

import warnings
from typing import TYPE_CHECKING

import numpy as np
import torch as th

from sb3_invariant_mbrl.algorithms.expansion_trust import (
    EXPANSION_TRUST,
    CandidateObjectives,
    ExpansionTrust,
    RecentWindows,
)
from sb3_invariant_mbrl.option_checks import boolean, integer_at_least, number_above

if TYPE_CHECKING:
    from sb3_invariant_mbrl.learned_world_model import WorldModel


class DisagreementTrust(ExpansionTrust):
    """
    STEVE's inverse-variance weights: ``w_{b,h}`` proportional to ``1 / (Var_k J^k_{b,h} + eps)``, the (unbiased)
    variance of ``J_h`` across the ensemble's members ``k``.

    By default the ensemble is the critic's alone: the reward terms of ``J_h`` are then shared by every member, so
    ``Var_h = gamma^{2(h-1)} c_{h-1}^2 Var_k Q^k(x_{h-1}, u_{h-1})``: how much the critics disagree on the predicted
    state. With ``include_models=True`` every other dynamics model of the trainer (the invariant trainer's ``h``
    beside the rolled ``f``) is also rolled, open-loop under the same actions and without gradients, and each
    (model, critic) pair is a member: the model's disagreement enters through the states, rewards and continuations.
    With one dynamics model (the MLE trainer) that is the critic ensemble alone.

    :param eps: Added to each variance (reward units squared), so that members that agree exactly stay finite.
    :param include_models: Also across the trainer's dynamics models (one more model rollout per step, no backward).
    """

    name = "disagreement"
    option_checks = {"eps": number_above(0.0), "include_models": boolean}

    def __init__(self, eps: float = 1e-6, include_models: bool = False) -> None:
        self.eps = float(eps)
        self.uses_model_ensemble = include_models

    def check_ensemble(self, n_critics: int, n_models: int) -> None:
        if n_critics * (n_models if self.uses_model_ensemble else 1) < 2:
            raise ValueError(
                f'expansion_trust="disagreement" needs an ensemble of at least 2 members, here {n_critics} critic(s)'
                + (f" and {n_models} dynamics model(s)" if self.uses_model_ensemble else "")
                + ": use policy_kwargs n_critics >= 2 or another rule."
            )
        if self.uses_model_ensemble and n_models < 2:
            warnings.warn(
                f"expansion_trust_kwargs include_models=True has no effect: the trainer fits {n_models} dynamics model "
                "(the invariant trainers fit 2); leave it out.",
                UserWarning,
                stacklevel=3,
            )

    def weights(self, candidates: CandidateObjectives) -> th.Tensor:
        members = candidates.member_objectives
        if members.shape[-1] < 2:
            raise ValueError('expansion_trust="disagreement" needs a critic ensemble of at least 2 members.')
        precision = 1.0 / (members.var(dim=-1) + self.eps)
        return precision / precision.sum(dim=1, keepdim=True)


class ModelErrorTrust(ExpansionTrust):
    """
    One horizon for every sample from the model's measured error (MVE's idea, Feinberg et al. 2018): every
    ``refresh_every`` env steps, the rollout model's open-loop ``k``-step errors (mean squared error over the
    normalised coordinates, :meth:`WorldModel.prediction_error`) on at most ``max_windows`` windows of ``H - 1``
    transitions among the newest ``newest`` rows; all weight on ``h = 1 + `` the number of consecutive ``k``
    (from 1) whose error is within ``tolerance``. These transitions are the newest, not held out: the model has
    been fit on some of them a few times. Until a first measurement (and where no window fits) ``h = 1``, the
    critic alone; the measurement is not saved, so a loaded model measures again at its first ``train()``.

    :param tolerance: Largest trusted ``k``-step error, in squared running std (0.1: an RMSE of 0.32 std).
    :param refresh_every: Env steps between measurements.
    :param newest: How many of the newest buffer rows (per env) the windows are taken from.
    :param max_windows: At most this many windows, spread evenly over those rows.
    """

    name = "error"
    option_checks = {
        "tolerance": number_above(0.0, inclusive=True, meaning="squared running std"),
        "refresh_every": integer_at_least(1),
        "newest": integer_at_least(1),
        "max_windows": integer_at_least(1),
    }

    def __init__(self, tolerance: float = 0.1, refresh_every: int = 1000, newest: int = 1000, max_windows: int = 256):
        self.tolerance, self.refresh_every, self.newest, self.max_windows = (
            float(tolerance),
            refresh_every,
            newest,
            max_windows,
        )
        #: ``h``, the trusted horizon of the last measurement; 1 before any.
        self.trusted_horizon = 1
        #: The last measurement's ``k``-step errors, ``k = 1 .. H - 1`` (None before any or where no window fit).
        self.errors: np.ndarray | None = None
        self._measured_at: int | None = None

    def refresh(self, num_timesteps: int, horizon: int, world_model: "WorldModel", recent_windows: RecentWindows) -> None:
        if self._measured_at is not None and num_timesteps - self._measured_at < self.refresh_every:
            return
        self._measured_at = num_timesteps
        windows = recent_windows(self.newest, horizon - 1, self.max_windows) if horizon > 1 else None
        self.errors = None if windows is None else world_model.prediction_error(windows).normalized
        trusted_steps = 0 if self.errors is None else int(np.cumprod(self.errors <= self.tolerance).sum())
        self.trusted_horizon = 1 + trusted_steps

    def weights(self, candidates: CandidateObjectives) -> th.Tensor:
        weights = th.zeros_like(candidates.objectives)
        weights[:, min(self.trusted_horizon, weights.shape[1]) - 1] = 1.0
        return weights


for _rule in (DisagreementTrust, ModelErrorTrust):
    EXPANSION_TRUST.register_research(_rule.name, _rule)
