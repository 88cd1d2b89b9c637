"""
Every agent configuration the benchmarks train, by name (the one registry), and :func:`run_one`, which trains one
agent and evaluates it at fixed checkpoints.

A benchmark's tables keep their own row labels (they are in its committed records); where a label is not the
agent's name, the benchmark maps it (``compare_algorithms.ALGORITHMS``, ``tqcsvg_vs_tqc.AGENT_OF``).
"""

import copy
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from benchmarks.run_state import RunCheckpoint

#: The CPU-sized configuration of ``compare_algorithms``, ``step_timing``, ``profile_train`` and the paper's learning
#: curves, shared by every algorithm (SB3-SAC-style learning rate, smaller networks); the model-based agents add the
#: package's ``preset="cpu"`` (the same networks and batch, a GRU model of width 64, one model update per gradient
#: step, the invariant trainer's critic at 64 -> 32).
SMALL = dict(
    learning_rate=3e-4, batch_size=256, learning_starts=1000, buffer_size=100_000, policy_kwargs=dict(net_arch=[128, 128])
)
#: The CPU-sized model-based agents: SMALL with the package's ``preset="cpu"`` and SAC-SVG's literal value expansion
#: (``expansion_trust=None``, what their records before the presets' trust rule measured; the ``-<rule>`` agents
#: name their rule). An agent as users get it by default is a preset one (``SACSVG-cpu``) or a ``-<rule>`` one.
SMALL_SVG = dict(SMALL, preset="cpu", ent_coef="auto", expansion_trust=None)
#: sb3-contrib TQC's own defaults, spelled out for ``TQCSVG-H0`` so that it is the same algorithm as ``TQC``.
TQC_DEFAULTS: dict[str, Any] = dict(
    learning_rate=3e-4, batch_size=256, ent_coef="auto", learning_starts=100, policy_kwargs=dict(net_arch=[256, 256])
)
#: The tests' tiny SACSVG (and ``mle_checksum``'s, with two model updates per step): a few seconds on two CPU cores.
TINY_SACSVG: dict[str, Any] = dict(
    policy_kwargs=dict(net_arch=[32, 32]),
    dynamics_kwargs=dict(encoder_hidden=(32,), latent_dim=32, gru_hidden=32, gru_layers=1),
    reward_net_arch=[32],
    termination_net_arch=[32],
    batch_size=32,
    model_batch_size=16,
    model_gradient_steps=1,
    learning_starts=100,
    value_expansion_starts=100,
    buffer_size=2_000,
    seed=0,
    device="cpu",
)


def tiny_sac_svg_kwargs(**overrides: Any) -> dict[str, Any]:
    """Keyword arguments that make SACSVG tiny and fast (:data:`TINY_SACSVG`); ``overrides`` replace any of them."""
    return {**copy.deepcopy(TINY_SACSVG), **overrides}


@dataclass(frozen=True)
class Agent:
    """
    One agent configuration.

    :param algorithm: The class: ``SAC`` (SB3), ``TQC`` (sb3-contrib), ``SACSVG``, ``InvariantSACSVG`` or ``TQCSVG``.
    :param kwargs: Its constructor arguments besides the env, the seed and the device.
    """

    algorithm: str
    kwargs: dict[str, Any] = field(default_factory=dict)


#: The package's agents on the benchmarks: their cost warning off (a benchmark measures the cost itself).
QUIET = dict(cost_warning_hours=None)
AGENTS: dict[str, Agent] = {
    # SB3's SAC and sb3-contrib's TQC with every default: SAC("MlpPolicy", env)
    "SAC": Agent("SAC"),
    "TQC": Agent("TQC"),
    # the package's presets: SACSVG(env, preset="cpu"), ...
    "SACSVG-cpu": Agent("SACSVG", dict(preset="cpu", **QUIET)),
    "InvariantSACSVG-cpu": Agent("InvariantSACSVG", dict(preset="cpu", **QUIET)),
    "SACSVG-paper": Agent("SACSVG", dict(preset="paper", **QUIET)),
    "InvariantSACSVG-paper": Agent("InvariantSACSVG", dict(preset="paper", **QUIET)),
    "TQCSVG-cpu": Agent("TQCSVG", dict(preset="cpu", horizon=3, **QUIET)),
    # TQC plus this package's input normalisation and phase timers
    "TQCSVG-H0": Agent("TQCSVG", dict(horizon=0, **QUIET, **TQC_DEFAULTS)),
    # the CPU-sized configuration (SMALL)
    "SAC-small": Agent("SAC", SMALL),
    "SACSVG-H0-small": Agent("SACSVG", dict(SMALL, horizon=0, ent_coef="auto")),
    "SACSVG-H3-small": Agent("SACSVG", dict(SMALL_SVG, horizon=3)),
    "InvariantSACSVG-H3-small": Agent("InvariantSACSVG", dict(SMALL_SVG, horizon=3)),
    # issue 24's diagnosis: the horizon (1: the model is fit, the actor is SAC's), and a late start of the expansion
    "SACSVG-H1-small": Agent("SACSVG", dict(SMALL_SVG, horizon=1)),
    "SACSVG-H2-small": Agent("SACSVG", dict(SMALL_SVG, horizon=2)),
    "SACSVG-H3-late-small": Agent("SACSVG", dict(SMALL_SVG, horizon=3, value_expansion_starts=10_000)),
    # issue 24's evidence: the curves' model-based agents with each trust rule of their value expansion
    **{
        f"{name}-{rule}-small": Agent(algorithm, dict(SMALL_SVG, horizon=3, expansion_trust=rule))
        for name, algorithm in (("SACSVG-H3", "SACSVG"), ("InvariantSACSVG-H3", "InvariantSACSVG"))
        for rule in ("disagreement", "in_range")
    },
    # issue 39: InvariantSACSVG-H3 with the default rule and no invariance term (its second model and trainer alone)
    "InvariantSACSVG-H3-in_range-w0-small": Agent(
        "InvariantSACSVG",
        dict(SMALL_SVG, horizon=3, expansion_trust="in_range", model_trainer_kwargs=dict(invariance_weight=0.0)),
    ),
    # issue 40: the evidence's SACSVG-H3 with the factored world models, learned parents and every edge
    **{
        f"SACSVG-H3-in_range-{trainer}-small": Agent(
            "SACSVG", dict(SMALL_SVG, horizon=3, expansion_trust="in_range", model_trainer=trainer)
        )
        for trainer in ("causal", "factored")
    },
    # SACSVG-H3-small with the causal world model (issue 23's learning curves)
    "SACSVG-H3-causal-small": Agent("SACSVG", dict(SMALL_SVG, horizon=3, model_trainer="causal")),
    # ... and with every edge: the per-variable architecture without the mask (issue 23's learning diagnosis)
    "SACSVG-H3-causal-dense-small": Agent(
        "SACSVG", dict(SMALL_SVG, horizon=3, model_trainer="causal", model_trainer_kwargs=dict(discovery="dense"))
    ),
}


def agent_class(algorithm: str) -> type:
    """The class named by :attr:`Agent.algorithm`."""
    if algorithm == "SAC":
        from stable_baselines3 import SAC

        return SAC
    if algorithm == "TQC":
        from sb3_contrib import TQC

        return TQC
    import sb3_invariant_mbrl

    return getattr(sb3_invariant_mbrl, algorithm)


def make_agent(name: str, env_id: str, seed: int, device: str = "cpu", **overrides: Any):
    """
    The agent :data:`AGENTS` names, on ``env_id``.

    :param overrides: Constructor arguments that replace or add to the configuration's (e.g. ``compile_model=True``).
    """
    agent = AGENTS[name]
    cls = agent_class(agent.algorithm)
    kwargs = {**copy.deepcopy(agent.kwargs), **overrides}
    positional = ("MlpPolicy", env_id) if agent.algorithm in ("SAC", "TQC") else (env_id,)
    return cls(*positional, seed=seed, device=device, **kwargs)


@dataclass(frozen=True)
class Diagnostics:
    """
    What :func:`run_one` keeps of the agent's log besides its returns (record key ``metrics``): per checkpoint interval,
    the mean over ``train()`` calls of every key starting with one of ``train_prefixes``, and of the world model's
    held-out error, scored every ``model_error_every`` steps (:class:`~sb3_invariant_mbrl.callbacks.ModelTestErrorCallback`,
    ``h1..model_error_horizon``, ``model_error/*``). The callback starts afresh in each ``learn()`` call (one per
    checkpoint), so with ``model_error_every`` half the interval it scores once per interval: the model frozen at the
    interval's middle, on the transitions after it.
    """

    train_prefixes: tuple[str, ...] = ("train/",)
    model_error_every: int | None = 2500
    model_error_horizon: int = 3


#: How far into a run the area-under-the-curve metric starts: the mean over the checkpoints after this share of the
#: run (the last 60%), which has far lower variance than the return at the last checkpoint alone.
AUC_FROM = 0.4
#: The evaluation env's seed is this plus the run's seed: its own stream, apart from the training env's.
EVAL_SEED_OFFSET = 10_000


def evaluation_protocol(checkpoints: list[int], eval_episodes: int, seed: int) -> dict[str, Any]:
    """How :func:`run_one` evaluates (record key ``protocol``)."""
    return dict(
        checkpoints=list(checkpoints),
        eval_episodes=eval_episodes,
        deterministic=True,
        eval_env="separate, Monitor-wrapped, seeded once at the start",
        eval_env_seed=EVAL_SEED_OFFSET + seed,
        auc_from=AUC_FROM,
    )


def json_safe(value: Any) -> Any:
    """``value`` with what JSON cannot hold (classes, functions, tuples, numpy scalars) as lists, numbers or repr."""
    if isinstance(value, dict):
        return {str(key): json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


def agent_arguments(name: str, env_id: str, seed: int, device: str = "cpu") -> dict[str, Any]:
    """Every constructor argument :func:`make_agent` runs ``name`` with, after presets (record key ``arguments``)."""
    from sb3_invariant_mbrl.algorithms.presets import resolved_arguments

    agent = AGENTS[name]
    positional = dict(policy="MlpPolicy", env=env_id)
    given = {**positional, **copy.deepcopy(agent.kwargs), "seed": seed, "device": device}
    return json_safe(resolved_arguments(agent_class(agent.algorithm), **given))


def area_under_curve(checkpoints: list[int], returns: list[float], auc_from: float = AUC_FROM) -> float:
    """The mean return over the checkpoints after ``auc_from`` of the run (``checkpoints[-1]`` steps)."""
    later = [value for step, value in zip(checkpoints, returns) if step > auc_from * checkpoints[-1]]
    return float(np.mean(later))


def run_one(
    label: str,
    env_id: str,
    seed: int,
    checkpoints: list[int],
    eval_episodes: int,
    agent: str | None = None,
    diagnostics: Diagnostics | None = None,
    checkpoint: "RunCheckpoint | None" = None,
) -> dict[str, Any]:
    """
    Train one run on one thread, evaluating the deterministic policy at each checkpoint on its own evaluation env
    (evaluation time is left out of the training time).

    :param label: The row label the record carries (``algorithm``).
    :param agent: The :data:`AGENTS` name to train (default: ``label``).
    :param diagnostics: Also keep what the agent logs (:class:`Diagnostics`); its callback's time counts as training.
    :param checkpoint: Where to save the run at each evaluation point, and to resume it from (a killed run goes on
        from its last checkpoint, with the same numbers); None saves nothing.
    :return: The JSON record: besides the returns, each checkpoint's episode returns, ``auc`` (the mean return over
        the last 60%), the resolved constructor ``arguments``, the evaluation ``protocol`` and ``resumed_from``.
    """
    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from benchmarks.logged_metrics import StepValues, interval_means, recording_logger
    from sb3_invariant_mbrl.callbacks import ModelTestErrorCallback

    th.set_num_threads(1)
    name = agent or label

    def fresh_agent() -> Any:
        model = make_agent(name, env_id, seed)
        if diagnostics is not None:
            model.set_logger(recording_logger(("model_error/",))[0])
        return model

    eval_env = Monitor(gym.make(env_id))  # evaluate_policy's episode returns, as SB3 asks (it draws no random numbers)
    eval_env.reset(seed=EVAL_SEED_OFFSET + seed)
    restored = checkpoint.load(fresh_agent, eval_env) if checkpoint is not None else None
    if restored is None:
        model = fresh_agent()
        progress: dict[str, Any] = dict(
            done=0, returns=[], episode_returns=[], checkpoint_seconds=[], train_seconds=0.0, resumed_from=[]
        )
        progress.update(observations=[], dumps=[])
    else:
        model, progress = restored
        progress["resumed_from"].append(progress["done"])
    observations = progress["observations"]
    recorder = model.logger.output_formats[0] if diagnostics is not None else None
    if recorder is not None:
        recorder.dumps = progress["dumps"]  # the callback's dumps so far, kept in the checkpoints
    for step in checkpoints[len(progress["returns"]) :]:
        callback = []
        if diagnostics is not None:
            callback.append(StepValues(diagnostics.train_prefixes, observations))
            if diagnostics.model_error_every and getattr(model, "world_model", None) is not None:
                callback.append(ModelTestErrorCallback(diagnostics.model_error_every, horizon=diagnostics.model_error_horizon))
        start = time.perf_counter()
        model.learn(step - progress["done"], reset_num_timesteps=progress["done"] == 0, callback=callback or None)
        progress["train_seconds"] += time.perf_counter() - start
        progress["checkpoint_seconds"].append(progress["train_seconds"])
        progress["done"] = step
        episodes, _ = evaluate_policy(
            model, eval_env, n_eval_episodes=eval_episodes, deterministic=True, return_episode_rewards=True
        )
        progress["episode_returns"].append([float(value) for value in episodes])
        progress["returns"].append(float(np.mean(episodes)))
        if checkpoint is not None and step != checkpoints[-1]:
            checkpoint.save(model, eval_env, progress)
    returns = progress["returns"]
    record: dict[str, Any] = dict(
        algorithm=label,
        env=env_id,
        seed=seed,
        checkpoints=checkpoints,
        returns=returns,
        auc=area_under_curve(checkpoints, returns),
        episode_returns=progress["episode_returns"],
        train_seconds=progress["train_seconds"],
        checkpoint_seconds=progress["checkpoint_seconds"],
        seconds_per_step=progress["train_seconds"] / checkpoints[-1],
        resumed_from=progress["resumed_from"],
        protocol=evaluation_protocol(checkpoints, eval_episodes, seed),
        arguments=agent_arguments(name, env_id, seed),
    )
    if recorder is not None:
        record["metrics"] = interval_means(observations + recorder.dumps, checkpoints)
    timer = getattr(model, "phase_timer", None)
    if timer is not None:
        record["phase_seconds"] = dict(timer.seconds)
        record["model_updates"] = (
            int(model._n_updates * getattr(model, "model_gradient_steps", 0)) if model.model_trainer else 0
        )
    return record
