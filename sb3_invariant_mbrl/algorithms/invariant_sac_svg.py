"""InvariantSACSVG: SACSVG whose world model is fit by the model-invariant trainer (Tomar et al., 2021)."""

from typing import Any

from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.sac.policies import SACPolicy

from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG
from sb3_invariant_mbrl.trainers import ModelTrainer


class InvariantSACSVG(SACSVG):
    """
    Invariant-SAC-SVG: :class:`SACSVG` with ``model_trainer="invariant"`` as the default, i.e. two dynamics
    models ``f`` and ``h`` fit by MLE plus the invariance loss (see :class:`InvariantModelTrainer`); the
    actor rolls through ``f``. Options of the trainer go in ``model_trainer_kwargs``
    (e.g. ``dict(invariance_weight=1.0, invariance="per_state")``).

    :param policy: As for :class:`SACSVG`.
    :param env: As for :class:`SACSVG`.
    :param model_trainer: How the dynamics models are fit (default: "invariant").
    :param kwargs: Every other argument of :class:`SACSVG`.
    """

    def __init__(
        self,
        policy: str | type[SACPolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        *args: Any,
        model_trainer: str | type[ModelTrainer] | ModelTrainer = "invariant",
        **kwargs: Any,
    ):
        super().__init__(policy, env, *args, model_trainer=model_trainer, **kwargs)
