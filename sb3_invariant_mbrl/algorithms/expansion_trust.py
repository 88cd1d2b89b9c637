"""
How far the actor's value expansion trusts the world model: one strategy per rule, by name (``expansion_trust=``).

A rule sees every candidate objective ``J_h`` of one imagined rollout (:class:`CandidateObjectives`, computed by
:func:`~sb3_invariant_mbrl.algorithms.value_expansion.candidate_objectives`) and returns per-sample weights over
``h = 1 .. H`` that sum to 1; the actor's loss is ``-mean_b sum_h w_{b,h} J_{b,h} / h``. Weights are taken without
gradients. ``J_1`` is SAC's actor objective (the critic alone), ``J_H`` SAC-SVG's (``H - 1`` model steps).

- ``"in_range"`` (M2AC-like, Pan et al. 2020; both presets' default): all weight on ``h_b = 1 + `` the number of
  consecutive predicted states, from the first, whose normalised coordinates are all within ``bound`` (5 running std
  by default).
- ``None``: SAC-SVG's literal expansion, all weight on ``J_H``.

The research shelf's rules, ``"disagreement"`` (STEVE's) and ``"error"`` (MVE-like), are found by name too
(:mod:`sb3_invariant_mbrl.research.expansion_trust`). The evidence behind the default: ``docs/expansion_trust.md``.
"""

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import OptionCheck, check_options, number_above, options_dict
from sb3_invariant_mbrl.registry import Registry, moved_to_research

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


#: The rules by name: ``"in_range"``, the presets' default; the research shelf's (``"disagreement"``, ``"error"``) are
#: found by name too.
EXPANSION_TRUST: Registry[type[ExpansionTrust]] = Registry(
    "expansion_trust", {InRangeTrust.name: InRangeTrust}, research=("disagreement", "error")
)

#: The rules that moved to the research shelf, for old imports.
__getattr__ = moved_to_research(
    __name__, dict.fromkeys(("DisagreementTrust", "ModelErrorTrust"), "sb3_invariant_mbrl.research.expansion_trust")
)


def check_expansion_trust_options(rule: Any, kwargs: dict[str, Any] | None = None) -> type[ExpansionTrust] | None:
    """
    The one check of ``expansion_trust=rule`` and its options ``kwargs``, building nothing: bad input (an unknown rule
    or option, a value of the wrong kind or range, :attr:`ExpansionTrust.option_checks`) is one ``ValueError`` line
    naming what is valid.

    :return: The rule's class; None for ``rule=None`` (no trust rule).
    """
    kwargs = options_dict("expansion_trust_kwargs", kwargs)
    if rule is None:
        if kwargs:
            raise ValueError(f"expansion_trust_kwargs {sorted(kwargs)} need an expansion_trust rule: one of {valid_rules()}.")
        return None
    if not isinstance(rule, str) or rule not in EXPANSION_TRUST:
        raise ValueError(EXPANSION_TRUST.unknown(rule, " or None (SAC-SVG's literal expansion)"))
    cls = EXPANSION_TRUST[rule]
    check_options(cls.option_checks, kwargs, repr(rule), prefix="expansion_trust_kwargs ")
    return cls


def make_expansion_trust(rule: Any, kwargs: dict[str, Any] | None = None) -> ExpansionTrust | None:
    """The rule ``expansion_trust=rule`` names with its options ``kwargs``, checked first; None for ``rule=None``."""
    cls = check_expansion_trust_options(rule, kwargs)
    return None if cls is None else cls(**(kwargs or {}))


def valid_rules() -> str:
    """The valid values of ``expansion_trust``, for messages."""
    return ", ".join(["None", *(repr(name) for name in EXPANSION_TRUST)])
