"""
The causal trainer's default discovery rule, ``"drop_test"`` (issue 40): the drop-one-input warm-up
(:class:`~sb3_invariant_mbrl.trainers.discovery.InputDropWarmup`), then a statistical parent test
(:mod:`~sb3_invariant_mbrl.trainers.parent_tests`) on held-out transitions, retested as the data grow.

- **Held out.** A share ``held_out_share`` (0.1) of the transitions is held out of every fit, chosen by a hash of each
  transition's action and reward, so that it is always the same ones.
- **The test.** On as many held-out transitions as the data allow, an edge ``j -> i`` stays when dropping input ``j``
  raises variable ``i``'s one-step squared error significantly (a paired one-sided test, Benjamini-Hochberg at false
  discovery rate ``fdr`` over the edges), and by at least ``min_rise`` of the ``rise_scale``: of the variance of
  ``i``'s one-step change (``"variance"``, the default: the share of it the input explains), or of ``i``'s error with
  every input (``"error"``, the relative rise, which grows large where a variable is fit almost exactly).
- **A floor that falls with the data** (``floor_decay``, off by default): the floor at data size N is
  ``min_rise * (floor_reference_size / N) ** floor_decay``, so that edges whose effect is small but measured on many
  transitions can stay (issue 40: at the constant floor the MuJoCo masks do not grow with N,
  ``benchmarks/results/causal/parent_test_floor.md``).
- **Retests.** Told the data size (SACSVG tells it before every ``train()``), the mask is tested again each time the
  data have grown by ``retest_growth`` (2): ``retest_updates`` (200) warm-up updates with every edge back, then the
  test, so edges can come back and go.

The defaults, ``fdr=0.01``, ``min_rise=0.04``, ``rise_scale="variance"``, are the parent-test calibration's third
round's choice by the rule written before its runs (``benchmarks/parent_test_calibration.py``, ``BAND_CALIBRATION_RULE``;
``research/causal_model.md``): the lowest shifted one-step error over MLE's on a Walker2d-v4 buffer the tables never
use (1.002x, against the fixed-ratio drop rule's 1.551x), among floors that keep the testbed's graph.
"""

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import integer_at_least, number_above, number_between, one_of, optional
from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES, InputDropWarmup, first_step_errors, held_out
from sb3_invariant_mbrl.trainers.parent_tests import change_variance, significant_edges
from sb3_invariant_mbrl.world_model.factored import FactoredDynamics

#: The test's calibrated defaults (see the module docstring).
DEFAULT_TEST: dict[str, Any] = dict(fdr=0.01, min_rise=0.04, rise_scale="variance")
#: What drop_test's ``min_rise`` can be a share of (``rise_scale``).
RISE_SCALES = ("error", "variance")
#: The data size at which a decaying floor equals ``min_rise`` (the testbed's size from which the calibration's bar
#: on the graph's F1 applies).
FLOOR_REFERENCE_SIZE = 4000


def decayed_floor(min_rise: float, data_size: int | None, decay: float, reference_size: int) -> float:
    """
    The floor at ``data_size`` transitions: ``min_rise * (reference_size / data_size) ** decay`` (above ``min_rise``
    below the reference size, below it above); ``min_rise`` when ``decay`` is 0 or the data size is not known.
    """
    if not decay or not data_size:
        return min_rise
    return min_rise * (reference_size / data_size) ** decay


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
    (see the module docstring). The defaults of ``fdr``, ``min_rise`` and ``rise_scale`` are the calibration's choice.

    :param fdr: The false discovery rate over the edges tested (Benjamini-Hochberg).
    :param min_rise: An edge also needs dropping its input to raise the held-out error by at least this share of the
        ``rise_scale``.
    :param rise_scale: What ``min_rise`` is a share of, per variable: ``"error"``, its held-out error with every
        input (the relative rise); ``"variance"``, the variance of its one-step change on the held-out transitions
        (the share of it the input explains; it stays small where a variable is fit almost exactly, where a relative
        rise does not).
    :param floor_decay: How fast the floor falls as the data grow (see :func:`decayed_floor`); 0 (the default): a
        constant ``min_rise``, the calibrated rule. 0.5 makes it fall as a standard error does.
    :param floor_reference_size: The data size at which a decaying floor is ``min_rise``.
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
        "floor_decay": number_above(0.0, inclusive=True, meaning="an exponent"),
        "floor_reference_size": integer_at_least(1),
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
        fdr: float = DEFAULT_TEST["fdr"],
        min_rise: float = DEFAULT_TEST["min_rise"],
        rise_scale: str = DEFAULT_TEST["rise_scale"],
        floor_decay: float = 0.0,
        floor_reference_size: int = FLOOR_REFERENCE_SIZE,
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
        self.floor_decay, self.floor_reference_size = floor_decay, floor_reference_size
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

    def floor(self) -> float:
        """The floor on an edge's rise at the data size told last (:func:`decayed_floor`)."""
        return decayed_floor(self.min_rise, self.data_size, self.floor_decay, self.floor_reference_size)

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
            errors.full, errors.dropped, self.fdr, self.floor(), self.free_edges, self.rise_scale_of(errors)
        )
        self.scores.copy_(pvalues)
        self.tested_at_size.fill_(max(self.data_size or 0, 1))
        return kept | ~self.free_edges

    def metrics(self, updates_done: int) -> dict[str, float]:
        return {"mask_retests": float(self.retests)}


DISCOVERY_RULES.register("drop_test", TestedDropDiscovery)
