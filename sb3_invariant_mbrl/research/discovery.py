"""
The causal trainer's research rules (``CausalModelTrainer(discovery=...)``): the oracle control and the rules that did
not win, kept runnable under their names (registered into
:data:`~sb3_invariant_mbrl.trainers.discovery.DISCOVERY_RULES` on import). The measurements behind each verdict are
in ``research/``. The dense rule (every edge) and ``"drop_test"`` (the default) moved to the core; their old paths here still
work.

- ``"oracle"``: a mask given by the user (e.g. the testbed's ``parents()``; the upper bound).
- ``"drop"``: the drop-one-input test with a fixed ratio, in the manner of Causal Dynamics Learning (Wang et al.,
  ICML 2022), the default until issue 40's calibration: after the drop warm-up, edge ``j -> i`` scores variable
  ``i``'s one-step MSE with input ``j`` dropped over its MSE with every input, on fresh windows, and is kept above
  ``drop_threshold``. With a Gaussian likelihood of variance equal to the MSE, the CDL conditional mutual
  information is ``0.5 log(ratio)``, so the ratio threshold 1.5 is a CMI threshold of 0.20 nats. It keeps too few
  parents on MuJoCo once data grow (1.551x MLE's shifted error on the calibration's Walker2d-v4 buffer).
- ``"gated"``: a learnable logit per edge drives a hard-concrete gate (Louizos et al., 2018), sampled per window
  and variable, with an L0 price per open edge; after ``dense_updates`` updates without gates (a dense warm-up),
  the gates and the model learn together; at the end of the warm-up an edge is kept where its deterministic gate
  is above 1/2 (logit above 0).
"""

import math
from collections.abc import Callable, Mapping
from typing import Any

import torch as th
from torch import nn

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.option_checks import (
    finite_number,
    integer_at_least,
    number_above,
)
from sb3_invariant_mbrl.trainers.discovery import DISCOVERY_RULES, InputDropWarmup, ParentDiscovery, one_step_errors
from sb3_invariant_mbrl.trainers.discovery import DenseDiscovery as DenseDiscovery  # moved to the core: the old path
from sb3_invariant_mbrl.trainers.tested_discovery import DropErrors as DropErrors  # moved to the core: the old paths
from sb3_invariant_mbrl.trainers.tested_discovery import TestedDropDiscovery as TestedDropDiscovery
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


class DropDiscovery(InputDropWarmup):
    """
    The drop-one-input test (see the module docstring), after :class:`InputDropWarmup`'s warm-up.

    :param drop_threshold: An edge is kept when the one-step MSE ratio (dropped / every input) exceeds this (1.5).
    :param score_windows: Fresh windows the test is scored on.
    :param error_floor: Added to both MSEs of the ratio (normalized units), so a variable fit almost exactly does not
        turn a negligible change into a large ratio.
    :param keep_probability: As :class:`InputDropWarmup`'s.
    :param kwargs: :class:`ParentDiscovery`'s.
    """

    option_checks = {
        **InputDropWarmup.option_checks,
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
        super().__init__(obs_dim, action_dim, keep_probability=keep_probability, **kwargs)
        self.drop_threshold, self.score_windows, self.error_floor = drop_threshold, score_windows, error_floor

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
    ("drop", DropDiscovery),
    ("gated", GatedDiscovery),
):
    DISCOVERY_RULES.register_research(_name, _rule)
