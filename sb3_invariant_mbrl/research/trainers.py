"""
The research shelf's trainers (``model_trainer=``), registered into :data:`~sb3_invariant_mbrl.trainers.TRAINERS`
on import: the invariant trainer's variants that lost in the measurements, kept to reproduce the paper's pseudocode and
the experiments that name them.

- ``"invariant_literal"``: the appendix pseudocode in full (:data:`LITERAL_OPTIONS`); its term is inert (the critic
  collapses).
- ``"invariant_living"``: a critic that stays informative and a term weighted to the MLE gradient
  (:data:`LIVING_OPTIONS`); worse than MLE at every data size measured.

The measurements behind each verdict: ``research/``. The dense factored model, ``"factored"``, was here and is a core
trainer now (:class:`~sb3_invariant_mbrl.trainers.causal.FactoredModelTrainer`); its old path here still works.
"""

from typing import Any

from sb3_invariant_mbrl.trainers import TRAINERS
from sb3_invariant_mbrl.trainers.causal import FactoredModelTrainer as FactoredModelTrainer  # moved to the core: the old path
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


for _name, _trainer in (
    ("invariant_literal", LiteralInvariantModelTrainer),
    ("invariant_living", LivingInvariantModelTrainer),
):
    TRAINERS.register_research(_name, _trainer)
