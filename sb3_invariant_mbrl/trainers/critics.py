"""
How the invariance critic ``g`` is kept and updated: one small strategy per rule, so the trainer's update
reads the same whatever the rule.

The paper's pseudocode steps ``g`` on the same KL it measures (``"literal"``, the one core rule). Measured on this
project, that collapses: a ``g`` that maps every prediction to one direction makes the cosine matrix constant, hence
the KL zero, and the invariance gradient on the model falls to about 1e-6 of the MLE gradient within a few hundred
updates. The rules that keep ``g`` informative (``"relic"``, ``"frozen"``, ``"ema"``) are on the research shelf,
:mod:`sb3_invariant_mbrl.research.critics`, and their names work here too (:data:`CRITIC_UPDATES`).
"""

from abc import ABC
from collections.abc import Callable
from typing import ClassVar

import torch as th
from torch import nn

from sb3_invariant_mbrl.registry import Registry, moved_to_research

#: A critic network, or a stand-in that applies per-model copies of it (``StackedMLP``): inputs to vectors.
CriticNetwork = Callable[[th.Tensor], th.Tensor]


class InvarianceCritic(ABC):  # noqa: B024 (abstract by intent: a rule subclasses it)
    """
    The critic ``g`` of the invariance term and its update rule.

    :param network: The critic network, ``[z_i, one_hot(i)]`` (or a whole state) to a vector.
    :param temperature: Divides the similarities in the critic's own loss (as in the invariance loss).
    """

    #: Whether ``g``'s parameters take gradient steps.
    trains_network: ClassVar[bool] = True
    #: Whether :meth:`critic_loss` backpropagates through ``other_measured`` (else it is computed without a graph).
    uses_other_graph: ClassVar[bool] = False
    #: Whether the rule takes the trainer's ``critic_momentum`` (as ``momentum``).
    takes_momentum: ClassVar[bool] = False

    def __init__(self, network: nn.Module, temperature: float = 1.0) -> None:
        self.network = network
        self.temperature = temperature

    def measure(self, inputs: th.Tensor, network: CriticNetwork | None = None) -> th.Tensor:
        """
        The vectors the invariance KL compares; gradients flow through them to the model's predictions.

        :param network: What applies ``g`` (default: :attr:`network`); the batched pass of both models gives
            per-model copies of it here, so each model step gets its own gradient on ``g``.
        """
        return (self.network if network is None else network)(inputs)

    def parameters(self) -> list[nn.Parameter]:
        """The parameters the trainer steps (none for a frozen critic)."""
        return list(self.network.parameters()) if self.trains_network else []

    def critic_loss(
        self,
        chosen_inputs: th.Tensor,
        other_inputs: th.Tensor,
        other_measured: th.Tensor,
        network: CriticNetwork | None = None,
        per_first_axis: bool = False,
    ) -> th.Tensor | None:
        """
        A loss that trains ``g`` only, on detached critic inputs of the two models, besides the gradient the
        invariance term itself gives ``g`` through :meth:`measure`; None when the rule has none.

        :param other_measured: :meth:`measure` of ``other_inputs``, computed with gradients on ``g``'s
            parameters (the other model's predictions are constants), so rules can reuse it.
        :param network: As for :meth:`measure`.
        :param per_first_axis: One loss per entry of the first axis (one per model of the batched pass).
        """
        return None

    def after_step(self) -> None:  # noqa: B027 (a hook; most rules need none)
        """Called after every optimizer step (the EMA rule moves its average here)."""

    def modules(self) -> dict[str, nn.Module]:
        """Every module whose state must be saved, by name."""
        return {"critic": self.network}


class LiteralCritic(InvarianceCritic):
    """The paper's pseudocode: ``g`` is stepped by the invariance KL alone (``update(f, h, g)``). Collapses."""


#: Names accepted by ``InvariantModelTrainer(critic_update=...)``: the paper's; the research shelf's are found too.
CRITIC_UPDATES: Registry[type[InvarianceCritic]] = Registry(
    "critic_update", {"literal": LiteralCritic}, research=("relic", "frozen", "ema")
)

#: The rules that moved to the research shelf, for old imports.
__getattr__ = moved_to_research(
    __name__, dict.fromkeys(("ReLICCritic", "FrozenCritic", "EMACritic"), "sb3_invariant_mbrl.research.critics")
)
