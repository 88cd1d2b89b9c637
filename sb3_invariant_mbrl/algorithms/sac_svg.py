"""SACSVG: SB3's SAC with a learned world model and value expansion for the actor (Amos et al., 2021)."""

from typing import Any, ClassVar

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.sac.policies import SACPolicy
from torch.nn import functional as F

from sb3_invariant_mbrl.algorithms.cost_estimate import DEFAULT_WARNING_HOURS
from sb3_invariant_mbrl.algorithms.entropy import TargetEntropySchedule
from sb3_invariant_mbrl.algorithms.learning import DEFAULT_TOTAL_TIMESTEPS
from sb3_invariant_mbrl.algorithms.presets import FROM_PRESET, SAC_SVG_PRESETS
from sb3_invariant_mbrl.algorithms.world_model_mixin import WorldModelMixin
from sb3_invariant_mbrl.trainers import ModelTrainer

__all__ = ["DEFAULT_TOTAL_TIMESTEPS", "SACSVG"]


class SACSVG(WorldModelMixin, SAC):
    """
    SAC-SVG(H): Soft Actor-Critic whose actor maximizes a value expansion through a learned world model.

    Paper: "On the model-based stochastic value gradient for continuous reinforcement learning"
    (Amos, Stanton, Yarats, Wilson, 2021); this package adds the model-invariant trainer of Tomar et al.
    Every SAC argument keeps SB3's meaning; the defaults follow the SAC-SVG reference and the invariance
    paper's Table 3 (learning rates, batch sizes, temperature, 4 model updates per step, 1000 random steps).

    Per gradient step, ``train()`` runs: model updates (the trainer) -> critic on real data -> actor by value
    expansion through the model -> temperature -> reward and termination models -> target networks. SAC's
    temperature loss uses the log-probabilities of the actor's first actions, so taking it after the actor
    gives exactly the numbers SB3 gets by taking it first; with ``horizon=0`` the algorithm is SB3's SAC.

    All networks see observations normalized by running statistics (std clipped to [0.1, 10]); the world
    model works in that normalized space, rewards stay raw and actions are SB3's [-1, 1] actions.

    The arguments a preset sets (``learning_rate``, ``batch_size``, ``ent_coef``, ``policy_kwargs``, the world
    model's sizes, ``model_gradient_steps``, ``value_expansion_starts``, ``expansion_trust``) default to
    ``FROM_PRESET``: the value of ``preset``'s table (the paper's, documented below, unless ``preset="cpu"``). Any
    value given wins, even one equal to the preset's; a dict given is merged into the preset's key by key.

    While value expansion is on, TensorBoard gets (means per ``train()`` call): ``train/expansion_trust_weight``
    (the weight on ``J_H``), ``train/expansion_effective_horizon`` (``sum_h w_h h``), ``train/expansion_model_share``
    (the model's reward terms against the critic's term) and ``train/expansion_out_of_range`` (the share of
    predicted states beyond the bound); without a trust rule they are 1, H and the two measurements of the
    literal expansion. See ``docs/expansion_trust.md``.

    :param policy: The policy model ("MlpPolicy" or a SACPolicy class). ``SACSVG("Pendulum-v1")`` is also
        accepted: a lone environment (id or instance) is taken as ``env`` with "MlpPolicy".
    :param env: The environment to learn from (a Gymnasium env, a VecEnv or a registered id).
    :param horizon: H, the number of actions in the actor's value expansion (the reference's and the paper's
        convention; "H-3" is ``horizon=3``): the actor rolls H - 1 model steps and ends on the critic.
        ``horizon=0`` is plain SAC with no world model at all; ``horizon=1`` gives SAC's actor loss while still
        fitting the world model (e.g. to monitor its error).
    :param model_trainer: How the dynamics model is fit: a name ("mle", "invariant", "causal", "factored"; the research shelf's
        work too), a ``ModelTrainer`` subclass, or an instance that has not been set up; None (the default) is the
        class's ``default_model_trainer``: "mle" here, "invariant" for :class:`InvariantSACSVG`. An instance keeps
        its own sizes, learning rate, batch size and clip: ``dynamics_kwargs``, ``model_learning_rate``,
        ``model_batch_size``, ``model_max_grad_norm`` and ``model_trainer_kwargs`` are then refused (None means
        "not given").
    :param model_trainer_kwargs: Extra keyword arguments of the trainer class (e.g. ``detach_feedback``).
    :param dynamics_kwargs: Sizes of the recurrent dynamics model (``RecurrentDynamics``'s ``encoder_hidden``,
        ``latent_dim``, ``gru_hidden``, ``gru_layers``, ``decoder_hidden``); reference sizes by default.
    :param reward_net_arch: Hidden layers of the reward model (reference: [512, 512]).
    :param termination_net_arch: Hidden layers of the termination model (reference: [512, 512]).
    :param model_learning_rate: Adam learning rate of the dynamics, reward and termination models (1e-3;
        with a trainer instance, the instance's).
    :param model_batch_size: Windows per dynamics-model update (512).
    :param model_gradient_steps: Dynamics-model updates per SAC gradient step (4; 0 fits no dynamics model).
    :param model_horizon: Transitions per training window of the dynamics model; defaults to ``horizon``
        (the reference's windows are ``horizon - 1`` transitions). ``buffer_size // n_envs`` must hold one.
    :param model_max_grad_norm: Gradient-norm clip of each dynamics-model update (1.0).
    :param value_expansion_starts: Environment steps during which the actor uses the plain SAC loss before
        switching to value expansion (reference: 10,000).
    :param expansion_trust: How far the value expansion trusts the model, per sample (both presets' default:
        ``"in_range"``): ``"in_range"`` (M2AC-like: the expansion truncated at the last predicted state within
        ``bound`` running std of the data) or None (SAC-SVG's literal expansion: all weight on the H-action objective
        ``J_H``). The research shelf's ``"disagreement"`` (STEVE-like: the objectives ``J_1 .. J_H`` weighed by the
        inverse of their variance across the critic ensemble) and ``"error"`` (MVE-like: one horizon for all, from the
        model's measured k-step error on the newest transitions, every ``refresh_every`` steps) work by name too. The
        rules are in ``sb3_invariant_mbrl.algorithms.expansion_trust``; the evidence for the default is in
        ``research/expansion_trust.md``.
    :param expansion_trust_kwargs: Options of the rule: ``eps`` (1e-6) and ``include_models`` (False: the critic
        ensemble alone) of ``"disagreement"``; ``bound`` (5.0, also the bound of ``train/expansion_out_of_range``) of
        ``"in_range"``; ``tolerance`` (0.1), ``refresh_every`` (1000), ``newest`` (1000), ``max_windows`` (256) of
        ``"error"``.
    :param target_entropy: "auto" (-dim(A)), a float, or the reference's schedule: a
        ``TargetEntropySchedule``, an ``(init, final, decay[, total_steps])`` tuple or a dict with those keys
        (without ``total_steps`` the schedule spans each ``learn()`` call).
    :param obs_std_bounds: ``(min, max)`` clip of the running observation std (reference: (0.1, 10)).
    :param preset: The set of defaults for every size argument not given: ``"paper"`` (the default, the sizes
        documented above, for a GPU) or ``"cpu"`` (SB3 SAC's learning rate, batch 256 and ``ent_coef="auto"``,
        actor and critic 2 x 128, a 64-wide 1-layer GRU model, one model update per step, value expansion
        after 2000 steps). Explicit arguments win; dict arguments are merged key by key. The tables are in
        ``sb3_invariant_mbrl.algorithms.presets``.
    :param cost_warning_hours: On a CPU, with a preset sized for a GPU, ``learn()`` times its first training
        steps and warns once (``RunCostWarning``) when the projected time exceeds this many hours; None silences it.
    :param compile_model: Compile the model update, the value expansion and SAC's critic loss with ``torch.compile``
        (CUDA graphs on a GPU); falls back to eager with a one-line warning where compilation is unavailable.
        Off by default: with it off, results are those of the eager code (see ``sb3_invariant_mbrl.compilation``).

    The remaining parameters are SB3's SAC's, see ``stable_baselines3.SAC``; defaults differ where the
    reference does: ``learning_rate=1e-4``, ``batch_size=1024``, ``learning_starts=1000``,
    ``ent_coef="auto_0.1"`` and ``policy_kwargs=dict(net_arch=[512] * 4)``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": SACPolicy}
    policy: SACPolicy
    presets: ClassVar[dict[str, dict[str, Any]]] = SAC_SVG_PRESETS
    base_name: ClassVar[str] = "SAC"

    def __init__(
        self,
        policy: str | type[SACPolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = FROM_PRESET,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = FROM_PRESET,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        ent_coef: str | float = FROM_PRESET,
        target_update_interval: int = 1,
        target_entropy: str | float | TargetEntropySchedule | tuple | dict = "auto",
        horizon: int = 3,
        model_trainer: str | type[ModelTrainer] | ModelTrainer | None = None,
        model_trainer_kwargs: dict[str, Any] | None = FROM_PRESET,
        dynamics_kwargs: dict[str, Any] | None = FROM_PRESET,
        reward_net_arch: list[int] | tuple[int, ...] = FROM_PRESET,
        termination_net_arch: list[int] | tuple[int, ...] = FROM_PRESET,
        model_learning_rate: float | None = None,
        model_batch_size: int | None = FROM_PRESET,
        model_gradient_steps: int = FROM_PRESET,
        model_horizon: int | None = None,
        model_max_grad_norm: float | None = None,
        value_expansion_starts: int = FROM_PRESET,
        expansion_trust: str | None = FROM_PRESET,
        expansion_trust_kwargs: dict[str, Any] | None = None,
        obs_std_bounds: tuple[float, float] = (0.1, 10.0),
        preset: str = "paper",
        cost_warning_hours: float | None = DEFAULT_WARNING_HOURS,
        compile_model: bool = False,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = FROM_PRESET,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(
            policy=policy,
            env=env,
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
            target_entropy=target_entropy,
            horizon=horizon,
            model_trainer=model_trainer,
            model_trainer_kwargs=model_trainer_kwargs,
            dynamics_kwargs=dynamics_kwargs,
            reward_net_arch=reward_net_arch,
            termination_net_arch=termination_net_arch,
            model_learning_rate=model_learning_rate,
            model_batch_size=model_batch_size,
            model_gradient_steps=model_gradient_steps,
            model_horizon=model_horizon,
            model_max_grad_norm=model_max_grad_norm,
            value_expansion_starts=value_expansion_starts,
            expansion_trust=expansion_trust,
            expansion_trust_kwargs=expansion_trust_kwargs,
            obs_std_bounds=obs_std_bounds,
            preset=preset,
            cost_warning_hours=cost_warning_hours,
            compile_model=compile_model,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )

    def _critic_loss(self, replay_data: Any, ent_coef: th.Tensor) -> th.Tensor:
        """SAC's double-Q loss on real transitions, exactly as SB3 computes it."""
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
            next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
            next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
            next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
        current_q_values = self.critic(replay_data.observations, replay_data.actions)
        return 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)  # type: ignore[return-value]

    def _critic_member_values(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Each Q-network's value, ``(batch, n_critics)``."""
        return th.cat(self.critic(observations, actions), dim=1)

    def _combine_critic_members(self, members: th.Tensor) -> th.Tensor:
        """``min(Q1, Q2)(x, u)``, ``(batch, 1)``, as in SB3's SAC actor loss."""
        min_qf_pi, _ = th.min(members, dim=1, keepdim=True)
        return min_qf_pi
