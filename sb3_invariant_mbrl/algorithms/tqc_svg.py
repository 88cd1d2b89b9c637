"""TQCSVG: sb3-contrib's TQC with SAC-SVG's learned world model and value expansion for the actor."""

from typing import Any, ClassVar

import torch as th
from sb3_contrib import TQC
from sb3_contrib.common.utils import quantile_huber_loss
from sb3_contrib.tqc.policies import TQCPolicy
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_invariant_mbrl.algorithms.presets import TQC_SVG_PRESETS, TRAINER_PRESETS
from sb3_invariant_mbrl.algorithms.world_model_mixin import WorldModelMixin, with_default_model_trainer


class TQCSVG(WorldModelMixin, TQC):
    """
    TQC-SVG(H): TQC (truncated quantile critics, Kuznetsov et al., 2020) whose actor maximizes SAC-SVG's value
    expansion through a learned world model.

    The critic is TQC's, trained exactly as sb3-contrib trains it (quantile Huber loss against the pooled target
    quantiles with the top ``top_quantiles_to_drop_per_net`` of each critic dropped). The actor's objective is
    TQC's: ``alpha * log pi(u|x) - Q(x, u)`` with ``Q`` the mean over all quantiles of all critics (no
    truncation, as in sb3-contrib's actor loss); in the value expansion that mean is the terminal value
    ``R_{H-1}`` after ``H - 1`` model steps. With ``horizon=0`` the algorithm is sb3-contrib's TQC (same losses
    and parameters on the same batch); the world model, trainers, reward and termination models, normaliser,
    presets, cost warning and every other world-model argument are SACSVG's (see :class:`SACSVG` for them).

    Presets (``preset=``): SACSVG's tables, with TQC's quantile critics in ``policy_kwargs``:

    - ``"paper"`` (default): SAC-SVG's paper sizes (actor and critics 4 x 512, GRU model 512 x 2, batch 1024,
      4 model updates per step, ``learning_rate=1e-4``, ``ent_coef="auto_0.1"``), 2 critics of 25 quantiles.
      There is no TQC-SVG paper: the model-based half keeps the SAC-SVG paper's settings.
    - ``"cpu"``: SACSVG's CPU preset (actor and critics 2 x 128, a 64-wide 1-layer GRU model, one model update
      per step, batch 256, ``learning_rate=3e-4``, ``ent_coef="auto"``, value expansion after 2000 steps),
      2 critics of 25 quantiles.

    In both, 2 critics of 25 quantiles and 2 dropped per critic are sb3-contrib's TQC defaults and rl-zoo3's
    HalfCheetah settings; the TQC paper's 5 critics would more than double the critic's cost per step.

    :param policy: "MlpPolicy" or a ``TQCPolicy`` class; ``TQCSVG("Pendulum-v1")`` takes the env id alone.
    :param env: The environment (a Gymnasium env, a VecEnv or a registered id).
    :param top_quantiles_to_drop_per_net: Quantiles dropped from the top of each critic in the critic's target
        (TQC's; 2). Must leave at least one target quantile.
    :param kwargs: Every argument of :class:`SACSVG` (the world model's and SAC's, ``n_quantiles`` and
        ``n_critics`` in ``policy_kwargs``), with the same defaults and checks. ``n_steps`` must stay 1 with a
        world model.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": TQCPolicy}
    policy: TQCPolicy
    presets: ClassVar[dict[str, dict[str, Any]]] = TQC_SVG_PRESETS
    trainer_presets: ClassVar[dict[str, dict[str, dict[str, Any]]]] = TRAINER_PRESETS
    base_name: ClassVar[str] = "TQC"

    def __init__(
        self,
        policy: str | type[TQCPolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        *args: Any,
        top_quantiles_to_drop_per_net: int = 2,
        **kwargs: Any,
    ):
        if (
            isinstance(top_quantiles_to_drop_per_net, bool)
            or not isinstance(top_quantiles_to_drop_per_net, int)
            or top_quantiles_to_drop_per_net < 0
        ):
            raise ValueError(f"top_quantiles_to_drop_per_net must be an integer >= 0, got {top_quantiles_to_drop_per_net!r}.")
        super().__init__(policy, env, *args, top_quantiles_to_drop_per_net=top_quantiles_to_drop_per_net, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.critic.n_quantiles <= self.top_quantiles_to_drop_per_net:
            raise ValueError(
                f"top_quantiles_to_drop_per_net={self.top_quantiles_to_drop_per_net} drops every one of the critic's "
                f"{self.critic.n_quantiles} quantiles (policy_kwargs n_quantiles): use fewer dropped quantiles or more "
                "quantiles."
            )

    def _critic_loss(self, replay_data: Any, ent_coef: th.Tensor) -> th.Tensor:
        """TQC's quantile Huber loss against the truncated target quantiles, exactly as sb3-contrib computes it."""
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        batch_size = replay_data.rewards.shape[0]
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
            next_quantiles = self.critic_target(replay_data.next_observations, next_actions)  # batch x nets x quantiles
            n_target_quantiles = self.critic.quantiles_total - self.top_quantiles_to_drop_per_net * self.critic.n_critics
            next_quantiles, _ = th.sort(next_quantiles.reshape(batch_size, -1))
            next_quantiles = next_quantiles[:, :n_target_quantiles]
            target_quantiles = next_quantiles - ent_coef * next_log_prob.reshape(-1, 1)
            target_quantiles = replay_data.rewards + (1 - replay_data.dones) * discounts * target_quantiles
            target_quantiles.unsqueeze_(dim=1)  # broadcast over the critics
        current_quantiles = self.critic(replay_data.observations, replay_data.actions)
        return quantile_huber_loss(current_quantiles, target_quantiles, sum_over_quantiles=False)

    def _actor_q_value(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The mean over all quantiles of all critics, ``(batch, 1)``, as in sb3-contrib's TQC actor loss."""
        return self.critic(observations, actions).mean(dim=2).mean(dim=1, keepdim=True)


class InvariantTQCSVG(TQCSVG):
    """
    Invariant-TQC-SVG: :class:`TQCSVG` whose dynamics models are fit by the model-invariant trainer (Tomar et
    al., 2021), i.e. ``model_trainer="invariant"`` by default, as :class:`InvariantSACSVG` is to SACSVG.

    Its constructor is :class:`TQCSVG`'s, with ``model_trainer="invariant"`` as the default; options of the
    trainer go in ``model_trainer_kwargs`` (e.g. ``dict(invariance_weight=1.0)``).
    """

    __init__ = with_default_model_trainer(TQCSVG.__init__, "invariant")
