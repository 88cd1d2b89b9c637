"""
The research shelf's trainers (``model_trainer=``), registered into :data:`~sb3_invariant_mbrl.trainers.TRAINERS`
on import: the invariant trainer's variants that lost in the measurements, kept to reproduce the paper's pseudocode and
the experiments that name them, and the causal trainer's dense control.

- ``"invariant_literal"``: the appendix pseudocode in full (:data:`LITERAL_OPTIONS`); its term is inert (the critic
  collapses).
- ``"invariant_living"``: a critic that stays informative and a term weighted to the MLE gradient
  (:data:`LIVING_OPTIONS`); worse than MLE at every data size measured.
- ``"factored"``: the causal trainer's factored model with every edge (``discovery="dense"``), the control that tells
  the mask's effect from the architecture's.

The measurements behind each verdict: ``research/``.
"""

from typing import Any

from sb3_invariant_mbrl.trainers import TRAINERS
from sb3_invariant_mbrl.trainers.causal import CausalModelTrainer
from sb3_invariant_mbrl.trainers.invariant import InvariantModelTrainer

#: The appendix pseudocode, option by option: what ``"invariant_literal"`` fixes, to reproduce the paper.
LITERAL_OPTIONS: dict[str, Any] = dict(
    critic_update="literal",
    temperature=1.0,
    target_grad_ratio=None,
    invariance_weight=1.0,
    warmup_updates=0,
    variables="random",
    update_models="random",
)


#: What ``"invariant_living"`` fixes: a fixed random critic, temperature 0.1, the weight chosen so that the term's
#: gradient equals the MLE gradient, 4 variables per step (how it was chosen and what it does: research/).
LIVING_OPTIONS: dict[str, Any] = dict(critic_update="frozen", temperature=0.1, target_grad_ratio=1.0, variables=4)


class LiteralInvariantModelTrainer(InvariantModelTrainer):
    """
    The appendix pseudocode as written (``model_trainer="invariant_literal"``), to reproduce the paper: the
    options of :data:`LITERAL_OPTIONS` (critic stepped by the KL alone, no temperature, ``lambda = 1``, one random
    variable and one random model per update). Other options may still be given.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**{**LITERAL_OPTIONS, **kwargs})


class LivingInvariantModelTrainer(InvariantModelTrainer):
    """
    The invariant trainer with :data:`LIVING_OPTIONS` (``model_trainer="invariant_living"``: a frozen random
    critic, temperature 0.1, the weight matched to the MLE gradient, 4 variables per step), so that experiments
    and yml files can name it. Other options may still be given.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**{**LIVING_OPTIONS, **kwargs})


class FactoredModelTrainer(CausalModelTrainer):
    """
    The factored world model with every edge (``model_trainer="factored"``): one small network per state variable
    reading the whole ``[state, action]``, fit by multi-step MSE; memoryless, unlike the GRU model of ``"mle"``. It is
    :class:`CausalModelTrainer` with ``discovery="dense"`` (every option of that trainer is taken). The control of the
    causal trainer's measurements (``docs/causal_model.md``).
    """

    def __init__(self, discovery: str = "dense", **kwargs: Any) -> None:
        super().__init__(discovery=discovery, **kwargs)


for _name, _trainer in (
    ("invariant_literal", LiteralInvariantModelTrainer),
    ("invariant_living", LivingInvariantModelTrainer),
    ("factored", FactoredModelTrainer),
):
    TRAINERS.register_research(_name, _trainer)
