"""The standard maximum-likelihood (multi-step MSE) model trainer of SAC-SVG."""

from typing import Any

import torch as th
from torch import nn

from sb3_invariant_mbrl.trainers.base import ModelTrainer, WindowSampler
from sb3_invariant_mbrl.trainers.losses import multistep_mse
from sb3_invariant_mbrl.world_model.dynamics import RecurrentDynamics


class MLEModelTrainer(ModelTrainer):
    """
    Fits one recurrent dynamics model by multi-step MSE: from the real ``x_0`` and the real actions of a
    window, roll the model open-loop and regress every predicted state on the real one.

    :param detach_feedback: Feed each step a detached copy of the previous prediction, so gradients reach
        earlier steps only through the GRU state (the reference's choice, default); False backpropagates
        through the predicted states too.
    :param kwargs: See :class:`ModelTrainer` (sizes, learning rate, batch size, gradient clip).
    """

    def __init__(self, detach_feedback: bool = True, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.detach_feedback = detach_feedback

    def _build(self) -> None:
        self.model = self.make_dynamics()
        self.optimizer = self.make_optimizer(self.model.parameters())

    @property
    def rollout_model(self) -> RecurrentDynamics:
        return self.model

    def components(self) -> dict[str, nn.Module | th.optim.Optimizer]:
        return {"model": self.model, "optimizer": self.optimizer}

    def model_loss(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The multi-step MSE of the open-loop rollout from ``observations[0]`` under ``actions`` (one window batch)."""
        rollout = self.model.rollout(observations[0], actions.shape[0], actions=actions, detach_feedback=self.detach_feedback)
        return multistep_mse(rollout.states[1:], observations[1:])

    def update(self, sample: WindowSampler) -> dict[str, float]:
        windows = sample(self.batch_size)
        loss = self.compiled(self.model_loss, "model loss")(windows.observations, windows.actions)
        self.optimizer_step(loss, self.optimizer, list(self.model.parameters()))
        return {"model_loss": loss.item()}
