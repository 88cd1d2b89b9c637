"""
How strong the invariance term of :class:`~sb3_invariant_mbrl.trainers.invariant.InvariantModelTrainer` is: the
gradient-norm diagnostics measured every ``diagnostics_every`` updates, the weight ``target_grad_ratio`` chooses from
them, and the one warning when the term has stayed inert (its options are documented on the trainer).
"""

import math
import warnings
from collections.abc import Sequence

import torch as th
from torch import nn

from sb3_invariant_mbrl.trainers.losses import cosine_similarities

#: ``invariance_weight_min`` and ``_max`` are the range of the weights chosen at this many last measurements.
WEIGHT_RANGE_MEASUREMENTS = 10


def _norm(gradients: Sequence[th.Tensor | None]) -> float:
    return math.sqrt(sum(float((g.detach() ** 2).sum()) for g in gradients if g is not None))


class InvarianceStrength:
    """
    The measurement step of :class:`~sb3_invariant_mbrl.trainers.invariant.InvariantModelTrainer` (one of its bases):
    it reads and updates the trainer's ``weight``, ``recent_weights``, ``inert_measurements`` and ``warned_inert``
    (set up by the trainer's constructor), and sets its ``diagnostics``.
    """

    def _measure(
        self,
        mle: th.Tensor,
        invariance: th.Tensor,
        parameters: list[nn.Parameter],
        critic_chosen: th.Tensor,
        critic_other: th.Tensor,
    ) -> None:
        """
        Gradient norms of both terms on the stepped model's parameters; re-choose the weight when it is
        normalized; warn once when the term has stayed inert.
        """
        mle_norm = _norm(th.autograd.grad(mle, parameters, retain_graph=True, allow_unused=True))
        invariance_norm = _norm(th.autograd.grad(invariance, parameters, retain_graph=True, allow_unused=True))
        raw_ratio = invariance_norm / max(mle_norm, 1e-12)
        in_warmup = self.n_updates < self.warmup_updates
        # measured with the weight the steps since the last measurement used, before it is re-chosen: with
        # target_grad_ratio, the re-chosen weight gives the target by construction, so only this shows its staleness
        ratio = 0.0 if in_warmup else self.weight * raw_ratio
        if self.target_grad_ratio is not None:
            self.weight = min(self.target_grad_ratio / max(raw_ratio, 1e-12), self.max_invariance_weight)
        self.recent_weights.append(0.0 if in_warmup else self.weight)
        with th.no_grad():
            spread = cosine_similarities(critic_chosen, critic_other).std().item()
        self.diagnostics = {
            "invariance_grad_ratio": ratio,
            "invariance_raw_grad_ratio": raw_ratio,
            "invariance_weight": self.recent_weights[-1],
            "invariance_weight_min": min(self.recent_weights),
            "invariance_weight_max": max(self.recent_weights),
            "critic_similarity_spread": spread,
        }
        if in_warmup:
            return
        self.inert_measurements = self.inert_measurements + 1 if ratio < self.inert_threshold else 0
        if self.inert_measurements >= self.inert_patience and not self.warned_inert:
            self.warned_inert = True
            warnings.warn(
                "InvariantModelTrainer: the invariance term is inert: its gradient has stayed below "
                f"{self.inert_threshold:g} of the "
                f"MLE gradient for {self.inert_measurements} measurements (now {ratio:.2e}, critic similarity spread "
                f"{spread:.2e}). "
                f"critic_update={self.critic_update!r} may have collapsed; use critic_update='relic' or 'frozen', or "
                "target_grad_ratio.",
                RuntimeWarning,
                stacklevel=4,
            )
