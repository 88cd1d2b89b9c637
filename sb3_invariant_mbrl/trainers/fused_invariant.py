"""
Both model steps of :class:`~sb3_invariant_mbrl.trainers.invariant.InvariantModelTrainer` as one batched pass
(``fused``): the two models' rollouts, and the critic's per-model copies, stacked into batched matmuls; each model
keeps its own minibatch, loss, gradient clip and Adam moments.
"""

from typing import Any

import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.trainers.losses import invariance_loss
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics
from sb3_invariant_mbrl.world_model.stacked import StackedDynamics, StackedMLP


class FusedModelSteps:
    """
    The fused update of :class:`~sb3_invariant_mbrl.trainers.invariant.InvariantModelTrainer` (one of its bases):
    it uses the trainer's models ``model_f`` and ``model_h``, critic, critic rule, optimizer, variable draws and
    measurement (``_measure``).
    """

    def _fused_steps(self, windows: list[TransitionWindows], measure: bool) -> list[dict[str, float]]:
        """
        One gradient step of each model (and of ``g`` per model step) on its own windows, computed as one batched
        pass: the same losses as two :meth:`_model_step` calls taken from the same weights.
        """
        models = [self.model_f, self.model_h]
        x0 = th.stack([window.observations[0] for window in windows])  # (2, batch, obs_dim): f's windows, h's windows
        actions = th.stack([window.actions for window in windows])
        targets = th.stack([window.observations[1:] for window in windows])
        indices = [self.draw_variables() for _ in models]
        if self.compile_model:  # tensors, not ints, so that the compiled pass does not specialize on the variable
            indices = [th.as_tensor([index], device=self.device) if isinstance(index, int) else index for index in indices]
        # per-model copies of a trained g, so that each model step gets its own gradient on g
        critic = StackedMLP.split_copies(self.critic, len(models)) if self.critic_rule.trains_network else None
        passes = self.compiled(self._fused_pass, "invariant model losses")(x0, actions, targets, indices, critic)
        predicted, other_predicted, mle, invariance, critic_loss, critic_chosen, critic_other = passes
        if measure:
            self._measure(mle[0], invariance[0], list(self.model_f.parameters()), critic_chosen[0], critic_other[0])
        weight = 0.0 if self.n_updates < self.warmup_updates else self.weight
        losses = mle + weight * invariance
        if critic_loss is not None:
            losses = losses + critic_loss
        self._step_each(losses, models, critic)
        with th.no_grad():
            other_mle = ((other_predicted - targets) ** 2).reshape(len(models), -1).mean(dim=1)
            disagreement = ((predicted - other_predicted) ** 2).reshape(len(models), -1).mean(dim=1)
            columns = [mle, other_mle, invariance, disagreement, *([] if critic_loss is None else [critic_loss])]
            values = th.stack([column.detach() for column in columns], dim=1).tolist()
        steps = []
        for name, other_name, row in zip("fh", "hf", values):
            steps.append(
                {
                    "model_loss": row[0],
                    f"model_loss_{name}": row[0],
                    f"model_loss_{other_name}": row[1],
                    "invariance_loss": row[2],
                    "model_disagreement": row[3],
                }
            )
            if critic_loss is not None:
                steps[-1]["invariance_critic_loss"] = row[4]
        return steps

    def _fused_pass(
        self, x0: th.Tensor, actions: th.Tensor, targets: th.Tensor, indices: list[th.Tensor | int], critic: StackedMLP | None
    ) -> tuple[Any, ...]:
        """
        The batched forward pass of :meth:`_fused_steps`: both models' rollouts on their own windows, the other
        model's on the same windows (no graph), the critic on both, and the per-model loss terms.
        """
        models = [self.model_f, self.model_h]
        predicted = StackedDynamics(models).rollout(x0, actions, detach_feedback=self.detach_feedback)
        with th.no_grad():
            other_predicted = StackedDynamics(models[::-1]).rollout(x0, actions)  # h on f's windows, f on h's
            other_inputs = self._stacked_critic_inputs(other_predicted, indices)
        with th.set_grad_enabled(self.critic_rule.uses_other_graph):
            critic_other = self.critic_rule.measure(other_inputs, critic)
        chosen_inputs = self._stacked_critic_inputs(predicted, indices)
        critic_chosen = self.critic_rule.measure(chosen_inputs, critic)
        mle = ((predicted - targets) ** 2).reshape(len(models), -1).mean(dim=1)
        invariance = invariance_loss(critic_chosen, critic_other, self.temperature, per_first_axis=True)
        critic_loss = self.critic_rule.critic_loss(
            chosen_inputs, other_inputs, critic_other, network=critic, per_first_axis=True
        )
        return predicted, other_predicted, mle, invariance, critic_loss, critic_chosen, critic_other

    def _step_each(self, losses: th.Tensor, models: list[RecurrentDynamics], critic: StackedMLP | None) -> None:
        """
        One backward pass for every model's loss, then one optimizer step per model on its own gradient (and
        ``g``'s gradient from that model's loss), each clipped on its own; a model whose loss or gradient is not
        finite skips its step, as in :meth:`ModelTrainer.optimizer_step`.
        """
        self.optimizer.zero_grad(set_to_none=True)
        finite = th.isfinite(losses).tolist()
        if any(finite):
            sum(loss for loss, ok in zip(losses, finite) if ok).backward()
        gradients = [[parameter.grad for parameter in model.parameters()] for model in models]
        critic_parameters = self.critic_rule.parameters()
        for index, model in enumerate(models):
            for other, model_gradients in zip(models, gradients):
                for parameter, gradient in zip(other.parameters(), model_gradients):
                    parameter.grad = gradient if other is model else None
            if critic is not None:
                for parameter, gradient in zip(self.critic.parameters(), critic.gradients(index)):
                    parameter.grad = gradient
            if not finite[index]:
                self._skip(self.optimizer, f"non-finite model loss ({float(losses[index].detach())})")
                continue
            if self.clipped_step(self.optimizer, list(model.parameters()), critic_parameters):
                self.critic_rule.after_step()
        self.optimizer.zero_grad(set_to_none=True)

    def _stacked_critic_inputs(self, predictions: th.Tensor, indices: list[th.Tensor | int]) -> th.Tensor:
        """The critic's inputs of every model's predictions ``(K, T, batch, obs_dim)``, each with its own variables."""
        return th.stack([self.critic_inputs(prediction, index) for prediction, index in zip(predictions, indices)])
