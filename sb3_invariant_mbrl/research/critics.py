"""
The invariance critic's research rules (``InvariantModelTrainer(critic_update=...)``), registered into
:data:`~sb3_invariant_mbrl.trainers.critics.CRITIC_UPDATES` on import. Each keeps ``g`` from the literal rule's
collapse; none made the invariant trainer beat MLE in the measurements (``research/``).

- ``"relic"``: ReLIC (Mitrovic et al. 2020), whose similarity the paper borrows, trains its critic with an
  instance-discrimination (InfoNCE) loss besides the KL; here that loss, across the two models' predictions
  of the same samples (inputs detached), is added to ``g``'s update, which keeps ``g`` discriminative.
- ``"frozen"``: ``g`` stays at its random initialization (random projections do not collapse).
- ``"ema"``: the KL is measured through a slowly moving average of ``g`` (a target network, as in BYOL or
  MoCo), while ``g`` itself takes the literal update; the average only slows the collapse down.
"""

import copy

import torch as th
from torch import nn

from sb3_invariant_mbrl.trainers.critics import CRITIC_UPDATES, CriticNetwork, InvarianceCritic
from sb3_invariant_mbrl.trainers.losses import contrastive_loss, invariance_loss


class ReLICCritic(InvarianceCritic):
    """``g`` also minimizes the InfoNCE loss of the two models' predictions of the same samples (ReLIC)."""

    uses_other_graph = True

    def critic_loss(
        self,
        chosen_inputs: th.Tensor,
        other_inputs: th.Tensor,
        other_measured: th.Tensor,
        network: CriticNetwork | None = None,
        per_first_axis: bool = False,
    ) -> th.Tensor:
        network = self.network if network is None else network
        return contrastive_loss(
            network(chosen_inputs.detach()), other_measured, self.temperature, per_first_axis=per_first_axis
        )


class FrozenCritic(InvarianceCritic):
    """``g`` keeps its random initialization: a fixed random projection of the predictions."""

    trains_network = False

    def __init__(self, network: nn.Module, temperature: float = 1.0) -> None:
        super().__init__(network, temperature)
        network.requires_grad_(False)


class EMACritic(InvarianceCritic):
    """
    The KL is measured through an exponential moving average of ``g``; ``g`` itself is stepped by the KL
    through itself (inputs detached), as in the pseudocode.

    :param momentum: Weight of the old average in each update of the target, ``target <- m target + (1 - m) g``.
    """

    takes_momentum = True

    def __init__(self, network: nn.Module, temperature: float = 1.0, momentum: float = 0.99) -> None:
        super().__init__(network, temperature)
        self.momentum = momentum
        self.target = copy.deepcopy(network).requires_grad_(False)

    def measure(self, inputs: th.Tensor, network: CriticNetwork | None = None) -> th.Tensor:
        return self.target(inputs)  # the average is never stepped: no per-model copies needed

    def critic_loss(
        self,
        chosen_inputs: th.Tensor,
        other_inputs: th.Tensor,
        other_measured: th.Tensor,
        network: CriticNetwork | None = None,
        per_first_axis: bool = False,
    ) -> th.Tensor:
        network = self.network if network is None else network
        return invariance_loss(
            network(chosen_inputs.detach()), network(other_inputs.detach()), self.temperature, per_first_axis=per_first_axis
        )

    @th.no_grad()
    def after_step(self) -> None:
        for target, online in zip(self.target.parameters(), self.network.parameters()):
            target.lerp_(online, 1.0 - self.momentum)

    def modules(self) -> dict[str, nn.Module]:
        return {"critic": self.network, "critic_target": self.target}


for _name, _rule in (("relic", ReLICCritic), ("frozen", FrozenCritic), ("ema", EMACritic)):
    CRITIC_UPDATES.register_research(_name, _rule)
