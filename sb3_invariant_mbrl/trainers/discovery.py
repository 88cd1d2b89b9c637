"""
How the causal trainer finds each state variable's parents: one small strategy per rule, so the trainer's update
reads the same whatever the rule. Each rule is an ``nn.Module`` whose buffers (and the gates' logits) hold its
state, so it is saved with the trainer.

A rule has a warm-up of ``warmup_updates`` updates (none for ``"dense"`` and ``"oracle"``), during which the
trainer fits the model through :meth:`ParentDiscovery.warmup_mask` (random drops, gates) plus
:meth:`ParentDiscovery.penalty`; then :meth:`ParentDiscovery.choose_mask` returns the mask, which is fixed for the
rest of training.

- ``"dense"``: every edge (the architecture control).
- ``"oracle"``: a mask given by the user (e.g. the testbed's ``parents()``; the upper bound).
- ``"drop"``: the drop-one-input test, in the manner of Causal Dynamics Learning (Wang et al., ICML 2022): the
  warm-up drops each input of each variable with probability ``1 - keep_probability``, fresh per window and
  variable, so each network learns to predict without any one input; then edge ``j -> i`` scores variable
  ``i``'s one-step MSE with input ``j`` dropped over its MSE with every input, and is kept above
  ``drop_threshold``. With a Gaussian likelihood of variance equal to the MSE, the CDL conditional mutual
  information is ``0.5 log(ratio)``, so the ratio threshold 1.5 is a CMI threshold of 0.20 nats.
- ``"drop_test"``: the same warm-up, and a statistical test in place of the fixed ratio (issue 40,
  :mod:`~sb3_invariant_mbrl.trainers.parent_tests`): a share of the transitions is held out of every fit (chosen by
  a hash of each transition's action and reward, so the same ones always), and on as many held-out transitions as the
  data allow an edge stays when dropping its input raises the error significantly (Benjamini-Hochberg over the
  edges) and by at least ``min_rise``. Told the data size (online), the mask is tested again each time the data have
  grown by ``retest_growth``: a short warm-up with every edge back, then the test, so edges can come back and go.
- ``"gated"``: a learnable logit per edge drives a hard-concrete gate (Louizos et al., 2018), sampled per window
  and variable, with an L0 price per open edge; after ``dense_updates`` updates without gates (a dense warm-up),
  the gates and the model learn together; at the end of the warm-up an edge is kept where its deterministic gate
  is above 1/2 (logit above 0).

Self-edges (``x_i -> x_i'``): the model predicts deltas, so it carries ``x_i`` into ``x_i'`` whatever its mask, and
the drop test cannot judge them (the notes' measurement). With ``keep_self_edges`` (the default) they are never
dropped, gated nor priced, and always kept; without it they are treated like every other edge.
"""

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import (
    OptionCheck,
    check_options,
    finite_number,
    integer_at_least,
    number_above,
    number_between,
    optional,
)
from sb3_invariant_mbrl.trainers.parent_tests import benjamini_hochberg, paired_improvement_pvalues
from sb3_invariant_mbrl.world_model.factored import FactoredDynamics

#: Hard-concrete stretch interval and temperature (Louizos et al., 2018).
GATE_STRETCH = (-0.1, 1.1)
GATE_TEMPERATURE = 2.0 / 3.0
#: The gated rule's dense warm-up before its gates learn (its ``dense_updates`` default).
DENSE_UPDATES = 100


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


class DenseDiscovery(ParentDiscovery):
    """Every edge: the factored architecture with nothing masked."""

    has_warmup = False

    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        return th.ones_like(self.scores, dtype=th.bool)


class OracleDiscovery(ParentDiscovery):
    """
    A mask given by the user (``mask=``), e.g. a testbed's true parents.

    :param mask: Boolean ``(obs_dim, obs_dim + action_dim)``.
    """

    has_warmup = False

    def __init__(self, obs_dim: int, action_dim: int, mask: th.Tensor, **kwargs: Any) -> None:
        super().__init__(obs_dim, action_dim, **kwargs)
        self.register_buffer("given_mask", mask.to(th.bool).clone())

    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        return self.given_mask.clone()  # exactly as given: keep_self_edges does not apply


class DropDiscovery(ParentDiscovery):
    """
    The drop-one-input test (see the module docstring).

    :param keep_probability: Probability that an input is kept in a warm-up window (the notes: 0.8).
    :param drop_threshold: An edge is kept when the one-step MSE ratio (dropped / every input) exceeds this (1.5).
    :param score_windows: Fresh windows the test is scored on.
    :param error_floor: Added to both MSEs of the ratio (normalized units), so a variable fit almost exactly does not
        turn a negligible change into a large ratio.
    """

    option_checks = {
        "keep_probability": number_between(0.0, 1.0),
        # a ratio below 1 would keep an edge whose drop lowers the error; at or below 0 every edge is kept
        "drop_threshold": number_above(1.0, inclusive=True, meaning="a ratio of one-step errors"),
        "score_windows": integer_at_least(1),
        "error_floor": number_above(0.0, inclusive=True),
    }

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        keep_probability: float = 0.8,
        drop_threshold: float = 1.5,
        score_windows: int = 1024,
        error_floor: float = 1e-6,
        **kwargs: Any,
    ) -> None:
        super().__init__(obs_dim, action_dim, **kwargs)
        self.keep_probability, self.drop_threshold = keep_probability, drop_threshold
        self.score_windows, self.error_floor = score_windows, error_floor

    def warmup_mask(self, batch_size: int, updates_done: int) -> th.Tensor:
        device = self.scores.device
        kept = th.rand(self.obs_dim, batch_size, self.obs_dim + self.action_dim, device=device) < self.keep_probability
        return (kept | ~self.free_edges.unsqueeze(1)).to(self.scores.dtype)

    @th.no_grad()
    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        windows = sample(self.score_windows)
        full = one_step_errors(model, windows)
        n_inputs = self.obs_dim + self.action_dim
        dropped = th.empty_like(self.scores)
        for j in range(n_inputs):
            column = th.ones(n_inputs, device=full.device, dtype=full.dtype)
            column[j] = 0.0
            dropped[:, j] = one_step_errors(model, windows, column)
        self.scores.copy_((dropped + self.error_floor) / (full.unsqueeze(1) + self.error_floor))
        return (self.scores > self.drop_threshold) | ~self.free_edges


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


class TestedDropDiscovery(DropDiscovery):
    """
    The drop-one-input warm-up with a statistical parent test on held-out transitions, and retests as the data grow
    (see the module docstring).

    :param fdr: The false discovery rate over the edges tested (Benjamini-Hochberg).
    :param min_rise: An edge also needs dropping its input to raise the held-out error by at least this share.
    :param held_out_share: The share of transitions held out of every fit and scored by the test.
    :param score_windows: Held-out transitions the test scores; None: as many as the data allow, half the held-out
        transitions (windows are drawn with replacement), between ``min_score_windows`` and ``max_score_windows``, and
        never more than there are held-out transitions (few data: a weak test, so a sparse mask).
    :param min_score_windows: The fewest scored transitions where the data hold them (and the count when the data
        size is not known).
    :param max_score_windows: The most scored transitions.
    :param retest_growth: Test the mask again once the data have grown by this factor since the last test (when the
        trainer is told the data size, as SACSVG tells it); None: the mask stays as the first test left it.
    :param retest_updates: Warm-up updates of a retest, every edge back and random drops, before its test.
    """

    option_checks = {
        "keep_probability": DropDiscovery.option_checks["keep_probability"],
        "fdr": number_between(0.0, 1.0),
        "min_rise": number_above(0.0, inclusive=True, meaning="a relative rise of the error"),
        "held_out_share": number_between(0.0, 1.0),
        "score_windows": optional(integer_at_least(2)),
        "min_score_windows": integer_at_least(2),
        "max_score_windows": integer_at_least(2),
        "retest_growth": optional(number_above(1.0, meaning="a growth factor of the data")),
        "retest_updates": integer_at_least(1),
    }
    #: Draws of ``max_score_windows`` windows at most, to find the held-out transitions of one test.
    MAX_DRAWS = 50

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        keep_probability: float = 0.8,
        fdr: float = 0.05,
        min_rise: float = 0.2,
        held_out_share: float = 0.1,
        score_windows: int | None = None,
        min_score_windows: int = 512,
        max_score_windows: int = 8192,
        retest_growth: float | None = 2.0,
        retest_updates: int = 200,
        **kwargs: Any,
    ) -> None:
        super().__init__(obs_dim, action_dim, keep_probability=keep_probability, **kwargs)
        self.fdr, self.min_rise, self.held_out_share = fdr, min_rise, held_out_share
        self.score_windows = score_windows
        self.min_score_windows, self.max_score_windows = min_score_windows, max_score_windows
        self.retest_growth, self.retest_updates = retest_growth, retest_updates
        #: The data size the trainer told last (None until it does).
        self.data_size: int | None = None
        #: The data size at the last test (0: none yet), the update at which the current warm-up ends, the retests.
        self.register_buffer("tested_at_size", th.zeros((), dtype=th.long))
        self.register_buffer("warmup_end", th.full((), self.warmup_updates, dtype=th.long))
        self.register_buffer("retests", th.zeros((), dtype=th.long))

    def scored_transitions(self) -> int:
        """How many held-out transitions the test scores now (see ``score_windows``)."""
        if self.score_windows is not None:
            return self.score_windows
        if self.data_size is None:
            return self.min_score_windows
        distinct = int(self.data_size * self.held_out_share)  # never more than the held-out transitions there are
        return max(2, min(max(distinct // 2, self.min_score_windows), self.max_score_windows, distinct))

    def warmup_over(self, updates_done: int) -> bool:
        return updates_done >= int(self.warmup_end)

    def retest_due(self, data_size: int | None) -> bool:
        if self.retest_growth is None or data_size is None or int(self.tested_at_size) == 0:
            return False
        return data_size >= self.retest_growth * int(self.tested_at_size)

    def start_retest(self, updates_done: int) -> None:
        self.warmup_end.fill_(updates_done + self.retest_updates)
        self.retests.add_(1)
        self.mask_fixed.fill_(False)

    def held_out_windows(self, sample: Callable[[int], TransitionWindows], count: int) -> TransitionWindows:
        """``count`` windows whose first transition is held out (fewer if :data:`MAX_DRAWS` draws do not find them)."""
        names = [field.name for field in dataclasses.fields(TransitionWindows)]
        found: dict[str, list[th.Tensor]] = {name: [] for name in names}
        total = 0
        for _ in range(self.MAX_DRAWS):
            windows = sample(self.max_score_windows)
            keep = held_out(windows, self.held_out_share)
            for name in names:
                found[name].append(getattr(windows, name)[:, keep])
            total += int(keep.sum())
            if total >= count:
                break
        return TransitionWindows(**{name: th.cat(parts, dim=1)[:, :count] for name, parts in found.items()})

    @th.no_grad()
    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        windows = self.held_out_windows(sample, self.scored_transitions())
        full = first_step_errors(model, windows)
        n_inputs = self.obs_dim + self.action_dim
        drops = 1.0 - th.eye(n_inputs, device=full.device, dtype=full.dtype)
        dropped = th.stack([first_step_errors(model, windows, drops[j]) for j in range(n_inputs)], dim=-1)
        pvalues = paired_improvement_pvalues(full, dropped)
        rise = (dropped - full.unsqueeze(-1)).mean(dim=0) / full.mean(dim=0).clamp_min(1e-12).unsqueeze(-1)
        self.scores.copy_(pvalues)
        self.tested_at_size.fill_(max(self.data_size or 0, 1))
        kept = benjamini_hochberg(pvalues, self.fdr, self.free_edges) & (rise >= self.min_rise)
        return kept | ~self.free_edges

    def metrics(self, updates_done: int) -> dict[str, float]:
        return {"mask_retests": float(self.retests)}


class GatedDiscovery(ParentDiscovery):
    """
    Hard-concrete gates with an L0 price (see the module docstring). The gated warm-up fits the per-variable
    Gaussian log-likelihood, so the price is in the same units for every variable.

    :param dense_updates: Warm-up updates without gates before the gates learn (the dense warm-up).
    :param sparsity_price: Price of one open edge in nats of its variable's one-step Gaussian log-likelihood (variance
        = MSE): an edge stays open when it raises ``-0.5 log MSE_i`` by more than this. The default 1.0 (an edge
        must cut that MSE by a factor e**2) was the best of 0.1, 0.5, 1.0 on a selection seed (100) of the small
        testbed at N=1000.
    :param initial_logit: Starting gate logit (3: open with probability about 0.95).
    """

    log_likelihood = True
    option_checks = {
        "dense_updates": integer_at_least(0),
        "sparsity_price": number_above(0.0, inclusive=True, meaning="nats per open edge"),
        "initial_logit": finite_number,
    }

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        dense_updates: int = DENSE_UPDATES,
        sparsity_price: float = 1.0,
        initial_logit: float = 3.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(obs_dim, action_dim, **kwargs)
        self.dense_updates, self.sparsity_price = dense_updates, sparsity_price
        self.log_alpha = nn.Parameter(th.full((obs_dim, obs_dim + action_dim), float(initial_logit)))

    def _gating(self, updates_done: int) -> bool:
        return updates_done >= self.dense_updates

    def warmup_mask(self, batch_size: int, updates_done: int) -> th.Tensor | None:
        if not self._gating(updates_done):
            return None
        low, high = GATE_STRETCH
        noise = th.rand(self.obs_dim, batch_size, self.obs_dim + self.action_dim, device=self.log_alpha.device)
        noise = noise.clamp(1e-6, 1.0 - 1e-6)
        concrete = th.sigmoid((noise.log() - (-noise).log1p() + self.log_alpha.unsqueeze(1)) / GATE_TEMPERATURE)
        gates = (concrete * (high - low) + low).clamp(0.0, 1.0)
        return th.where(self.free_edges.unsqueeze(1), gates, th.ones_like(gates))

    def open_probability(self) -> th.Tensor:
        """``P(gate > 0)`` per edge, the expected L0 norm's terms."""
        low, high = GATE_STRETCH
        return th.sigmoid(self.log_alpha - GATE_TEMPERATURE * math.log(-low / high))

    def penalty(self, updates_done: int) -> th.Tensor | None:
        if not self._gating(updates_done):
            return None
        return self.sparsity_price * (self.open_probability() * self.free_edges).sum() / self.obs_dim

    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        self.scores.copy_(self.log_alpha.detach())
        return (self.log_alpha.detach() > 0.0) | ~self.free_edges

    def metrics(self, updates_done: int) -> dict[str, float]:
        open_edges = ((self.log_alpha.detach() > 0.0) | ~self.free_edges).sum()
        return {"gate_open_edges": float(open_edges)}


#: Names accepted by ``CausalModelTrainer(discovery=...)``.
DISCOVERY_RULES: dict[str, type[ParentDiscovery]] = {
    "dense": DenseDiscovery,
    "oracle": OracleDiscovery,
    "drop": DropDiscovery,
    "drop_test": TestedDropDiscovery,
    "gated": GatedDiscovery,
}


def check_discovery_options(rule: str, options: Mapping[str, Any], warmup_updates: int) -> None:
    """
    Refuse, in one line naming the option, ``discovery_kwargs`` that the rule ``rule`` does not take or whose values
    are out of range (:attr:`ParentDiscovery.option_checks`). The causal trainer calls it when it is constructed.

    :param rule: A name of :data:`DISCOVERY_RULES`.
    :param options: The rule's options (``discovery_kwargs``).
    :param warmup_updates: The trainer's warm-up length (the gated rule's dense warm-up must be shorter).
    """
    rule_class = DISCOVERY_RULES[rule]
    taken_by_the_trainer = sorted(set(options) & {"warmup_updates", "keep_self_edges", "mask"})
    if taken_by_the_trainer:
        raise ValueError(
            f"discovery_kwargs {taken_by_the_trainer} are options of the causal trainer itself: pass them beside "
            "discovery=, not in discovery_kwargs."
        )
    check_options(rule_class.option_checks, options, f"the {rule!r} rule", prefix="discovery_kwargs ")
    dense_updates = options.get("dense_updates", DENSE_UPDATES)
    if rule_class is GatedDiscovery and dense_updates >= warmup_updates:
        raise ValueError(
            f"discovery_kwargs dense_updates must be below warmup_updates={warmup_updates} (the gates learn in the rest "
            f"of the warm-up), got {dense_updates}."
        )
