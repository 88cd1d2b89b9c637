"""InvariantSACSVG: SACSVG whose world model is fit by the model-invariant trainer (Tomar et al., 2021)."""

from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG


class InvariantSACSVG(SACSVG):
    """
    Invariant-SAC-SVG: :class:`SACSVG` with ``model_trainer="invariant"`` as the default, i.e. two dynamics
    models ``f`` and ``h`` fit by MLE plus the invariance loss (see :class:`InvariantModelTrainer`); the
    actor rolls through ``f``. Options of the trainer go in ``model_trainer_kwargs``
    (e.g. ``dict(invariance_weight=1.0, invariance="per_state")``).

    **What it pays for.** The invariant trainer costs 2.8x MLE's time per model update at the paper's sizes (2.5x
    SACSVG-H3's time per env step with the CPU preset on HalfCheetah-v4, ``benchmarks/results/timing.md``), and its
    invariance term was measured inert with the pseudocode's critic. Whether it buys a better policy is what issue
    39's 10-seed evidence decides (``docs/evidence.md``, against SACSVG and against the same agent with
    ``invariance_weight=0``); until then :class:`SACSVG` (``model_trainer="mle"``) is the cheaper choice.

    Its constructor is :class:`SACSVG`'s (every argument documented there): ``model_trainer=None``, the default,
    stands for :attr:`default_model_trainer`, ``"invariant"``.
    """

    default_model_trainer = "invariant"
