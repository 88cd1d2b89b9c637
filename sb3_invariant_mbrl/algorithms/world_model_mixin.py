"""
The SB3 side of SAC-SVG, shared by :class:`SACSVG` (on SB3's SAC) and :class:`TQCSVG` (on sb3-contrib's TQC).

:class:`WorldModelMixin` goes before the SB3 algorithm in the bases (``class SACSVG(WorldModelMixin, SAC)``). It
owns the constructor's checks and world-model arguments, builds the one
:class:`~sb3_invariant_mbrl.learned_world_model.WorldModel` (normaliser, trainer, heads, windows) from them, and runs
the ``train()`` phases through it, the VecNormalize refusal and ``set_env``. Its bases add the rest of the SB3 side:
``learn()``'s defaults, cost estimate and episode-break marks (:class:`~sb3_invariant_mbrl.algorithms.learning.LearnMixin`),
``load`` and the saved state (:class:`~sb3_invariant_mbrl.algorithms.saving.SaveLoadMixin`). The algorithm supplies
its explicit constructor signature (SB3's style: every argument by name, documented; those a preset sets default to
``FROM_PRESET``), which hands every argument on to :meth:`WorldModelMixin.__init__`, and four things:

- ``_critic_loss(replay_data, ent_coef)``: its critic loss on a real batch, exactly as its SB3 class computes it;
- ``_critic_member_values(observations, actions)``: the value of each member of its critic ensemble, ``(batch, k)``
  (SAC: each Q-network; TQC: each critic's mean quantile), what the expansion's trust rules compare;
- ``_combine_critic_members(members)``: the value its actor maximizes from them, ``(batch, 1)`` (SAC: the min of
  the two Q-values; TQC: their mean, the mean of all quantiles of all critics). ``_actor_q_value`` is the two
  together: the actor's objective before value expansion starts and the terminal value of the expansion;
- ``base_name``, the SB3 algorithm that ``horizon=0`` reproduces (for messages), and its ``presets`` tables.
"""

import copy
import warnings
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from sb3_invariant_mbrl.algorithms.arguments import (
    check_buffer_holds_a_window,
    check_expansion_trust,
    check_no_observation_normalization,
    check_world_model_arguments,
)
from sb3_invariant_mbrl.algorithms.entropy import TargetEntropySchedule, parse_target_entropy
from sb3_invariant_mbrl.algorithms.environment import check_horizon_and_replay_options, check_spaces, resolve_policy_and_env
from sb3_invariant_mbrl.algorithms.expansion_trust import make_expansion_trust
from sb3_invariant_mbrl.algorithms.learning import LearnMixin
from sb3_invariant_mbrl.algorithms.policies import NormalizedFlattenExtractor
from sb3_invariant_mbrl.algorithms.presets import apply_preset
from sb3_invariant_mbrl.algorithms.saving import SaveLoadMixin
from sb3_invariant_mbrl.algorithms.value_expansion import DIAGNOSTICS, sac_actor_loss, value_expansion
from sb3_invariant_mbrl.buffers import (
    TransitionWindows,
    all_window_starts,
    chronological_size,
    gather_windows,
    sample_windows,
)
from sb3_invariant_mbrl.compilation import compile_algorithm
from sb3_invariant_mbrl.evaluation import evenly_spaced
from sb3_invariant_mbrl.learned_world_model import WorldModel
from sb3_invariant_mbrl.timing import PhaseTimer
from sb3_invariant_mbrl.trainers import ModelTrainer, make_trainer
from sb3_invariant_mbrl.world_model.normalizer import ObservationStatistics, RunningNormalizer


class WorldModelMixin(SaveLoadMixin, LearnMixin):
    """
    Everything of SAC-SVG(H) that is not the critic: see the module docstring. The constructor takes the
    world-model arguments and those a preset sets by keyword, from the algorithm's own ``__init__`` (whose signature
    and docstring, as :class:`SACSVG`'s, give their defaults and meaning), and runs, in order: the policy and env, the
    preset (:func:`~sb3_invariant_mbrl.algorithms.presets.apply_preset`), the checks, SB3's constructor, the
    world-model attributes, the model. ``kwargs`` are the base algorithm's other arguments (``buffer_size``, ...,
    TQC's ``top_quantiles_to_drop_per_net``), passed to it unchanged.
    """

    #: The SB3 algorithm that ``horizon=0`` is, for messages.
    base_name: ClassVar[str] = "SAC"
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]]
    #: The algorithm's preset tables, by name (``preset=``).
    presets: ClassVar[dict[str, dict[str, Any]]]
    #: The trainer a ``model_trainer=None`` (the constructors' default) stands for; the invariant variants set theirs.
    default_model_trainer: ClassVar[str] = "mle"

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        *,
        preset: str,
        model_trainer: str | type[ModelTrainer] | ModelTrainer | None,
        learning_rate: Any,
        batch_size: Any,
        ent_coef: Any,
        policy_kwargs: Any,
        horizon: int,
        model_trainer_kwargs: Any,
        dynamics_kwargs: Any,
        reward_net_arch: Any,
        termination_net_arch: Any,
        model_learning_rate: float | None,
        model_batch_size: Any,
        model_gradient_steps: Any,
        model_horizon: int | None,
        model_max_grad_norm: float | None,
        value_expansion_starts: Any,
        expansion_trust: Any,
        expansion_trust_kwargs: dict[str, Any] | None,
        obs_std_bounds: tuple[float, float],
        cost_warning_hours: float | None,
        compile_model: bool,
        target_entropy: str | float | TargetEntropySchedule | tuple | dict,
        optimize_memory_usage: bool,
        verbose: int,
        _init_setup_model: bool,
        **kwargs: Any,
    ):
        # 1. the policy and the env (a lone env id is the env)
        policy, env = resolve_policy_and_env(type(self).__name__, self.policy_aliases, policy, env, verbose)
        if env is None and _init_setup_model:
            raise ValueError(
                f"{type(self).__name__} needs an environment: pass env=... (an id such as 'Pendulum-v1' or an env)."
            )
        # 2. the preset fills every argument left at FROM_PRESET; `chosen.given` is what the caller passed itself
        if model_trainer is None:
            model_trainer = self.default_model_trainer
        chosen = apply_preset(
            self.presets,
            preset,
            model_trainer,
            learning_rate=learning_rate,
            batch_size=batch_size,
            ent_coef=ent_coef,
            policy_kwargs=policy_kwargs,
            model_batch_size=model_batch_size,
            model_gradient_steps=model_gradient_steps,
            value_expansion_starts=value_expansion_starts,
            dynamics_kwargs=dynamics_kwargs,
            reward_net_arch=reward_net_arch,
            termination_net_arch=termination_net_arch,
            expansion_trust=expansion_trust,
            model_trainer_kwargs=model_trainer_kwargs,
        )
        # 3. the checks, before anything is built; their warnings name only what the caller passed
        check_horizon_and_replay_options(horizon, optimize_memory_usage, kwargs.get("n_steps", 1), self.base_name)
        trainer_settings = check_world_model_arguments(
            horizon,
            model_trainer,
            chosen.model_trainer_kwargs,
            chosen.model_gradient_steps,
            model_horizon,
            base_name=self.base_name,
            passed_trainer_kwargs=chosen.given.get("model_trainer_kwargs") or {},
            passed_dynamics_kwargs=chosen.given.get("dynamics_kwargs") or {},
            dynamics_kwargs=chosen.dynamics_kwargs,
            model_learning_rate=model_learning_rate,
            model_batch_size=chosen.model_batch_size,
            model_max_grad_norm=model_max_grad_norm,
        )
        passed = "expansion_trust" in chosen.given or expansion_trust_kwargs is not None
        check_expansion_trust(chosen.expansion_trust, expansion_trust_kwargs, horizon, passed=passed)
        # 4. SB3's algorithm, its model built later (step 6), once the world-model attributes are set
        self._target_entropy_spec = target_entropy
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=chosen.learning_rate,
            batch_size=chosen.batch_size,
            ent_coef=chosen.ent_coef,
            optimize_memory_usage=optimize_memory_usage,
            target_entropy="auto",
            policy_kwargs={"features_extractor_class": NormalizedFlattenExtractor, **(chosen.policy_kwargs or {})},
            verbose=verbose,
            _init_setup_model=False,
            **kwargs,
        )
        # 5. the world-model attributes (what a save keeps, and load() may override)
        self.horizon = int(horizon)
        self.model_trainer_spec = copy.deepcopy(model_trainer) if isinstance(model_trainer, ModelTrainer) else model_trainer
        self.model_trainer_kwargs = dict(chosen.model_trainer_kwargs or {})
        self.dynamics_kwargs = trainer_settings.dynamics_kwargs
        self.reward_net_arch = list(chosen.reward_net_arch)
        self.termination_net_arch = list(chosen.termination_net_arch)
        self.model_learning_rate = trainer_settings.learning_rate
        self.model_batch_size = trainer_settings.batch_size
        self.model_gradient_steps = chosen.model_gradient_steps
        self.model_horizon = model_horizon
        self.model_max_grad_norm = trainer_settings.max_grad_norm
        #: Critic, actor, temperature and reward/termination steps skipped because of a non-finite loss.
        self.skipped_updates = dict.fromkeys(("critic", "actor", "temperature", "reward_termination"), 0)
        self.value_expansion_starts = chosen.value_expansion_starts
        self.expansion_trust = chosen.expansion_trust
        self.expansion_trust_kwargs = dict(expansion_trust_kwargs or {})
        self.obs_std_bounds = tuple(obs_std_bounds)
        self.preset = preset
        self.cost_warning_hours = cost_warning_hours
        self.compile_model = compile_model
        # 6. the model: SB3's networks and the world model (not on load(), which sets the saved attributes first)
        if _init_setup_model:  # not on load(), which may ask for a tiny buffer only to predict (rl-zoo3's enjoy)
            if self.horizon > 0:
                check_buffer_holds_a_window(
                    max(self.buffer_size // self.n_envs, 1), self.n_envs, self._window_length, self.base_name
                )
            self._setup_model()

    # ------------------------------------------------------------------ construction

    def _setup_model(self) -> None:
        super()._setup_model()
        check_spaces(type(self).__name__, self.observation_space, self.action_space)
        self._setup_target_entropy()
        self._input_statistics = [m for m in self.policy.modules() if isinstance(m, ObservationStatistics)]
        if not self._input_statistics and self.verbose >= 1:
            print(
                f"{type(self).__name__}: the policy has no NormalizedFlattenExtractor; actor and critic see raw observations."
            )
        self.phase_timer = PhaseTimer()
        # built from the saved spec (a load() may override it), never saved itself
        self.expansion_trust_rule = make_expansion_trust(self.expansion_trust, self.expansion_trust_kwargs)
        self._check_env(self._vec_normalize_env)
        if self.compile_model:
            compile_algorithm(self)
        # plain SAC (or TQC) at horizon 0: no world model at all, only the statistics of the input layers
        self.world_model: WorldModel | None = self._build_world_model() if self.horizon > 0 else None
        if self.expansion_trust_rule is not None and self.world_model is not None:
            self.expansion_trust_rule.check_ensemble(self.critic.n_critics, len(self.world_model.dynamics_models()))
        self.obs_normalizer = (
            self.world_model.normalizer
            if self.world_model is not None
            else RunningNormalizer(int(self.observation_space.shape[0]), *self.obs_std_bounds).to(self.device)
        )

    def _build_world_model(self) -> WorldModel:
        """The world model of the constructor's arguments, drawing its windows from the replay buffer."""
        if isinstance(self.model_trainer_spec, ModelTrainer):
            trainer = make_trainer(copy.deepcopy(self.model_trainer_spec))  # the spec stays a fresh instance, for load()
        else:
            try:
                trainer = make_trainer(
                    self.model_trainer_spec,
                    dynamics_kwargs=self.dynamics_kwargs,
                    learning_rate=self.model_learning_rate,
                    batch_size=self.model_batch_size,
                    max_grad_norm=self.model_max_grad_norm,
                    **self.model_trainer_kwargs,
                )
            except TypeError as error:  # an option the trainer does not take: name the argument it came from
                raise TypeError(
                    f"model_trainer={self.model_trainer_spec!r} cannot be built with model_trainer_kwargs "
                    f"{sorted(self.model_trainer_kwargs)}: {error}"
                ) from error
        world_model = WorldModel(
            trainer,
            int(self.observation_space.shape[0]),
            int(self.action_space.shape[0]),
            sampler=self._sample_windows,
            reward_net_arch=self.reward_net_arch,
            termination_net_arch=self.termination_net_arch,
            obs_std_bounds=self.obs_std_bounds,
            device=self.device,
        )
        if self.compile_model:
            trainer.enable_compilation()
        return world_model

    @property
    def model_trainer(self) -> ModelTrainer | None:
        """The world model's dynamics trainer (``world_model.trainer``); None at ``horizon=0``."""
        world_model = getattr(self, "world_model", None)
        return None if world_model is None else world_model.trainer

    def _check_env(self, normalize_vec: Any) -> None:
        check_no_observation_normalization(
            normalize_vec,
            needs_own_normalization=self.horizon > 0 or bool(self._input_statistics),
            algorithm=type(self).__name__,
        )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        self._check_env(unwrap_vec_normalize(env))  # before the model takes the env
        super().set_env(env, force_reset=force_reset)

    def _setup_target_entropy(self) -> None:
        action_dim, progress = int(np.prod(self.action_space.shape)), self._current_progress_remaining
        self.target_entropy, self.target_entropy_schedule = parse_target_entropy(
            self._target_entropy_spec, action_dim, self.num_timesteps, progress
        )

    # ------------------------------------------------------------------ data

    def _store_transition(self, replay_buffer: ReplayBuffer, *args: Any, **kwargs: Any) -> None:
        super()._store_transition(replay_buffer, *args, **kwargs)
        newest_row = (replay_buffer.pos - 1) % replay_buffer.buffer_size
        self.obs_normalizer.update(replay_buffer.observations[newest_row])

    def _sync_input_statistics(self) -> None:
        """Give the actor's and critics' input layers the current running statistics."""
        for statistics in self._input_statistics:
            self.obs_normalizer.copy_statistics_to(statistics)

    @property
    def _window_length(self) -> int:
        return self.model_horizon or self.horizon

    def _sample_windows(self, batch_size: int) -> TransitionWindows:
        """Raw windows of ``model_horizon`` real transitions from the replay buffer (the world model normalizes them)."""
        return sample_windows(self.replay_buffer, batch_size, self._window_length, device=self.device)  # type: ignore[arg-type]

    def _recent_windows(self, rows: int, length: int, at_most: int) -> TransitionWindows | None:
        """At most ``at_most`` windows of ``length`` transitions in the newest ``rows`` rows, spread evenly; None if none."""
        buffer, n_rows = self.replay_buffer, chronological_size(self.replay_buffer)  # type: ignore[arg-type]
        starts, envs = all_window_starts(buffer, length, (n_rows - rows, n_rows))  # type: ignore[arg-type]
        if len(starts) == 0:
            return None
        keep = evenly_spaced(len(starts), at_most)
        return gather_windows(buffer, starts[keep], envs[keep], length, device=self.device)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ training

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        self._sync_input_statistics()
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        if self.target_entropy_schedule is not None:
            self.target_entropy = self.target_entropy_schedule.at(self.num_timesteps, self._current_progress_remaining)
        use_expansion = self.horizon > 1 and self.num_timesteps >= self.value_expansion_starts
        metrics: dict[str, list[float]] = {}
        expansion_diagnostics: list[th.Tensor] = []  # one stacked tensor per step, read back once per call
        timer = self.phase_timer

        world_model = self.world_model
        if world_model is not None:  # the transitions the model's windows come from (the causal trainer's tests read it)
            world_model.trainer.set_data_size(chronological_size(self.replay_buffer) * self.n_envs)  # type: ignore[arg-type]
        if use_expansion and self.expansion_trust_rule is not None:
            self.expansion_trust_rule.refresh(self.num_timesteps, self.horizon, world_model, self._recent_windows)
        for gradient_step in range(gradient_steps):
            if world_model is not None and chronological_size(self.replay_buffer) >= self._window_length:  # type: ignore[arg-type]
                with timer.measure("model"):
                    for _ in range(self.model_gradient_steps):
                        for key, value in world_model.update().items():
                            metrics.setdefault(key, []).append(value)

            with timer.measure("critic"):
                replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
                if self.use_sde:
                    self.actor.reset_noise()
                # u_0 ~ pi(.|x_0) first, as SB3 does: the critic step does not change the actor.
                actions_pi, log_prob = self.actor.action_log_prob(replay_data.observations)
                log_prob = log_prob.reshape(-1, 1)
                ent_coef = th.exp(self.log_ent_coef.detach()) if self.log_ent_coef is not None else self.ent_coef_tensor
                critic_loss = self._critic_loss(replay_data, ent_coef)
                self._finite_step("critic", critic_loss, self.critic.optimizer)

            with timer.measure("actor"):
                if use_expansion:
                    actor_loss, diagnostics = self._value_expansion(replay_data.observations, actions_pi, log_prob, ent_coef)
                    expansion_diagnostics.append(th.stack([diagnostics[key] for key in DIAGNOSTICS]))
                else:
                    actor_loss = sac_actor_loss(log_prob, self._actor_q_value(replay_data.observations, actions_pi), ent_coef)
                self._finite_step("actor", actor_loss, self.actor.optimizer, inputs=list(self.actor.parameters()))

            with timer.measure("temperature"):
                if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                    ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                    self._finite_step("temperature", ent_coef_loss, self.ent_coef_optimizer)
                    metrics.setdefault("ent_coef_loss", []).append(ent_coef_loss.item())

            if world_model is not None:
                with timer.measure("reward_termination"):
                    head_loss, head_metrics = world_model.head_loss(
                        replay_data.observations,
                        replay_data.actions,
                        replay_data.rewards.reshape(-1),
                        replay_data.dones.reshape(-1),
                    )
                    self._finite_step("reward_termination", head_loss, world_model.head_optimizer)  # type: ignore[arg-type]
                    for key, value in head_metrics.items():
                        metrics.setdefault(key, []).append(value)

            with timer.measure("target"):
                if gradient_step % self.target_update_interval == 0:
                    polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                    polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

            metrics.setdefault("ent_coef", []).append(ent_coef.item())
            metrics.setdefault("actor_loss", []).append(actor_loss.item())
            metrics.setdefault("critic_loss", []).append(critic_loss.item())

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/target_entropy", self.target_entropy)
        self.logger.record("train/value_expansion", float(use_expansion))
        for key, values in metrics.items():
            self.logger.record(f"train/{key}", float(np.mean(values)))
        if expansion_diagnostics:
            means = th.stack(expansion_diagnostics).mean(dim=0).tolist()
            for key, value in zip(DIAGNOSTICS, means):
                self.logger.record(f"train/{key}", value)
        for part, count in self.skipped_updates.items():
            self.logger.record(f"train/{part}_skipped_updates", count)
        if world_model is not None:
            self.logger.record("train/model_skipped_updates", world_model.trainer.skipped_updates)

    def _finite_step(
        self, part: str, loss: th.Tensor, optimizer: th.optim.Optimizer, inputs: list[th.Tensor] | None = None
    ) -> bool:
        """
        ``zero_grad``, ``backward`` and ``step``, unless ``loss`` is not finite (e.g. a NaN reward in the batch):
        then the step is skipped with a warning and counted in ``skipped_updates[part]``, weights unchanged.
        """
        optimizer.zero_grad()
        if not th.isfinite(loss):
            self.skipped_updates[part] += 1
            warnings.warn(
                f"{type(self).__name__}: skipped a {part} update because of a non-finite loss ({loss.item()}); weights "
                "unchanged. "
                "Check the env's rewards and observations for NaN or inf.",
                RuntimeWarning,
                stacklevel=3,
            )
            return False
        loss.backward(inputs=inputs)
        optimizer.step()
        return True

    def _critic_loss(self, replay_data: Any, ent_coef: th.Tensor) -> th.Tensor:
        """The base algorithm's critic loss on a real batch, exactly as its SB3 class computes it."""
        raise NotImplementedError

    def _critic_member_values(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``(batch, k)``: the value of each member of the online critic ensemble at ``(observations, actions)``."""
        raise NotImplementedError

    def _combine_critic_members(self, members: th.Tensor) -> th.Tensor:
        """``(batch, 1)``: the value the actor maximizes, from the members' ``(batch, k)``, as the base algorithm's."""
        raise NotImplementedError

    def _critic_ensemble_values(self, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The actor's value ``(batch, 1)`` and each critic member's ``(batch, k)``, from one critic evaluation."""
        members = self._critic_member_values(observations, actions)
        return self._combine_critic_members(members), members

    def _actor_q_value(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        ``(batch, 1)``: what the actor maximizes at ``(observations, actions)``, exactly as the base algorithm's actor
        loss.
        """
        return self._critic_ensemble_values(observations, actions)[0]

    def _value_expansion(
        self, observations: th.Tensor, actions_pi: th.Tensor, log_prob: th.Tensor, ent_coef: th.Tensor
    ) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """
        The actor's value-expansion loss from real ``observations`` through the world model, weighed by the
        ``expansion_trust`` rule, and its diagnostics (see ``value_expansion``).
        """
        assert self.world_model is not None
        expansion = value_expansion(
            self.actor.action_log_prob,
            self._actor_q_value,
            self.world_model,
            observations,
            actions_pi,
            log_prob.reshape(-1),
            horizon=self.horizon,
            alpha=ent_coef,
            gamma=self.gamma,
            trust=self.expansion_trust_rule,
            critic_ensemble=self._critic_ensemble_values,
        )
        return expansion.loss, expansion.diagnostics
