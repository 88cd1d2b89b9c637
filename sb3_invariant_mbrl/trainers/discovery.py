"""
How the causal trainer finds each state variable's parents: one small strategy per rule, so the trainer's update
reads the same whatever the rule. Each rule is an ``nn.Module`` whose buffers hold its state, so it is saved with the
trainer.

A rule has a warm-up of ``warmup_updates`` updates, during which the trainer fits the model through
:meth:`ParentDiscovery.warmup_mask` (random drops) plus :meth:`ParentDiscovery.penalty`; then
:meth:`ParentDiscovery.choose_mask` returns the mask, which is fixed for the rest of training.

- ``"drop_test"`` (the default, :mod:`~sb3_invariant_mbrl.trainers.tested_discovery`): the drop-one-input warm-up
  (:class:`InputDropWarmup`: each input of each variable dropped with probability ``1 - keep_probability``, fresh
  per window and variable, so each network learns to predict without any one input), then a statistical test on
  held-out transitions, retested as the data grow.
- ``"dense"``: every edge, no warm-up: the factored model with nothing masked (``model_trainer="factored"``).

The control ``"oracle"`` and the rules that lost (``"drop"``, the fixed-ratio drop test and the default before
issue 40's calibration; ``"gated"``) are on the research shelf, :mod:`sb3_invariant_mbrl.research.discovery`; their
names work here too (:data:`DISCOVERY_RULES`).

Self-edges (``x_i -> x_i'``): the model predicts deltas, so it carries ``x_i`` into ``x_i'`` whatever its mask, and
the drop test cannot judge them. With ``keep_self_edges`` (the default) they are never dropped, gated nor priced, and
always kept; without it they are treated like every other edge.
"""

from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import (
    OptionCheck,
    check_options,
    number_between,
)
from sb3_invariant_mbrl.registry import Registry, moved_to_research
from sb3_invariant_mbrl.world_model.factored import FactoredDynamics


def self_edges(obs_dim: int, action_dim: int, device: th.device | str = "cpu") -> th.Tensor:
    """Boolean ``(obs_dim, obs_dim + action_dim)``: true at ``x_i -> x_i'``."""
    return th.eye(obs_dim, obs_dim + action_dim, dtype=th.bool, device=device)


def one_step_errors(model: FactoredDynamics, windows: TransitionWindows, input_mask: th.Tensor | None = None) -> th.Tensor:
    """
    Per state variable, the mean squared one-step error of every transition of ``windows`` from its real state
    (teacher-forced), ``(obs_dim,)``.

    :param input_mask: As :meth:`FactoredDynamics.delta`; per window it is ``(obs_dim, batch, inputs)``, the same mask
        for every step of a window (it is broadcast over the steps).
    """
    if input_mask is not None and input_mask.dim() == 3:
        input_mask = input_mask.unsqueeze(1)  # (obs_dim, 1, batch, inputs): one mask per window, for every step
    predicted = model.predict(windows.observations[:-1], windows.actions, input_mask)
    return ((predicted - windows.observations[1:]) ** 2).mean(dim=(0, 1))


class ParentDiscovery(nn.Module):
    """
    A parent-discovery rule and its state (see the module docstring).

    :param obs_dim: Number of state variables.
    :param action_dim: Number of action dimensions.
    :param warmup_updates: Updates before the mask is fixed (ignored by the rules without a warm-up).
    :param keep_self_edges: Always keep ``x_i -> x_i'`` (see the module docstring).
    """

    #: Whether the rule has a warm-up before its mask is fixed.
    has_warmup: ClassVar[bool] = True
    #: The check of each of the rule's own options (``discovery_kwargs``; see :func:`check_discovery_options`).
    option_checks: ClassVar[dict[str, OptionCheck]] = {}
    #: Whether the one-step warm-up fits the Gaussian negative log-likelihood per variable (variance = its MSE,
    #: ``0.5 log MSE_i``) instead of the MSE, so that a price is in nats whatever a variable's error scale.
    log_likelihood: ClassVar[bool] = False
    #: Whether the rule is given the parents (``mask=``) instead of finding them.
    takes_mask: ClassVar[bool] = False
    #: Whether the rule has parameters of its own (the gates' logits), stepped at the trainer's ``gate_learning_rate``.
    learns_parameters: ClassVar[bool] = False

    def __init__(self, obs_dim: int, action_dim: int, warmup_updates: int = 500, keep_self_edges: bool = True) -> None:
        super().__init__()
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.warmup_updates = warmup_updates if self.has_warmup else 0
        self.keep_self_edges = keep_self_edges
        #: The last edge scores (drop: the error ratios; gated: the gate logits), for diagnostics.
        self.register_buffer("scores", th.zeros(obs_dim, obs_dim + action_dim))
        #: Updates done so far, and whether the mask is fixed: the schedule survives save/load.
        self.register_buffer("updates_done", th.zeros((), dtype=th.long))
        self.register_buffer("mask_fixed", th.zeros((), dtype=th.bool))

    @property
    def free_edges(self) -> th.Tensor:
        """Boolean: the edges the rule decides on (every edge, or every edge but the self-edges)."""
        free = th.ones(self.obs_dim, self.obs_dim + self.action_dim, dtype=th.bool, device=self.scores.device)
        return free & ~self_edges(self.obs_dim, self.action_dim, free.device) if self.keep_self_edges else free

    #: The share of transitions held out of every fit, for the rule's test (0: none).
    held_out_share: float = 0.0

    def warmup_over(self, updates_done: int) -> bool:
        """Whether the warm-up (or a retest's) has run its updates, so that the mask is chosen now."""
        return updates_done >= self.warmup_updates

    def set_data_size(self, data_size: int | None) -> None:
        """
        Tell the rule how many real transitions the windows come from (None: unknown); the trainer does before it
        chooses the mask. A no-op here: a rule whose test grows with the data overrides it.
        """
        return None

    def retest_due(self, data_size: int | None) -> bool:
        """Whether the fixed mask is to be tested again, on ``data_size`` transitions (None: unknown); never here."""
        return False

    def start_retest(self, updates_done: int) -> None:
        """Begin a retest's warm-up (only where :meth:`retest_due` can be true)."""
        raise NotImplementedError

    def warmup_mask(self, batch_size: int, updates_done: int) -> th.Tensor | None:
        """The input mask of one warm-up update, ``(obs_dim, batch_size, inputs)``, or None for every input."""
        return None

    def penalty(self, updates_done: int) -> th.Tensor | None:
        """A price added to the warm-up loss (the gates' L0 price), or None."""
        return None

    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        """The mask fixed after the warm-up: boolean ``(obs_dim, obs_dim + action_dim)``."""
        raise NotImplementedError

    def metrics(self, updates_done: int) -> dict[str, float]:
        """What the rule logs during its warm-up."""
        return {}

    @classmethod
    def check_warmup(cls, options: Mapping[str, Any], warmup_updates: int) -> None:
        """Refuse, in one line, options that do not fit a warm-up of ``warmup_updates`` updates (none here)."""
        return None


class InputDropWarmup(ParentDiscovery):
    """
    The drop rules' warm-up: each input of each variable is dropped with probability ``1 - keep_probability``, fresh
    per window and variable, so each network learns to predict without any one input. A subclass scores the drops.

    :param keep_probability: Probability that an input is kept in a warm-up window (the notes: 0.8).
    """

    option_checks = {"keep_probability": number_between(0.0, 1.0)}

    def __init__(self, obs_dim: int, action_dim: int, keep_probability: float = 0.8, **kwargs: Any) -> None:
        super().__init__(obs_dim, action_dim, **kwargs)
        self.keep_probability = keep_probability

    def warmup_mask(self, batch_size: int, updates_done: int) -> th.Tensor:
        device = self.scores.device
        kept = th.rand(self.obs_dim, batch_size, self.obs_dim + self.action_dim, device=device) < self.keep_probability
        return (kept | ~self.free_edges.unsqueeze(1)).to(self.scores.dtype)


class DenseDiscovery(ParentDiscovery):
    """Every edge: the factored architecture with nothing masked."""

    has_warmup = False

    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        return th.ones_like(self.scores, dtype=th.bool)


def held_out(windows: TransitionWindows, share: float) -> th.Tensor:
    """
    Boolean ``(batch,)``: the windows whose first transition is held out, a share ``share`` of all transitions chosen
    by a hash of the bits of its action and reward (raw values, so the choice never changes for a transition).
    """
    values = th.cat([windows.actions[0], windows.rewards[0].unsqueeze(-1)], dim=1).to(th.float32).contiguous()
    bits = values.view(th.int32).to(th.int64)
    code = th.zeros(bits.shape[0], dtype=th.int64, device=bits.device)
    for column in range(bits.shape[1]):
        code = ((code * 1_000_003) ^ bits[:, column]) & 0x7FFFFFFF
    return (code % 10_000) < round(share * 10_000)


def first_step_errors(model: FactoredDynamics, windows: TransitionWindows, input_mask: th.Tensor | None = None) -> th.Tensor:
    """Each window's first transition's squared one-step error per state variable, ``(batch, obs_dim)``."""
    predicted = model.predict(windows.observations[0], windows.actions[0], input_mask)
    return (predicted - windows.observations[1]) ** 2


#: Names accepted by ``CausalModelTrainer(discovery=...)``: the core's (``"drop_test"`` registers itself from
#: :mod:`~sb3_invariant_mbrl.trainers.tested_discovery`, which builds on this module); the research shelf's are found
#: too.
DISCOVERY_RULES: Registry[type[ParentDiscovery]] = Registry(
    "discovery", {"dense": DenseDiscovery}, research=("oracle", "drop", "gated")
)

#: The rules that moved to the research shelf, for old imports (the default rule's class: ``tested_discovery``).
__getattr__ = moved_to_research(
    __name__,
    dict.fromkeys(
        ("OracleDiscovery", "DropDiscovery", "GatedDiscovery", "DENSE_UPDATES"), "sb3_invariant_mbrl.research.discovery"
    ),
)


def check_discovery_options(rule: str, options: Mapping[str, Any], warmup_updates: int) -> None:
    """
    Refuse, in one line naming the option, ``discovery_kwargs`` that the rule ``rule`` does not take or whose values
    are out of range (:attr:`ParentDiscovery.option_checks`). The causal trainer calls it when it is constructed.

    :param rule: A name of :data:`DISCOVERY_RULES`.
    :param options: The rule's options (``discovery_kwargs``).
    :param warmup_updates: The trainer's warm-up length (:meth:`ParentDiscovery.check_warmup`).
    """
    rule_class = DISCOVERY_RULES[rule]
    taken_by_the_trainer = sorted(set(options) & {"warmup_updates", "keep_self_edges", "mask"})
    if taken_by_the_trainer:
        raise ValueError(
            f"discovery_kwargs {taken_by_the_trainer} are options of the causal trainer itself: pass them beside "
            "discovery=, not in discovery_kwargs."
        )
    check_options(rule_class.option_checks, options, f"the {rule!r} rule", prefix="discovery_kwargs ")
    rule_class.check_warmup(options, warmup_updates)
