"""Reward and termination models: MLPs on ``[x_t, u_t]`` (normalized state, action in [-1, 1])."""

from collections.abc import Sequence

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_invariant_mbrl.world_model.mlp import build_mlp, concat_state_action, orthogonal_init_


class StateActionHead(nn.Module):
    """An MLP ``[x, u] -> scalar``, the shape shared by the reward and the termination model."""

    def __init__(self, obs_dim: int, action_dim: int, net_arch: Sequence[int] = (512, 512)) -> None:
        super().__init__()
        self.net = build_mlp(obs_dim + action_dim, net_arch, 1)
        orthogonal_init_(self)

    def forward(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.net(concat_state_action(states, actions)).squeeze(-1)


class RewardModel(StateActionHead):
    """Predicts the (raw, unnormalized) reward ``r_t`` of taking ``u_t`` in ``x_t``; fit by MSE."""

    def loss(self, states: th.Tensor, actions: th.Tensor, rewards: th.Tensor) -> th.Tensor:
        return F.mse_loss(self(states, actions), rewards)


class TerminationModel(StateActionHead):
    """
    Predicts the logit of true termination (not time-limit truncation) after taking ``u_t`` in ``x_t``;
    fit by binary cross-entropy with ``pos_weight = #not-terminated / #terminated`` in the batch (1 when the
    batch has no terminal transition), as the SAC-SVG reference.
    """

    def loss(self, states: th.Tensor, actions: th.Tensor, terminated: th.Tensor) -> th.Tensor:
        n_terminal = terminated.sum()
        pos_weight = th.where(
            n_terminal > 0, (terminated.numel() - n_terminal) / n_terminal.clamp(min=1), th.ones_like(n_terminal)
        )
        return F.binary_cross_entropy_with_logits(self(states, actions), terminated, pos_weight=pos_weight)

    def continuation_probability(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``P(not terminated)`` after the transition."""
        return th.sigmoid(-self(states, actions))
