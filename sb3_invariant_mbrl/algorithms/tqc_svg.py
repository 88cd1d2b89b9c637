"""TQCSVG: sb3-contrib's TQC with SAC-SVG's learned world model and value expansion for the actor."""

import inspect
from typing import Any, ClassVar

import torch as th
from sb3_contrib import TQC
from sb3_contrib.common.utils import quantile_huber_loss
from sb3_contrib.tqc.policies import TQCPolicy
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_invariant_mbrl.algorithms.arguments import is_integer
from sb3_invariant_mbrl.algorithms.cost_estimate import DEFAULT_WARNING_HOURS
from sb3_invariant_mbrl.algorithms.entropy import TargetEntropySchedule
from sb3_invariant_mbrl.algorithms.presets import FROM_PRESET, TQC_SVG_PRESETS
from sb3_invariant_mbrl.algorithms.world_model_mixin import WorldModelMixin
from sb3_invariant_mbrl.trainers import ModelTrainer

#: sb3-contrib's ``TQCPolicy`` default number of quantiles per critic, where ``policy_kwargs`` gives none.
TQC_POLICY_QUANTILES: int = inspect.signature(TQCPolicy.__init__).parameters["n_quantiles"].default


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
    presets, cost warning and every world-model argument are SACSVG's, with the same defaults and checks.

    Presets (``preset=``): SACSVG's tables, with TQC's quantile critics in ``policy_kwargs``:

    - ``"paper"`` (default): SAC-SVG's paper sizes (actor and critics 4 x 512, GRU model 512 x 2, batch 1024,
      4 model updates per step, ``learning_rate=1e-4``, ``ent_coef="auto_0.1"``), 2 critics of 25 quantiles.
      There is no TQC-SVG paper: the model-based half keeps the SAC-SVG paper's settings.
    - ``"cpu"``: SACSVG's CPU preset (actor and critics 2 x 128, a 64-wide 1-layer GRU model, one model update
      per step, batch 256, ``learning_rate=3e-4``, ``ent_coef="auto"``, value expansion after 2000 steps),
      2 critics of 25 quantiles.

    In both, 2 critics of 25 quantiles and 2 dropped per critic are sb3-contrib's TQC defaults and rl-zoo3's
    HalfCheetah settings; the TQC paper's 5 critics would more than double the critic's cost per step.

    :param policy: The policy model ("MlpPolicy" or a ``TQCPolicy`` class). ``TQCSVG("Pendulum-v1")`` is also
        accepted: a lone environment (id or instance) is taken as ``env`` with "MlpPolicy".
    :param env: The environment to learn from (a Gymnasium env, a VecEnv or a registered id).
    :param learning_rate: Learning rate of Adam for the actor, the critics and the temperature; it can be a
        function of the current progress remaining (from 1 to 0). Default: the paper's 1e-4.
    :param buffer_size: Size of the replay buffer.
    :param learning_starts: How many steps of the model to collect transitions for before learning starts.
    :param batch_size: Minibatch size of each critic and actor update (the paper's 1024).
    :param tau: The soft update coefficient ("Polyak update", between 0 and 1).
    :param gamma: The discount factor.
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient updates after each step.
    :param action_noise: The action noise type (None by default), see ``stable_baselines3.common.noise``.
    :param replay_buffer_class: Replay buffer class to use; if None, SB3's ``ReplayBuffer``. The world model's
        windows need consecutive rows of one env column (SB3's layout).
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: SB3's memory-efficient replay buffer; refused with a world model, whose windows
        need ``next_observations``.
    :param ent_coef: Entropy regularization coefficient; "auto" learns it, "auto_0.1" learns it from 0.1 (the
        paper's).
    :param target_update_interval: Update the target network every ``target_update_interval`` gradient steps.
    :param target_entropy: "auto" (-dim(A)), a float, or the reference's schedule: a ``TargetEntropySchedule``,
        an ``(init, final, decay[, total_steps])`` tuple or a dict with those keys (without ``total_steps`` the
        schedule spans each ``learn()`` call).
    :param top_quantiles_to_drop_per_net: Number of quantiles dropped from the top of each critic in the critic's
        target (TQC's; 2). Must leave at least one quantile per critic.
    :param horizon: H, the number of actions in the actor's value expansion ("H-3" is ``horizon=3``): the actor
        rolls H - 1 model steps and ends on the critics' mean quantile. ``horizon=0`` is plain TQC with no world
        model; ``horizon=1`` gives TQC's actor loss while still fitting the world model.
    :param model_trainer: How the dynamics model is fit: a name ("mle", "invariant", "causal", "factored"), a ``ModelTrainer``
        subclass, or an instance that has not been set up; None (the default) is the class's ``default_model_trainer``
        ("mle"; "invariant" for :class:`InvariantTQCSVG`). An instance keeps its own sizes, learning rate, batch size
        and clip (so
        ``dynamics_kwargs``, ``model_learning_rate``, ``model_batch_size``, ``model_max_grad_norm`` and
        ``model_trainer_kwargs`` are then refused).
    :param model_trainer_kwargs: Extra keyword arguments of the trainer class (e.g. ``detach_feedback``).
    :param dynamics_kwargs: Sizes of the recurrent dynamics model (``RecurrentDynamics``' ``encoder_hidden``,
        ``latent_dim``, ``gru_hidden``, ``gru_layers``, ``decoder_hidden``).
    :param reward_net_arch: Hidden layers of the reward model.
    :param termination_net_arch: Hidden layers of the termination model.
    :param model_learning_rate: Adam learning rate of the dynamics, reward and termination models (1e-3; with a
        trainer instance, the instance's).
    :param model_batch_size: Windows per dynamics-model update (512).
    :param model_gradient_steps: Dynamics-model updates per gradient step (0 fits no dynamics model).
    :param model_horizon: Transitions per training window of the dynamics model; defaults to ``horizon``.
        ``buffer_size // n_envs`` must hold one.
    :param model_max_grad_norm: Gradient-norm clip of each dynamics-model update (1.0).
    :param value_expansion_starts: Environment steps during which the actor uses TQC's plain actor loss before
        switching to value expansion.
    :param expansion_trust: How far the value expansion trusts the model: ``"in_range"`` (both presets' default),
        None (SAC-SVG's literal expansion: all weight on ``J_H``), ``"disagreement"`` (inverse-variance weights across
        the critics, each critic's mean quantile a member) or ``"error"``; as SACSVG's (see there and
        ``docs/expansion_trust.md``).
    :param expansion_trust_kwargs: Options of the rule, as SACSVG's.
    :param obs_std_bounds: ``(min, max)`` clip of the running observation std.
    :param preset: The set of defaults for every argument left at ``FROM_PRESET`` (the arguments a preset sets):
        ``"paper"`` or ``"cpu"`` (see above). Explicit arguments win; dict arguments are merged key by key.
    :param cost_warning_hours: On a CPU, with a preset sized for a GPU, ``learn()`` times its first training steps
        and warns once (``RunCostWarning``) when the projected time exceeds this many hours; None silences it.
    :param compile_model: Compile the model update, the value expansion and the critic loss with ``torch.compile``
        (falls back to eager with a one-line warning where compilation is unavailable).
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE) instead of action noise.
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE (-1: only at the beginning
        of the rollout).
    :param use_sde_at_warmup: Whether to use gSDE instead of uniform sampling before learning starts.
    :param stats_window_size: Window size for the rollout logging, in episodes.
    :param tensorboard_log: The log location for TensorBoard (if None, no logging).
    :param policy_kwargs: Additional arguments of the policy on creation (``net_arch``, ``n_quantiles``,
        ``n_critics``, ...), merged key by key with the preset's; ``n_quantiles`` and ``n_critics`` must be
        integers >= 1.
    :param verbose: The verbosity level: 0 no output, 1 info, 2 debug.
    :param seed: Seed for the pseudo random generators.
    :param device: Device (cpu, cuda, ...) on which the code should be run ("auto": the GPU if possible).
    :param _init_setup_model: Whether or not to build the network at the creation of the instance.
    :param kwargs: Further arguments of sb3-contrib's TQC (``n_steps``, which must stay 1 with a world model).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": TQCPolicy}
    policy: TQCPolicy
    presets: ClassVar[dict[str, dict[str, Any]]] = TQC_SVG_PRESETS
    base_name: ClassVar[str] = "TQC"

    def __init__(
        self,
        policy: str | type[TQCPolicy] = "MlpPolicy",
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
        top_quantiles_to_drop_per_net: int = 2,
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
        check_quantile_critics(top_quantiles_to_drop_per_net, {} if policy_kwargs is FROM_PRESET else policy_kwargs or {})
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
            top_quantiles_to_drop_per_net=top_quantiles_to_drop_per_net,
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

    def _setup_model(self) -> None:
        super()._setup_model()
        # a load() may override top_quantiles_to_drop_per_net after the constructor's check
        check_quantile_critics(
            self.top_quantiles_to_drop_per_net, dict(n_quantiles=self.critic.n_quantiles, n_critics=self.critic.n_critics)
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

    def _critic_member_values(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Each critic's mean over its quantiles, ``(batch, n_critics)``."""
        return self.critic(observations, actions).mean(dim=2)

    def _combine_critic_members(self, members: th.Tensor) -> th.Tensor:
        """The mean over all quantiles of all critics, ``(batch, 1)``, as in sb3-contrib's TQC actor loss."""
        return members.mean(dim=1, keepdim=True)


def check_quantile_critics(top_quantiles_to_drop_per_net: Any, policy_kwargs: dict[str, Any]) -> None:
    """
    Refuse quantile critics that cannot be built or trained, with one line naming the argument to change.

    :param top_quantiles_to_drop_per_net: The quantiles dropped from the top of each critic in the target.
    :param policy_kwargs: The policy's arguments; ``n_quantiles`` and ``n_critics`` are checked where given
        (otherwise sb3-contrib's ``TQCPolicy`` defaults apply).
    """
    for name in ("n_quantiles", "n_critics"):
        value = policy_kwargs.get(name, 1)
        if not is_integer(value) or value < 1:
            raise ValueError(f"policy_kwargs {name} must be an integer >= 1, got {value!r}.")
    if not is_integer(top_quantiles_to_drop_per_net) or top_quantiles_to_drop_per_net < 0:
        raise ValueError(f"top_quantiles_to_drop_per_net must be an integer >= 0, got {top_quantiles_to_drop_per_net!r}.")
    n_quantiles = policy_kwargs.get("n_quantiles", TQC_POLICY_QUANTILES)
    if n_quantiles <= top_quantiles_to_drop_per_net:
        raise ValueError(
            f"top_quantiles_to_drop_per_net={top_quantiles_to_drop_per_net} drops every one of the critic's "
            f"{n_quantiles} quantiles (policy_kwargs n_quantiles): use fewer dropped quantiles or more quantiles."
        )


class InvariantTQCSVG(TQCSVG):
    """
    Invariant-TQC-SVG: :class:`TQCSVG` whose dynamics models are fit by the model-invariant trainer (Tomar et
    al., 2021), i.e. ``model_trainer="invariant"`` by default, as :class:`InvariantSACSVG` is to SACSVG.

    Its constructor is :class:`TQCSVG`'s, with ``model_trainer="invariant"`` as the default (``model_trainer=None``
    stands for :attr:`default_model_trainer`); options of the trainer go in ``model_trainer_kwargs`` (e.g.
    ``dict(invariance_weight=1.0)``). What the trainer costs, and what is known of what it buys:
    :class:`~sb3_invariant_mbrl.trainers.InvariantModelTrainer`.
    """

    default_model_trainer = "invariant"
