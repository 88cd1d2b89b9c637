"""
The SB3 side of SAC-SVG, shared by :class:`SACSVG` (on SB3's SAC) and :class:`TQCSVG` (on sb3-contrib's TQC).

:class:`WorldModelMixin` goes before the SB3 algorithm in the bases (``class SACSVG(WorldModelMixin, SAC)``). It
owns the constructor's checks and world-model arguments, builds the one
:class:`~sb3_invariant_mbrl.learned_world_model.WorldModel` (normaliser, trainer, heads, windows) from them, and runs
the ``train()`` phases through it, the learn-boundary marks, the VecNormalize refusal, the cost estimate, ``set_env``
/ ``load`` and the saved state. The algorithm supplies three things:

- ``_critic_loss(replay_data, ent_coef)``: its critic loss on a real batch, exactly as its SB3 class computes it;
- ``_actor_q_value(observations, actions)``: the value its actor maximizes, ``(batch, 1)`` (SAC: the min of
  the two Q-values; TQC: the mean of all quantiles of all critics). It is the actor's objective before value
  expansion starts and the terminal value of the expansion;
- ``base_name``, the SB3 algorithm that ``horizon=0`` reproduces (for messages), and its ``presets`` tables.
"""

import copy
import functools
import inspect
import io
import pathlib
import warnings
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from sb3_invariant_mbrl.algorithms.arguments import (
    check_buffer_holds_a_window,
    check_no_observation_normalization,
    check_world_model_arguments,
)
from sb3_invariant_mbrl.algorithms.cost_estimate import DEFAULT_WARNING_HOURS, with_cost_estimate
from sb3_invariant_mbrl.algorithms.entropy import TargetEntropySchedule, parse_target_entropy
from sb3_invariant_mbrl.algorithms.environment import check_horizon_and_replay_options, check_spaces, resolve_policy_and_env
from sb3_invariant_mbrl.algorithms.policies import NormalizedFlattenExtractor
from sb3_invariant_mbrl.algorithms.presets import PAPER, explicit_arguments, uses_presets
from sb3_invariant_mbrl.algorithms.save_files import check_loadable
from sb3_invariant_mbrl.algorithms.value_expansion import sac_actor_loss, value_expansion_loss
from sb3_invariant_mbrl.buffers import TransitionWindows, chronological_size, mark_episode_break, sample_windows
from sb3_invariant_mbrl.compilation import COMPILED_METHODS, compile_algorithm
from sb3_invariant_mbrl.learned_world_model import WorldModel, upgrade_legacy_parameters
from sb3_invariant_mbrl.timing import PhaseTimer
from sb3_invariant_mbrl.trainers import ModelTrainer, make_trainer
from sb3_invariant_mbrl.world_model.normalizer import ObservationStatistics, RunningNormalizer

SelfWorldModel = TypeVar("SelfWorldModel", bound="WorldModelMixin")

#: Steps ``learn()`` runs when called without ``total_timesteps``: the paper reports its tables at 200k steps.
DEFAULT_TOTAL_TIMESTEPS = 200_000


InitT = TypeVar("InitT", bound=Callable[..., None])


def with_default_model_trainer(init: InitT, model_trainer: str) -> InitT:
    """
    ``init`` with ``model_trainer`` defaulting to ``model_trainer`` (for a subclass such as InvariantTQCSVG that
    changes only that default). The signature ``inspect`` shows is ``init``'s with the new default, so rl-zoo3's
    preset handling and the yml checks see it.
    """
    signature = inspect.signature(init)

    @functools.wraps(init)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
        bound = signature.bind(self, *args, **kwargs)  # model_trainer may also come positionally
        bound.arguments.setdefault("model_trainer", model_trainer)
        init(*bound.args, **bound.kwargs)

    parameters = [p.replace(default=model_trainer) if p.name == "model_trainer" else p for p in signature.parameters.values()]
    wrapper.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
    return wrapper  # type: ignore[return-value]


class WorldModelMixin:
    """
    Everything of SAC-SVG(H) that is not the critic: see the module docstring. The constructor's arguments are
    documented on :class:`SACSVG`; ``kwargs`` are the base algorithm's own arguments (e.g. TQC's
    ``top_quantiles_to_drop_per_net``), passed to it unchanged.
    """

    #: The SB3 algorithm that ``horizon=0`` is, for messages.
    base_name: ClassVar[str] = "SAC"
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]]
    presets: ClassVar[dict[str, dict[str, Any]]]
    trainer_presets: ClassVar[dict[str, dict[str, dict[str, Any]]]]

    @uses_presets
    def __init__(
        self,
        policy: str | type[BasePolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = PAPER["learning_rate"],
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = PAPER["batch_size"],
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        ent_coef: str | float = PAPER["ent_coef"],
        target_update_interval: int = 1,
        target_entropy: str | float | TargetEntropySchedule | tuple | dict = "auto",
        horizon: int = 3,
        model_trainer: str | type[ModelTrainer] | ModelTrainer = "mle",
        model_trainer_kwargs: dict[str, Any] | None = None,
        dynamics_kwargs: dict[str, Any] | None = None,
        reward_net_arch: list[int] | tuple[int, ...] = PAPER["reward_net_arch"],
        termination_net_arch: list[int] | tuple[int, ...] = PAPER["termination_net_arch"],
        model_learning_rate: float | None = None,
        model_batch_size: int | None = None,
        model_gradient_steps: int = PAPER["model_gradient_steps"],
        model_horizon: int | None = None,
        model_max_grad_norm: float | None = None,
        value_expansion_starts: int = PAPER["value_expansion_starts"],
        obs_std_bounds: tuple[float, float] = (0.1, 10.0),
        preset: str = "paper",
        cost_warning_hours: float | None = DEFAULT_WARNING_HOURS,
        compile_model: bool = False,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        policy, env = resolve_policy_and_env(type(self).__name__, self.policy_aliases, policy, env, verbose)
        if env is None and _init_setup_model:
            raise ValueError(
                f"{type(self).__name__} needs an environment: pass env=... (an id such as 'Pendulum-v1' or an env)."
            )
        check_horizon_and_replay_options(horizon, optimize_memory_usage, kwargs.get("n_steps", 1), self.base_name)
        trainer_settings = check_world_model_arguments(
            horizon,
            model_trainer,
            model_trainer_kwargs,
            model_gradient_steps,
            model_horizon,
            base_name=self.base_name,
            passed_trainer_kwargs=(explicit_arguments(self) or {}).get("model_trainer_kwargs") or {},
            dynamics_kwargs=dynamics_kwargs,
            model_learning_rate=model_learning_rate,
            model_batch_size=model_batch_size,
            model_max_grad_norm=model_max_grad_norm,
        )
        self._target_entropy_spec = target_entropy
        policy_kwargs = {"features_extractor_class": NormalizedFlattenExtractor, **(policy_kwargs or {})}
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy="auto",
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
            **kwargs,
        )
        self.horizon = int(horizon)
        self.model_trainer_spec = copy.deepcopy(model_trainer) if isinstance(model_trainer, ModelTrainer) else model_trainer
        self.model_trainer_kwargs = dict(model_trainer_kwargs or {})
        self.dynamics_kwargs = trainer_settings.dynamics_kwargs
        self.reward_net_arch = list(reward_net_arch)
        self.termination_net_arch = list(termination_net_arch)
        self.model_learning_rate = trainer_settings.learning_rate
        self.model_batch_size = trainer_settings.batch_size
        self.model_gradient_steps = model_gradient_steps
        self.model_horizon = model_horizon
        self.model_max_grad_norm = trainer_settings.max_grad_norm
        #: Critic, actor, temperature and reward/termination steps skipped because of a non-finite loss.
        self.skipped_updates = dict.fromkeys(("critic", "actor", "temperature", "reward_termination"), 0)
        self.value_expansion_starts = value_expansion_starts
        self.obs_std_bounds = tuple(obs_std_bounds)
        self.preset = preset
        self.cost_warning_hours = cost_warning_hours
        self.compile_model = compile_model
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
        self._check_env(self._vec_normalize_env)
        if self.compile_model:
            compile_algorithm(self)
        # plain SAC (or TQC) at horizon 0: no world model at all, only the statistics of the input layers
        self.world_model: WorldModel | None = self._build_world_model() if self.horizon > 0 else None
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
            trainer = make_trainer(
                self.model_trainer_spec,
                dynamics_kwargs=self.dynamics_kwargs,
                learning_rate=self.model_learning_rate,
                batch_size=self.model_batch_size,
                max_grad_norm=self.model_max_grad_norm,
                **self.model_trainer_kwargs,
            )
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
        timer = self.phase_timer

        world_model = self.world_model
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
                    actor_loss = self._value_expansion_loss(replay_data.observations, actions_pi, log_prob, ent_coef)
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

    def _actor_q_value(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        ``(batch, 1)``: what the actor maximizes at ``(observations, actions)``, exactly as the base algorithm's actor
        loss.
        """
        raise NotImplementedError

    def _value_expansion_loss(
        self, observations: th.Tensor, actions_pi: th.Tensor, log_prob: th.Tensor, ent_coef: th.Tensor
    ) -> th.Tensor:
        """The actor's value expansion from real ``observations`` through the world model (see ``value_expansion_loss``)."""
        assert self.world_model is not None
        return value_expansion_loss(
            self.actor.action_log_prob,
            self._actor_q_value,
            self.world_model,
            observations,
            actions_pi,
            log_prob.reshape(-1),
            horizon=self.horizon,
            alpha=ent_coef,
            gamma=self.gamma,
        )

    # ------------------------------------------------------------------ SB3 plumbing

    def learn(
        self: SelfWorldModel,
        total_timesteps: int = DEFAULT_TOTAL_TIMESTEPS,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfWorldModel:
        """
        See SB3's ``learn``; ``total_timesteps`` defaults to ``DEFAULT_TOTAL_TIMESTEPS`` (200k). On a CPU, with a
        preset sized for a GPU, it warns once when its first training steps project a long run (``cost_warning_hours``).
        """
        return super().learn(
            total_timesteps=total_timesteps,
            callback=with_cost_estimate(self, callback),
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        if self.replay_buffer is not None and (reset_num_timesteps or self._last_obs is None):
            mark_episode_break(self.replay_buffer)  # SB3 is about to reset the envs mid-episode
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfWorldModel],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfWorldModel:
        """
        See SB3's ``load``. Overrides in ``kwargs`` take effect as constructor arguments would, ``target_entropy``
        and ``model_trainer`` included (the saved state of the world model must fit the trainer given).
        """
        check_loadable(path, cls)  # a file of another algorithm, or a damaged one: one line saying what it is
        if "target_entropy" in kwargs:
            kwargs["_target_entropy_spec"] = kwargs.pop("target_entropy")
        if "model_trainer" in kwargs:
            spec = kwargs.pop("model_trainer")
            kwargs["model_trainer_spec"] = copy.deepcopy(spec) if isinstance(spec, ModelTrainer) else spec
        try:
            return super().load(
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        except KeyError as error:
            # SB3 answers a ValueError of set_parameters (e.g. a trainer whose parts differ) with a KeyError of its
            # DQN compatibility patch; surface the original
            if isinstance(error.__context__, ValueError):
                raise error.__context__ from None
            raise

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "world_model",
            "obs_normalizer",
            "_input_statistics",
            "phase_timer",
            *COMPILED_METHODS,
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "obs_normalizer" if self.world_model is None else "world_model"], variables

    def set_parameters(
        self, load_path_or_dict: str | dict[str, Any], exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """See SB3's ``set_parameters``; files saved before the world model was one object load too."""
        if not isinstance(load_path_or_dict, dict):
            _, load_path_or_dict, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)  # type: ignore[assignment]
        super().set_parameters(upgrade_legacy_parameters(load_path_or_dict), exact_match=exact_match, device=device)  # type: ignore[arg-type]
