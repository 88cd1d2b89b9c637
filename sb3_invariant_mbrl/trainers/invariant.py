"""The model-invariant trainer of Tomar et al. (2021): two dynamics models made invariant to each other."""

from collections.abc import Sequence
from typing import Any

import torch as th
from torch import nn

from sb3_invariant_mbrl.trainers.base import ModelTrainer, WindowSampler
from sb3_invariant_mbrl.trainers.losses import invariance_loss, multistep_mse, variable_critic_input
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from sb3_invariant_mbrl.world_model.mlp import build_mlp

INVARIANCE_MODES = ("per_variable", "per_state")
INVARIANCE_STEPS = ("all", "last", "first")


class InvariantModelTrainer(ModelTrainer):
    """
    Fits two independently initialized recurrent dynamics models ``f`` and ``h`` (paper Section 6 and the
    appendix pseudocode). Every update draws one of them at random; it alone takes a step, on
    ``L = multi-step MSE on its own freshly sampled windows + invariance_weight * invariance_loss``, where the
    invariance term compares, through the critic ``g``, its predictions of one randomly drawn state variable
    with those of the other model on the same windows (the other side is a constant). The critic ``g`` is
    stepped with it; the other model is left untouched, so each model's MLE term sees its own minibatches.

    :param invariance_weight: Weight ``lambda`` of the invariance term (the paper gives none: 1).
    :param critic_hidden: Hidden widths of the critic ``g`` (paper, Table 3: one hidden layer of 512).
    :param critic_output_dim: Output width of ``g``, the vectors whose cosine similarities are compared. The
        paper does not give it; 128 is the projection width of SimCLR, whose critic the paper borrows.
    :param invariance: ``"per_variable"`` (the paper): ``g`` sees ``[z_i, one_hot(i)]`` for one state variable
        ``i`` drawn per update; ``"per_state"`` (the appendix ablation): ``g`` sees the whole predicted state.
    :param invariance_steps: Which predicted steps of the multi-step rollout the invariance term covers:
        ``"all"`` (default, the mean over every predicted step), ``"last"`` or ``"first"``. The paper's model is
        one-step; for a recurrent model the notes take it on every step.
    :param rollout_model: ``"f"`` or ``"h"``: the model the actor rolls through. The paper does not say; the
        two are interchangeable by construction, so ``"f"``.
    :param detach_feedback: As in :class:`MLEModelTrainer` (default True, the reference's choice); applies
        to the MLE and the invariance term alike, both computed on the same rollout of the chosen model.
    :param kwargs: See :class:`ModelTrainer` (sizes, learning rate, batch size, gradient clip).

    One Adam optimizer holds ``f``, ``h`` and ``g`` (the pseudocode's ``update(f, h, g)``): the model not
    chosen has no gradient, so Adam leaves its weights and moments untouched. The chosen model and ``g``
    share one gradient-norm clip. The metrics ``model_loss_f`` and ``model_loss_h`` are both measured, before
    the step, on the windows of this update: the chosen model's own minibatch, which the other model must
    predict anyway for the invariance term, so it costs nothing and is a batch it was not stepped on.
    """

    def __init__(
        self,
        invariance_weight: float = 1.0,
        critic_hidden: Sequence[int] = (512,),
        critic_output_dim: int = 128,
        invariance: str = "per_variable",
        invariance_steps: str = "all",
        rollout_model: str = "f",
        detach_feedback: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        for name, value, allowed in (
            ("invariance", invariance, INVARIANCE_MODES),
            ("invariance_steps", invariance_steps, INVARIANCE_STEPS),
            ("rollout_model", rollout_model, ("f", "h")),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}.")
        self.invariance_weight = invariance_weight
        self.critic_hidden = tuple(critic_hidden)
        self.critic_output_dim = critic_output_dim
        self.invariance = invariance
        self.invariance_steps = invariance_steps
        self.rollout_model_name = rollout_model
        self.detach_feedback = detach_feedback

    @property
    def critic_input_dim(self) -> int:
        return self.obs_dim if self.invariance == "per_state" else 1 + self.obs_dim

    def _build(self) -> None:
        self.model_f = self.make_dynamics()
        self.model_h = self.make_dynamics()
        self.critic = build_mlp(self.critic_input_dim, self.critic_hidden, self.critic_output_dim).to(self.device)
        self.optimizer = self.make_optimizer([*self.model_f.parameters(), *self.model_h.parameters(), *self.critic.parameters()])

    @property
    def rollout_model(self) -> RecurrentDynamics:
        return self.model_f if self.rollout_model_name == "f" else self.model_h

    def components(self) -> dict[str, nn.Module | th.optim.Optimizer]:
        return {"model_f": self.model_f, "model_h": self.model_h, "critic": self.critic, "optimizer": self.optimizer}

    def critic_inputs(self, predictions: th.Tensor, index: int) -> th.Tensor:
        """The critic's input for predicted states ``(..., obs_dim)``; ``index`` is ignored per state."""
        return predictions if self.invariance == "per_state" else variable_critic_input(predictions, index)

    def invariance_window(self, predictions: th.Tensor) -> th.Tensor:
        """The predicted steps ``(T, batch, obs_dim)`` the invariance term covers (see ``invariance_steps``)."""
        if self.invariance_steps == "first":
            return predictions[:1]
        if self.invariance_steps == "last":
            return predictions[-1:]
        return predictions

    def update(self, sample: WindowSampler) -> dict[str, float]:
        chose_f = bool(th.randint(2, ()).item() == 0)
        chosen, other = (self.model_f, self.model_h) if chose_f else (self.model_h, self.model_f)
        index = int(th.randint(self.obs_dim, ()).item())
        windows = sample(self.batch_size)
        x0, horizon, actions = windows.observations[0], windows.length, windows.actions
        predicted = chosen.rollout(x0, horizon, actions=actions, detach_feedback=self.detach_feedback).states[1:]
        with th.no_grad():
            other_predicted = other.rollout(x0, horizon, actions=actions).states[1:]
            critic_other = self.critic(self.critic_inputs(self.invariance_window(other_predicted), index))
        critic_chosen = self.critic(self.critic_inputs(self.invariance_window(predicted), index))
        mle = multistep_mse(predicted, windows.observations[1:])
        invariance = invariance_loss(critic_chosen, critic_other)
        parameters = [*chosen.parameters(), *self.critic.parameters()]
        self.optimizer_step(mle + self.invariance_weight * invariance, self.optimizer, parameters)
        with th.no_grad():
            other_mle = multistep_mse(other_predicted, windows.observations[1:]).item()
            disagreement = ((predicted - other_predicted) ** 2).mean().item()
        loss_f, loss_h = (mle.item(), other_mle) if chose_f else (other_mle, mle.item())
        return {
            "model_loss": mle.item(),
            "model_loss_f": loss_f,
            "model_loss_h": loss_h,
            "invariance_loss": invariance.item(),
            "model_disagreement": disagreement,
        }
