"""
A ground-truth testbed for spurious correlations in learned dynamics: every state variable has known parents,
and the behaviour policy ties a non-parent to a parent (the action to the distractor), until a shifted policy
reverses the tie.

The state holds ``n_pairs`` controlled variables ``x_k`` and ``n_pairs`` distractors ``d_k``:

- ``x_k' = x_k + step * (a_k - damping * x_k) + noise``: parents ``{x_k, a_k}``;
- ``d_k' = rho * d_k + sqrt(1 - rho^2) * xi``, ``xi ~ N(0, 1)``: parents ``{d_k}`` (the distractor is autonomous).

The **behaviour** policy reads the distractor, ``a_k = tanh(gain * d_k) + action_noise * eps``, so under it
``d_k`` and ``a_k`` almost determine each other. The **shifted** policy flips the sign,
``a_k = -tanh(gain * d_k) + action_noise * eps``: the mechanism of every variable is unchanged, but the
association of ``a_k`` with ``d_k`` is reversed. The action noise keeps the two inputs distinguishable in the
data, so an ideal learner can find the true parents.

**The spurious paths a learned model takes.** A model predicts ``s' = f(s, a)`` with the recorded action as an
input, so it needs no proxy for ``x_k'``: ``a_k`` itself is an input and a parent. What it misuses is the other
direction, **the action as a proxy for the distractor**: under the behaviour policy ``a_k`` (about
``tanh(2 d_k)``) predicts ``d_k'`` (``0.9 d_k`` plus fresh noise) as well as ``d_k`` does, and a model that
reads ``a_k`` for ``d_k'`` predicts the wrong sign under the shift. In a multi-step open-loop rollout the model
is fed the recorded actions ``a_0 .. a_{k-1}``, and each of them **leaks the true distractor** ``d_t``, which a
causal model can only forecast from ``d_0`` (its best k-step error is ``1 - rho^(2k)`` of ``d``'s variance):
in distribution, reading the actions *beats* that causal floor over several steps, and under the shift the
leak points the wrong way at every step.

Measured with the MLE trainer (``python -m benchmarks.testbed_paths``: the invariance benchmark's testbed
settings, seeds 0-2 each with its own data; the tables are in ``research/invariant_trainer.md``): on ``-v0`` its
shifted error on ``x`` is at most 0.008 against 0.3 to 3.1 on ``d`` (``-Large-v0``: at most 0.067 against
0.29 to 2.65); at N=4000 its in-distribution ``d`` error at ``k=3`` is below the causal floor (0.28 to 0.32
against 0.44 on ``-v0``, 0.37 to 0.40 against 0.46 to 0.48 on ``-Large-v0``) while its shifted one is 3.6 to
4.6 times the floor, at a 1-step reliance on non-parents of only 0.06 to 0.13. So the in-distribution
``k >= 3`` error rewards the leak, and a small 1-step reliance does not bound the multi-step shifted error.
"""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: ``policy(observations (n, obs_dim), rng) -> actions (n, action_dim)`` in [-1, 1].
TestbedPolicy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


class SpuriousCorrelationEnv(gym.Env):
    """
    See the module docstring. Observations ``[x_1..x_n, d_1..d_n]``, actions ``a_1..a_n`` in [-1, 1], reward
    ``-sum x_k^2`` (the testbed is about dynamics, not control). Episodes are truncated after ``max_episode_steps``
    by the registered ids and never terminate.

    :param n_pairs: Number of (controlled, distractor) pairs.
    :param step: Effect of the action on ``x_k`` per step.
    :param damping: Pull of ``x_k`` towards 0 per unit of ``step``.
    :param rho: Autocorrelation of the distractors.
    :param gain: Slope of the policies' ``tanh(gain * d_k)``.
    :param action_noise: Std of the policies' action noise (what tells ``a_k`` and ``d_k`` apart in the data).
    :param state_noise: Std of the noise on ``x_k'``.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        n_pairs: int = 2,
        step: float = 0.5,
        damping: float = 0.2,
        rho: float = 0.9,
        gain: float = 2.0,
        action_noise: float = 0.2,
        state_noise: float = 0.01,
    ) -> None:
        super().__init__()
        if n_pairs < 1:
            raise ValueError(f"n_pairs must be >= 1, got {n_pairs}.")
        self.n_pairs, self.step_size, self.damping, self.rho = n_pairs, step, damping, rho
        self.gain, self.action_noise, self.state_noise = gain, action_noise, state_noise
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2 * n_pairs,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(n_pairs,), dtype=np.float32)
        self.state = np.zeros(2 * n_pairs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.np_random.normal(size=2 * self.n_pairs) * np.r_[np.full(self.n_pairs, 0.5), np.ones(self.n_pairs)]
        return self.state.astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(self.n_pairs), -1.0, 1.0)
        x, d = self.state[: self.n_pairs], self.state[self.n_pairs :]
        x_next = x + self.step_size * (action - self.damping * x) + self.state_noise * self.np_random.normal(size=self.n_pairs)
        d_next = self.rho * d + np.sqrt(1.0 - self.rho**2) * self.np_random.normal(size=self.n_pairs)
        self.state = np.r_[x_next, d_next]
        return self.state.astype(np.float32), float(-(x_next**2).sum()), False, False, {}

    def parents(self) -> np.ndarray:
        """
        ``(obs_dim, obs_dim + action_dim)`` boolean matrix: entry ``[i, j]`` says whether input ``j`` of
        ``[state, action]`` is a parent of the next value of state variable ``i``.
        """
        n = self.n_pairs
        mask = np.zeros((2 * n, 3 * n), dtype=bool)
        for k in range(n):
            mask[k, k] = mask[k, 2 * n + k] = True  # x_k' <- x_k, a_k
            mask[n + k, n + k] = True  # d_k' <- d_k
        return mask

    def _policy(self, sign: float) -> TestbedPolicy:
        def policy(observations: np.ndarray, rng: np.random.Generator) -> np.ndarray:
            distractors = np.asarray(observations)[..., self.n_pairs :]
            noise = self.action_noise * rng.normal(size=distractors.shape)
            return np.clip(sign * np.tanh(self.gain * distractors) + noise, -1.0, 1.0).astype(np.float32)

        return policy

    def policy(self, name: str) -> TestbedPolicy:
        """``"behaviour"`` (the data-collecting policy) or ``"shifted"`` (the test policy that breaks the correlation)."""
        if name not in TESTBED_POLICIES:
            raise ValueError(f"Unknown testbed policy {name!r}: use one of {TESTBED_POLICIES}.")
        return self._policy(1.0 if name == "behaviour" else -1.0)


TESTBED_POLICIES = ("behaviour", "shifted")

#: The registered testbed ids and their constructor arguments.
TESTBED_ENVS: dict[str, dict[str, Any]] = {
    "SpuriousCorrelation-v0": dict(n_pairs=2),
    "SpuriousCorrelation-Large-v0": dict(n_pairs=6),
}
TESTBED_EPISODE_STEPS = 100


def register_testbed_envs() -> None:
    """Register :data:`TESTBED_ENVS` with Gymnasium (idempotent)."""
    for env_id, kwargs in TESTBED_ENVS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=SpuriousCorrelationEnv, kwargs=kwargs, max_episode_steps=TESTBED_EPISODE_STEPS)
