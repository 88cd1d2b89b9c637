"""
What SACSVG and TQCSVG accept as an environment and as options of SB3's that a world model rules out, checked at
construction with one clear line each. (The world-model arguments' own checks are in ``arguments.py``.)
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.vec_env import VecEnv


def resolve_policy_and_env(
    name: str, policy_aliases: dict[str, Any], policy: Any, env: Any, verbose: int
) -> tuple[Any, VecEnv | gym.Env | None]:
    """
    Accept ``Algo("Env-v0")`` or ``Algo(env)`` besides SB3's ``Algo(policy, env)``; make the env and check its spaces.

    :param name: The algorithm's class name, for the messages.
    :param policy_aliases: The algorithm's policy names (a string that is none of them is taken as an env id).
    """
    lone_env = isinstance(policy, (gym.Env, VecEnv)) or (isinstance(policy, str) and policy not in policy_aliases)
    if env is None and lone_env:
        policy, env = "MlpPolicy", policy
    if env is None:
        return policy, env  # SB3's load() builds the object without an env
    env = maybe_make_env(env, verbose)
    check_spaces(name, env.observation_space, env.action_space)
    return policy, env


def check_spaces(name: str, observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """Refuse what the world model cannot model: non-Box actions, and observations that are not one flat vector."""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"{name} supports continuous (gymnasium.spaces.Box) actions only; this env has "
            f"{type(action_space).__name__} actions. Use DQN/PPO from SB3 for discrete actions."
        )
    if isinstance(observation_space, (spaces.Dict, spaces.Tuple)):
        raise ValueError(
            f"{name} needs flat vector observations; got a {type(observation_space).__name__} space. "
            "Wrap the env with gymnasium.wrappers.FlattenObservation."
        )
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        shape = getattr(observation_space, "shape", None)
        raise ValueError(
            f"{name} needs 1-D Box observations (a state vector), got {observation_space} with shape {shape}; "
            "image observations are not supported by its world model."
        )


def check_horizon_and_replay_options(horizon: Any, optimize_memory_usage: bool, n_steps: int, base_name: str) -> None:
    """
    Refuse a horizon that is not an integer >= 0, and, with a world model (``horizon > 0``), the SB3 replay options
    its training data cannot come from.

    :param base_name: The SB3 algorithm that ``horizon=0`` is (``"SAC"``, ``"TQC"``), for the messages.
    """
    if not isinstance(horizon, (int, np.integer)) or horizon < 0:
        raise ValueError(f"horizon must be an integer >= 0 (0 is plain {base_name}), got {horizon!r}.")
    if optimize_memory_usage and horizon > 0:
        raise ValueError(
            "optimize_memory_usage=True drops next_observations, which the world model's training "
            f"windows need; use optimize_memory_usage=False (or horizon=0 for plain {base_name})."
        )
    if n_steps != 1 and horizon > 0:
        raise ValueError(
            f"n_steps={n_steps} gives n-step returns as rewards, which the reward model would learn as one-step "
            f"rewards; use n_steps=1 (or horizon=0 for plain {base_name})."
        )
