"""
The learned world model as one object: what SACSVG, the offline commands and the test-error callback share.

:class:`WorldModel` is the package's counterpart of mbrl-lib's ``Model`` and ``ModelEnv`` together. It owns the
running observation normaliser, the dynamics trainer (any :class:`~sb3_invariant_mbrl.trainers.ModelTrainer`), the
reward and termination heads with their optimizer, and the normalisation of the training windows it draws. Its
callers speak in observations as the environment gives them; the normalised space the models work in stays inside.

It sits beside ``world_model/`` rather than in it: it composes a trainer, and ``trainers/`` already imports
``world_model/`` (whose modules stay torch modules only). The SB3-touching part, reading windows out of a
``ReplayBuffer``, stays in :mod:`sb3_invariant_mbrl.buffers`; the world model is handed a sampler of raw windows.
"""

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.evaluation import PredictionError, as_float_tensor, check_rollout_inputs, prediction_error
from sb3_invariant_mbrl.trainers import ModelTrainer
from sb3_invariant_mbrl.trainers.base import load_part_states
from sb3_invariant_mbrl.world_model.dynamics import DynamicsModel, RolloutPolicy
from sb3_invariant_mbrl.world_model.heads import RewardModel, TerminationModel
from sb3_invariant_mbrl.world_model.normalizer import RunningNormalizer

#: ``sample(batch_size) -> windows`` of observations as stored (not normalised), drawn afresh on every call.
RawWindowSampler = Callable[[int], TransitionWindows]

#: Save-file entries of the layout before :class:`WorldModel` (one entry per part) -> its ``state_dict`` keys.
LEGACY_SAVE_KEYS = {
    "obs_normalizer": "normalizer",
    "model_trainer": "trainer",
    "reward_model": "reward_model",
    "termination_model": "termination_model",
    "head_optimizer": "head_optimizer",
}


def upgrade_legacy_parameters(params: dict[str, Any]) -> dict[str, Any]:
    """
    SB3 ``params`` of a file saved before the world model was one object, with its five entries gathered into the
    one ``world_model`` entry; other files are returned unchanged (a ``horizon=0`` file keeps ``obs_normalizer``).
    """
    if "model_trainer" not in params:
        return params
    upgraded = {name: state for name, state in params.items() if name not in LEGACY_SAVE_KEYS}
    upgraded["world_model"] = {key: params[name] for name, key in LEGACY_SAVE_KEYS.items() if name in params}
    return upgraded


@dataclass
class Imagination:
    """
    A trajectory imagined from real start states under a policy, in the model's normalised space.

    :param states: ``x_0 .. x_{H-1}``, ``(H, batch, obs_dim)``; ``x_0`` is the real start state.
    :param actions: ``u_0 .. u_{H-1}``, one ``(batch, action_dim)`` tensor per state.
    :param log_probs: ``log pi(u_t | x_t)``, one ``(batch,)`` tensor per state.
    """

    states: th.Tensor
    actions: list[th.Tensor]
    log_probs: list[th.Tensor]


class WorldModelSnapshot:
    """
    Copies of a world model's dynamics models and normaliser as they were at one moment, scored later on data that
    came after (:class:`~sb3_invariant_mbrl.callbacks.ModelTestErrorCallback`).

    :param models: The dynamics models by name (copies, in eval mode).
    :param normalizer: A copy of the normaliser they were trained with.
    """

    def __init__(self, models: dict[str, DynamicsModel], normalizer: RunningNormalizer) -> None:
        self.models = models
        self.normalizer = normalizer

    def prediction_errors(
        self, windows: TransitionWindows, variables: Sequence[int] | None = None
    ) -> dict[str, PredictionError]:
        """Open-loop ``k``-step errors of every model on ``windows`` of raw observations, for ``k`` up to their length."""
        return {name: prediction_error(model, windows, self.normalizer, variables) for name, model in self.models.items()}


class WorldModel:
    """
    The learned world model: normaliser, dynamics trainer, reward and termination heads, training windows.

    - *Data*: :meth:`observe` adds real observations to the running statistics; :meth:`sample` draws training
      windows from the sampler and normalises them.
    - *Model phase*: :meth:`update` is one update of the trainer on fresh windows; :meth:`head_loss` is the loss of
      the reward (MSE) and termination (weighted BCE) heads on a batch of real transitions.
    - *Actor*: :meth:`imagine` rolls the dynamics from real states under a policy that sees observations
      (de-normalised predicted states); :meth:`reward` and :meth:`continuation` are the heads' predictions on it.
      :func:`~sb3_invariant_mbrl.algorithms.value_expansion.value_expansion` is the actor's objective on them.
    - *Scoring*: :meth:`predict` (``k`` open-loop steps in raw units), :meth:`prediction_error` and
      :meth:`snapshot` (what the callback freezes and scores later).
    - *State*: :meth:`state_dict` / :meth:`load_state_dict` hold every part (tensors only, so SB3 loads them with
      ``weights_only=True``).

    The dynamics models are whatever :class:`~sb3_invariant_mbrl.world_model.dynamics.DynamicsModel` the trainer
    fits; nothing here depends on their kind.

    :param trainer: How the dynamics model is fit; set up here for ``obs_dim`` and ``action_dim`` unless it already is.
    :param obs_dim: Size of the observation vector.
    :param action_dim: Size of the action vector.
    :param sampler: Raw training windows (see :data:`RawWindowSampler`); None for a model that is only scored.
    :param with_heads: Build the reward and termination heads (the offline fits need the dynamics only).
    :param reward_net_arch: Hidden layers of the reward head.
    :param termination_net_arch: Hidden layers of the termination head.
    :param obs_std_bounds: ``(min, max)`` clip of the running observation std.
    :param device: Torch device of every part.
    """

    def __init__(
        self,
        trainer: ModelTrainer,
        obs_dim: int,
        action_dim: int,
        sampler: RawWindowSampler | None = None,
        with_heads: bool = True,
        reward_net_arch: Sequence[int] = (512, 512),
        termination_net_arch: Sequence[int] = (512, 512),
        obs_std_bounds: tuple[float, float] = (0.1, 10.0),
        device: th.device | str = "cpu",
    ) -> None:
        self.normalizer = RunningNormalizer(obs_dim, *obs_std_bounds).to(device)
        if not trainer.is_setup:
            trainer.setup(obs_dim, action_dim, device)
        self.trainer = trainer
        self.sampler = sampler
        self.reward_model: RewardModel | None = None
        self.termination_model: TerminationModel | None = None
        self.head_optimizer: th.optim.Optimizer | None = None
        if with_heads:
            self.reward_model = RewardModel(obs_dim, action_dim, reward_net_arch).to(device)
            self.termination_model = TerminationModel(obs_dim, action_dim, termination_net_arch).to(device)
            # the heads share the dynamics model's learning rate, as in the reference
            self.head_optimizer = th.optim.Adam(
                [*self.reward_model.parameters(), *self.termination_model.parameters()], lr=trainer.learning_rate
            )

    @property
    def dynamics(self) -> DynamicsModel:
        """The dynamics model that imagination and scoring roll through (the trainer's ``rollout_model``)."""
        return self.trainer.rollout_model

    # ------------------------------------------------------------------ data

    def observe(self, observations: np.ndarray | th.Tensor) -> None:
        """Add real observations, ``(n, obs_dim)``, to the running statistics."""
        self.normalizer.update(observations)

    def normalize(self, observations: th.Tensor) -> th.Tensor:
        return self.normalizer.normalize(observations)

    def denormalize(self, states: th.Tensor) -> th.Tensor:
        return self.normalizer.denormalize(states)

    def sample(self, batch_size: int) -> TransitionWindows:
        """``batch_size`` fresh training windows from the sampler, observations normalised (what trainers fit)."""
        if self.sampler is None:
            raise ValueError("This WorldModel has no window sampler: give it one (sampler=...) to train it.")
        windows = self.sampler(batch_size)
        windows.observations = self.normalizer.normalize(windows.observations)
        return windows

    # ------------------------------------------------------------------ model phase

    def update(self) -> dict[str, float]:
        """One update of the dynamics trainer on windows it draws from :meth:`sample`; the trainer's metrics."""
        return self.trainer.update(self.sample)

    def head_loss(
        self, observations: th.Tensor, actions: th.Tensor, rewards: th.Tensor, terminated: th.Tensor
    ) -> tuple[th.Tensor, dict[str, float]]:
        """
        The reward (MSE) plus termination (weighted BCE) loss on real transitions, and both values for the log.

        :param observations: Raw observations, ``(batch, obs_dim)``.
        :param rewards: ``(batch,)``.
        :param terminated: True termination after each transition (not a time-limit truncation), ``(batch,)``.
        """
        assert self.reward_model is not None and self.termination_model is not None, "built with_heads=False"
        states = self.normalizer.normalize(observations)
        reward_loss = self.reward_model.loss(states, actions, rewards)
        termination_loss = self.termination_model.loss(states, actions, terminated)
        return reward_loss + termination_loss, {"reward_loss": reward_loss.item(), "termination_loss": termination_loss.item()}

    # ------------------------------------------------------------------ the actor's objective

    def imagine(
        self,
        observations: th.Tensor,
        first_action: th.Tensor,
        first_log_prob: th.Tensor,
        horizon: int,
        policy: RolloutPolicy,
    ) -> Imagination:
        """
        ``H = horizon`` states from the real ``observations``: the first action is given, the model rolls ``H - 1``
        steps with gradients through the predicted states, and ``policy`` chooses every later action, the last
        state's included. The policy is called on observations (predicted states de-normalised), as the actor is on
        real ones, so real and predicted states enter its network the same way.

        :param observations: Real start observations, raw, ``(batch, obs_dim)``.
        :param first_action: ``u_0``, ``(batch, action_dim)``.
        :param first_log_prob: ``log pi(u_0 | x_0)``, ``(batch,)``.
        :param horizon: ``H >= 1``.
        :param policy: ``policy(observations) -> (actions, log_probs)``, reparameterized.
        """
        normalizer = self.normalizer

        def policy_on_states(states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            return policy(normalizer.denormalize(states))

        model_steps = horizon - 1
        x0 = normalizer.normalize(observations)
        rollout = self.dynamics.rollout(x0, model_steps, actions=first_action.unsqueeze(0), policy=policy_on_states)
        actions = [first_action] + list(rollout.actions[1:])
        log_probs = [first_log_prob] + ([] if rollout.log_probs is None else list(rollout.log_probs))
        if model_steps > 0:
            last_action, last_log_prob = policy_on_states(rollout.states[-1])
            actions.append(last_action)
            log_probs.append(last_log_prob)
        return Imagination(states=rollout.states, actions=actions, log_probs=log_probs)

    def reward(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The reward head's prediction at normalised ``states``, ``(batch,)``."""
        assert self.reward_model is not None, "built with_heads=False"
        return self.reward_model(states, actions)

    def continuation(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The termination head's ``P(not terminated)`` after ``(states, actions)``, states normalised, ``(batch,)``."""
        assert self.termination_model is not None, "built with_heads=False"
        return self.termination_model.continuation_probability(states, actions)

    # ------------------------------------------------------------------ scoring

    def dynamics_models(self) -> dict[str, DynamicsModel]:
        """Every dynamics model the trainer fits, by name."""
        return self.trainer.dynamics_models()

    @th.no_grad()
    def predict(self, observations: th.Tensor | np.ndarray, actions: th.Tensor | np.ndarray) -> th.Tensor:
        """
        Open-loop prediction in raw units: ``(k + 1, batch, obs_dim)`` observations from raw ``observations``
        ``(batch, obs_dim)`` under ``actions`` ``(k, batch, action_dim)``, time first; entry 0 is the start. Tensors
        or numpy arrays; shapes that do not fit the model are refused in one line.
        """
        device = self.normalizer.mean.device
        observations = as_float_tensor("observations", observations, device)
        actions = as_float_tensor("actions", actions, device)
        check_rollout_inputs(observations, actions, self.dynamics, self.normalizer, "observations")
        x0 = self.normalizer.normalize(observations)
        return self.normalizer.denormalize(self.dynamics.rollout(x0, actions.shape[0], actions=actions).states)

    def prediction_error(self, windows: TransitionWindows, variables: Sequence[int] | None = None) -> PredictionError:
        """Open-loop ``k``-step error of the rollout model on ``windows`` of raw observations (see ``prediction_error``)."""
        return prediction_error(self.dynamics, windows, self.normalizer, variables=variables)

    def snapshot(self) -> WorldModelSnapshot:
        """Frozen copies of every dynamics model and of the normaliser, to score later on data they never saw."""
        models = {name: copy.deepcopy(model).eval() for name, model in self.dynamics_models().items()}
        return WorldModelSnapshot(models, copy.deepcopy(self.normalizer))

    # ------------------------------------------------------------------ state

    def _parts(self) -> dict[str, Any]:
        parts: dict[str, Any] = {"normalizer": self.normalizer, "trainer": self.trainer}
        if self.reward_model is not None:
            parts.update(
                reward_model=self.reward_model, termination_model=self.termination_model, head_optimizer=self.head_optimizer
            )
        return parts

    def state_dict(self) -> dict[str, Any]:
        """The state of every part by name (``normalizer``, ``trainer`` and, with heads, the heads and their optimizer)."""
        return {name: part.state_dict() for name, part in self._parts().items()}

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        """Load what :meth:`state_dict` returned; ``strict`` requires every part and no other."""
        load_part_states(type(self).__name__, self._parts(), state, strict)
