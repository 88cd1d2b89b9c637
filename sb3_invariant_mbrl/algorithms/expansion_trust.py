"""
How far the actor's value expansion trusts the world model: one strategy per rule, by name (``expansion_trust=``).

A rule sees every candidate objective ``J_h`` of one imagined rollout (:class:`CandidateObjectives`, computed by
:func:`~sb3_invariant_mbrl.algorithms.value_expansion.candidate_objectives`) and returns per-sample weights over
``h = 1 .. H`` that sum to 1; the actor's loss is ``-mean_b sum_h w_{b,h} J_{b,h} / h``. Weights are taken without
gradients. ``J_1`` is SAC's actor objective (the critic alone), ``J_H`` SAC-SVG's (``H - 1`` model steps).

- ``"disagreement"`` (STEVE's, Buckman et al. 2018): ``w_h`` proportional to ``1 / (Var_h + eps)``, ``Var_h`` the
  variance of ``J_h`` across the critic ensemble (SAC: its Q-networks; TQC: each critic's mean quantile) and, with
  ``include_models=True``, across the trainer's dynamics models too (the invariant trainer's ``f`` and ``h``).
- ``"in_range"`` (M2AC-like, Pan et al. 2020): all weight on ``h_b = 1 + `` the number of consecutive predicted
  states, from the first, whose normalised coordinates are all within ``bound`` (5 running std by default).
- ``"error"`` (MVE-like, Feinberg et al. 2018): one horizon for every sample, ``1 +`` the number of consecutive
  ``k``-step open-loop errors of the rollout model on the newest transitions within ``tolerance``, measured again
  every ``refresh_every`` env steps.

See ``docs/expansion_trust.md``.
"""

import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import OptionCheck, boolean, check_options, integer_at_least, number_above, options_dict

if TYPE_CHECKING:
    from sb3_invariant_mbrl.learned_world_model import WorldModel

#: Normalised coordinates beyond this many running std count as out of range (``expansion_out_of_range``; the
#: ``"in_range"`` rule's default). Real data is rarely beyond 5 std of its own running statistics.
DEFAULT_OUT_OF_RANGE_BOUND = 5.0

#: ``recent_windows(rows, length, at_most)``: at most ``at_most`` windows of ``length`` real transitions (raw
#: observations) lying wholly in the newest ``rows`` rows of the replay buffer, spread evenly; None where none fits.
RecentWindows = Callable[[int, int, int], TransitionWindows | None]


@dataclass
class CandidateObjectives:
    """
    Every candidate objective of one imagined rollout of ``H`` actions, for ``batch`` start states.

    :param objectives: ``J_{b,h}`` with the actor's own value (SAC: min of the Q's), ``(batch, H)``.
    :param member_objectives: ``J_{b,h}`` with each critic ensemble member's value instead, ``(batch, H, k)``.
    :param model_terms: The reward terms of ``J_{b,h}``, ``sum_{t<h-1} gamma^t c_t r_t``, ``(batch, H)``.
    :param critic_terms: The critic's term of ``J_{b,h}``, ``gamma^{h-1} c_{h-1} Q(x_{h-1}, u_{h-1})``, ``(batch, H)``.
    :param states: The imagined states in the model's normalised space, ``(H, batch, obs_dim)`` (``states[0]`` real).
    """

    objectives: th.Tensor
    member_objectives: th.Tensor
    model_terms: th.Tensor
    critic_terms: th.Tensor
    states: th.Tensor


class ExpansionTrust(ABC):
    """A rule that weighs the candidate objectives ``J_1 .. J_H`` of each sample (see the module docstring)."""

    #: The rule's name in ``expansion_trust=``.
    name: ClassVar[str]
    #: The bound of the ``expansion_out_of_range`` diagnostic, in running std.
    out_of_range_bound: float = DEFAULT_OUT_OF_RANGE_BOUND
    #: Whether :attr:`CandidateObjectives.member_objectives` should also hold every other dynamics model's rollout.
    uses_model_ensemble: bool = False
    #: The check of each option of the rule (``expansion_trust_kwargs``; :func:`make_expansion_trust` runs them).
    option_checks: ClassVar[dict[str, OptionCheck]] = {}

    @abstractmethod
    def weights(self, candidates: CandidateObjectives) -> th.Tensor:
        """Per-sample weights over ``h``, ``(batch, H)``, each row summing to 1 (called without gradients)."""

    def check_ensemble(self, n_critics: int, n_models: int) -> None:
        """Refuse, in one line, an algorithm whose ``n_critics`` critics and ``n_models`` dynamics models cannot serve."""
        return None

    def refresh(self, num_timesteps: int, horizon: int, world_model: "WorldModel", recent_windows: RecentWindows) -> None:
        """
        Called at the start of every ``train()`` with value expansion on, before any weights: a rule that measures
        the model (``"error"``) does it here; the others keep no state.

        :param num_timesteps: The algorithm's env steps so far.
        :param horizon: ``H``, the expansion's number of actions.
        :param world_model: The world model the expansion rolls through.
        :param recent_windows: Windows of the newest real transitions (see :data:`RecentWindows`).
        """
        return None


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


class InRangeTrust(ExpansionTrust):
    """
    Truncation where the model leaves its data (M2AC-like): per sample, all weight on ``h_b = 1 + n_b``, ``n_b`` the
    number of consecutive predicted states ``x_1, x_2, ..`` whose normalised coordinates are all within ``bound``
    (a NaN state is out of range). ``x_0`` is real, so ``h_b >= 1``: SAC's objective where the first prediction leaves.

    :param bound: In running std of the observations (the normaliser's std, clipped by ``obs_std_bounds``).
    """

    name = "in_range"
    option_checks = {"bound": number_above(0.0, meaning="running std")}

    def __init__(self, bound: float = DEFAULT_OUT_OF_RANGE_BOUND) -> None:
        self.out_of_range_bound = float(bound)

    def weights(self, candidates: CandidateObjectives) -> th.Tensor:
        states = candidates.states
        in_range = (states[1:].abs() <= self.out_of_range_bound).all(dim=-1)  # (H - 1, batch)
        consecutive = th.cumprod(in_range.to(states.dtype), dim=0).sum(dim=0).long()  # (batch,)
        return th.nn.functional.one_hot(consecutive, num_classes=states.shape[0]).to(states.dtype)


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


#: The rules by name.
EXPANSION_TRUST: dict[str, type[ExpansionTrust]] = {
    rule.name: rule for rule in (DisagreementTrust, InRangeTrust, ModelErrorTrust)
}


def make_expansion_trust(rule: Any, kwargs: dict[str, Any] | None = None) -> ExpansionTrust | None:
    """
    The rule ``expansion_trust=rule`` names with its options ``kwargs``; None for ``rule=None`` (no trust rule). The
    one check of the trust rules' options, called when the algorithm is constructed: bad input (an unknown rule or
    option, a value of the wrong kind or range, :attr:`ExpansionTrust.option_checks`) is one ``ValueError`` line
    naming what is valid.
    """
    kwargs = options_dict("expansion_trust_kwargs", kwargs)
    if rule is None:
        if kwargs:
            raise ValueError(f"expansion_trust_kwargs {sorted(kwargs)} need an expansion_trust rule: one of {valid_rules()}.")
        return None
    if not isinstance(rule, str) or rule not in EXPANSION_TRUST:
        raise ValueError(f"Unknown expansion_trust {rule!r}: use one of {valid_rules()}.")
    cls = EXPANSION_TRUST[rule]
    check_options(cls.option_checks, kwargs, repr(rule), prefix="expansion_trust_kwargs ")
    return cls(**kwargs)


def valid_rules() -> str:
    """The valid values of ``expansion_trust``, for messages."""
    return ", ".join(["None", *(repr(name) for name in EXPANSION_TRUST)])
