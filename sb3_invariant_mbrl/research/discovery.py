"""
The causal trainer's research rules (``CausalModelTrainer(discovery=...)``): the oracle control and the rules that did
not win, kept runnable under their names (registered into
:data:`~sb3_invariant_mbrl.trainers.discovery.DISCOVERY_RULES` on import). The measurements behind each verdict are
in ``research/``. The dense rule (every edge) moved to the core, :mod:`sb3_invariant_mbrl.trainers.discovery`; its old
path here still works.

- ``"oracle"``: a mask given by the user (e.g. the testbed's ``parents()``; the upper bound).
- ``"drop_test"``: the drop rule's warm-up with a statistical test in place of the fixed ratio (issue 40,
  :mod:`~sb3_invariant_mbrl.trainers.parent_tests`): a share of the transitions is held out of every fit (chosen by
  a hash of each transition's action and reward, so the same ones always), and on as many held-out transitions as the
  data allow an edge stays when dropping its input raises the error significantly (Benjamini-Hochberg over the
  edges) and by at least ``min_rise`` (a share of the variable's held-out error, or with ``rise_scale="variance"`` of
  its one-step change's variance). Told the data size (online), the mask is tested again each time the data have
  grown by ``retest_growth``: a short warm-up with every edge back, then the test, so edges can come back and go.
- ``"gated"``: a learnable logit per edge drives a hard-concrete gate (Louizos et al., 2018), sampled per window
  and variable, with an L0 price per open edge; after ``dense_updates`` updates without gates (a dense warm-up),
  the gates and the model learn together; at the end of the warm-up an edge is kept where its deterministic gate
  is above 1/2 (logit above 0).
"""

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import (
    finite_number,
    integer_at_least,
    number_above,
    number_between,
    one_of,
    optional,
)
from sb3_invariant_mbrl.trainers.discovery import (
    DISCOVERY_RULES,
    InputDropWarmup,
    ParentDiscovery,
    first_step_errors,
    held_out,
)
from sb3_invariant_mbrl.trainers.discovery import DenseDiscovery as DenseDiscovery  # moved to the core: the old path
from sb3_invariant_mbrl.trainers.parent_tests import change_variance, significant_edges
from sb3_invariant_mbrl.world_model.factored import FactoredDynamics

#: Hard-concrete stretch interval and temperature (Louizos et al., 2018).
GATE_STRETCH = (-0.1, 1.1)
GATE_TEMPERATURE = 2.0 / 3.0
#: The gated rule's dense warm-up before its gates learn (its ``dense_updates`` default).
DENSE_UPDATES = 100


class OracleDiscovery(ParentDiscovery):
    """
    A mask given by the user (``mask=``), e.g. a testbed's true parents.

    :param mask: Boolean ``(obs_dim, obs_dim + action_dim)``.
    """

    has_warmup = False
    takes_mask = True

    def __init__(self, obs_dim: int, action_dim: int, mask: th.Tensor, **kwargs: Any) -> None:
        super().__init__(obs_dim, action_dim, **kwargs)
        self.register_buffer("given_mask", mask.to(th.bool).clone())

    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        return self.given_mask.clone()  # exactly as given: keep_self_edges does not apply


#: What drop_test's ``min_rise`` can be a share of (``rise_scale``).
RISE_SCALES = ("error", "variance")


class DropErrors(NamedTuple):
    """What drop_test scores on its held-out transitions."""

    #: Each transition's squared one-step error per variable with every input, ``(n, obs_dim)``.
    full: th.Tensor
    #: The same with each input dropped in turn, ``(n, obs_dim, inputs)``.
    dropped: th.Tensor
    #: Per variable, the variance of its one-step change over those transitions, ``(obs_dim,)``.
    change_variance: th.Tensor


class TestedDropDiscovery(InputDropWarmup):
    """
    The drop-one-input warm-up with a statistical parent test on held-out transitions, and retests as the data grow
    (see the module docstring).

    :param fdr: The false discovery rate over the edges tested (Benjamini-Hochberg).
    :param min_rise: An edge also needs dropping its input to raise the held-out error by at least this share of the
        ``rise_scale``.
    :param rise_scale: What ``min_rise`` is a share of, per variable: ``"error"``, its held-out error with every
        input (the relative rise); ``"variance"``, the variance of its one-step change on the held-out transitions
        (the share of it the input explains; it stays small where a variable is fit almost exactly, where a relative
        rise does not).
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
        **InputDropWarmup.option_checks,
        "fdr": number_between(0.0, 1.0),
        "min_rise": number_above(0.0, inclusive=True, meaning="a share of the rise_scale"),
        "rise_scale": one_of(RISE_SCALES),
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
        rise_scale: str = "error",
        held_out_share: float = 0.1,
        score_windows: int | None = None,
        min_score_windows: int = 512,
        max_score_windows: int = 8192,
        retest_growth: float | None = 2.0,
        retest_updates: int = 200,
        **kwargs: Any,
    ) -> None:
        super().__init__(obs_dim, action_dim, keep_probability=keep_probability, **kwargs)
        self.fdr, self.min_rise, self.rise_scale, self.held_out_share = fdr, min_rise, rise_scale, held_out_share
        self.score_windows = score_windows
        self.min_score_windows, self.max_score_windows = min_score_windows, max_score_windows
        self.retest_growth, self.retest_updates = retest_growth, retest_updates
        #: The data size the trainer told last (:meth:`set_data_size`; None until it does).
        self.data_size: int | None = None
        #: The data size at the last test (0: none yet), the update at which the current warm-up ends, the retests.
        self.register_buffer("tested_at_size", th.zeros((), dtype=th.long))
        self.register_buffer("warmup_end", th.full((), self.warmup_updates, dtype=th.long))
        self.register_buffer("retests", th.zeros((), dtype=th.long))

    def set_data_size(self, data_size: int | None) -> None:
        """Keep the data size: :meth:`scored_transitions` follows it, and a test records it (``tested_at_size``)."""
        self.data_size = data_size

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
    def drop_errors(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> "DropErrors":
        """What the test scores, on :meth:`scored_transitions` held-out transitions (see :class:`DropErrors`)."""
        windows = self.held_out_windows(sample, self.scored_transitions())
        full = first_step_errors(model, windows)
        n_inputs = self.obs_dim + self.action_dim
        drops = 1.0 - th.eye(n_inputs, device=full.device, dtype=full.dtype)
        dropped = th.stack([first_step_errors(model, windows, drops[j]) for j in range(n_inputs)], dim=-1)
        return DropErrors(full, dropped, change_variance(windows.observations[0], windows.observations[1]))

    def rise_scale_of(self, errors: "DropErrors") -> th.Tensor | None:
        """The per-variable scale of ``min_rise`` (None: the error with every input, the relative rise)."""
        return errors.change_variance if self.rise_scale == "variance" else None

    @th.no_grad()
    def choose_mask(self, model: FactoredDynamics, sample: Callable[[int], TransitionWindows]) -> th.Tensor:
        errors = self.drop_errors(model, sample)
        kept, pvalues = significant_edges(
            errors.full, errors.dropped, self.fdr, self.min_rise, self.free_edges, self.rise_scale_of(errors)
        )
        self.scores.copy_(pvalues)
        self.tested_at_size.fill_(max(self.data_size or 0, 1))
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
    learns_parameters = True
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

    @classmethod
    def check_warmup(cls, options: Mapping[str, Any], warmup_updates: int) -> None:
        dense_updates = options.get("dense_updates", DENSE_UPDATES)
        if dense_updates >= warmup_updates:
            raise ValueError(
                f"discovery_kwargs dense_updates must be below warmup_updates={warmup_updates} (the gates learn in the "
                f"rest of the warm-up), got {dense_updates}."
            )


for _name, _rule in (
    ("oracle", OracleDiscovery),
    ("drop_test", TestedDropDiscovery),
    ("gated", GatedDiscovery),
):
    DISCOVERY_RULES.register_research(_name, _rule)
