"""InvariantSACSVG: SACSVG whose world model is fit by the model-invariant trainer (Tomar et al., 2021)."""

from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG
from sb3_invariant_mbrl.algorithms.signatures import with_default_model_trainer


class InvariantSACSVG(SACSVG):
    """
    Invariant-SAC-SVG: :class:`SACSVG` with ``model_trainer="invariant"`` as the default, i.e. two dynamics
    models ``f`` and ``h`` fit by MLE plus the invariance loss (see :class:`InvariantModelTrainer`); the
    actor rolls through ``f``. Options of the trainer go in ``model_trainer_kwargs``
    (e.g. ``dict(invariance_weight=1.0, invariance="per_state")``).

    Its constructor is :class:`SACSVG`'s (every argument documented there), with ``model_trainer="invariant"``
    as the default.
    """

    __init__ = with_default_model_trainer(SACSVG.__init__, "invariant")
