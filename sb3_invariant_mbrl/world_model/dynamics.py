"""The recurrent delta dynamics model of SAC-SVG: ``x_{t+1} = x_t + dec(GRU(enc([x_t, u_t]), h_t))``."""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch as th
from torch import nn

from sb3_invariant_mbrl.world_model.mlp import build_mlp, concat_state_action, orthogonal_init_

#: ``policy(states) -> (actions, log_probs)``: how a rollout picks actions when none are given.
RolloutPolicy = Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]]


@dataclass
class Rollout:
    """
    The result of stepping a dynamics model ``horizon`` times.

    :param states: Predicted (normalized) states, ``(horizon + 1, batch, obs_dim)``; ``states[0]`` is ``x0``.
    :param actions: Actions taken, ``(horizon, batch, action_dim)``.
    :param log_probs: Log-probabilities of the actions when a policy chose them, ``(horizon, batch)``, else None.
    """

    states: th.Tensor
    actions: th.Tensor
    log_probs: th.Tensor | None = None


class DynamicsModel(nn.Module):
    """
    A world model's dynamics on normalized observations: anything that steps ``(x_t, u_t, h_t) -> (x_{t+1}, h_{t+1})``.

    A subclass implements :meth:`initial_hidden` and :meth:`step` and sets ``obs_dim`` and ``action_dim``; :meth:`rollout`,
    the one way anything steps a model, is shared. The value expansion, the test-error callback and the offline
    commands see only this interface, so every dynamics model plugs in unchanged. ``hidden`` is whatever state the
    model carries between steps (a GRU state; an empty tensor for a memoryless model).
    """

    obs_dim: int
    action_dim: int

    def initial_hidden(self, batch_size: int) -> th.Tensor:
        """The state every rollout starts from, for ``batch_size`` rollouts."""
        raise NotImplementedError

    def step(self, states: th.Tensor, actions: th.Tensor, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """One model step: ``(x_t, u_t, h_t) -> (x_{t+1}, h_{t+1})``."""
        raise NotImplementedError

    def rollout(
        self,
        x0: th.Tensor,
        horizon: int,
        actions: th.Tensor | None = None,
        policy: RolloutPolicy | None = None,
        detach_feedback: bool = False,
    ) -> Rollout:
        """
        Step the model ``horizon`` times from ``x0``. This is the only way anything steps a dynamics model:
        the trainers (given actions), the actor objective (actions from a policy) and the model-error
        measurements all call it.

        :param x0: Normalized start states, ``(batch, obs_dim)``.
        :param horizon: Number of model steps.
        :param actions: Actions to apply open-loop, ``(k, batch, action_dim)``. With ``k < horizon`` the
            remaining steps take their action from ``policy``.
        :param policy: Called on each predicted state to choose the action for steps not covered by ``actions``;
            the rollout's ``log_probs`` then hold one entry per such step.
        :param detach_feedback: Feed the next step a detached copy of the predicted state, so gradients flow
            through the GRU state only (the reference's model training).
        """
        n_given = 0 if actions is None else actions.shape[0]
        if policy is None and n_given < horizon:
            raise ValueError(f"rollout() needs {horizon} actions along the first axis or a policy, got {n_given} actions.")
        hidden = self.initial_hidden(x0.shape[0])
        states, taken, log_probs = [x0], [], []
        current = x0
        for t in range(horizon):
            if t < n_given:
                action = actions[t]  # type: ignore[index]
            else:
                action, log_prob = policy(current)  # type: ignore[misc]
                log_probs.append(log_prob)
            feed = current.detach() if detach_feedback else current
            current, hidden = self.step(feed, action, hidden)
            states.append(current)
            taken.append(action)
        empty_actions = x0.new_zeros((0, x0.shape[0], self.action_dim))
        return Rollout(
            states=th.stack(states),
            actions=th.stack(taken) if taken else empty_actions,
            log_probs=th.stack(log_probs) if log_probs else None,
        )


class RecurrentDynamics(DynamicsModel):
    """
    Deterministic recurrent dynamics on normalized observations, predicting state deltas.

    An MLP encoder lifts ``[x_t, u_t]``, a multi-layer GRU carries a hidden state that starts at zero at
    every rollout, and a decoder (one linear layer by default, as in the SAC-SVG reference) maps the GRU
    output to ``x_{t+1} - x_t``.

    :param obs_dim: Size of the observation vector.
    :param action_dim: Size of the action vector.
    :param encoder_hidden: Hidden widths of the encoder MLP (reference: ``(512, 512)``).
    :param latent_dim: Output width of the encoder, the GRU's input (reference: 512).
    :param gru_hidden: Width of the GRU (reference: 512).
    :param gru_layers: Number of stacked GRU layers (reference: 2).
    :param decoder_hidden: Hidden widths of the decoder; ``()`` is the reference's linear decoder, while the
        paper's Table 3 lists two hidden decoder layers of 512, i.e. ``(512, 512)``.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        encoder_hidden: Sequence[int] = (512, 512),
        latent_dim: int = 512,
        gru_hidden: int = 512,
        gru_layers: int = 2,
        decoder_hidden: Sequence[int] = (),
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.gru_layers = gru_layers
        self.gru_hidden = gru_hidden
        self.encoder = nn.Sequential(build_mlp(obs_dim + action_dim, encoder_hidden, latent_dim), nn.ReLU())
        self.gru = nn.GRU(latent_dim, gru_hidden, num_layers=gru_layers)
        self.decoder = build_mlp(gru_hidden, decoder_hidden, obs_dim)
        orthogonal_init_(self)

    def initial_hidden(self, batch_size: int) -> th.Tensor:
        """The zero GRU state every rollout starts from, ``(gru_layers, batch, gru_hidden)``."""
        weight = self.decoder[0].weight
        return th.zeros(self.gru_layers, batch_size, self.gru_hidden, device=weight.device, dtype=weight.dtype)

    def step(self, states: th.Tensor, actions: th.Tensor, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """One model step: ``(x_t, u_t, h_t) -> (x_{t+1}, h_{t+1})``."""
        latent = self.encoder(concat_state_action(states, actions))
        output, hidden = self.gru(latent.unsqueeze(0), hidden)
        return states + self.decoder(output.squeeze(0)), hidden
