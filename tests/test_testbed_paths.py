"""benchmarks/testbed_paths.py: the causal floor is the env's, and a fit reports every path."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_invariant_mbrl  # noqa: F401  (registers the testbed ids)
from benchmarks import testbed_paths
from sb3_invariant_mbrl.offline.evaluate import FitConfig


@pytest.mark.parametrize("k", [1, 3])
def test_causal_floor_is_the_best_k_step_error_of_the_envs_distractor(k):
    # the best forecast of d_k from d_0 is rho^k d_0: its error, simulated with the env's own step, is the floor
    env = gym.make("SpuriousCorrelation-v0").unwrapped
    env.reset(seed=0)
    n, rho, errors = env.n_pairs, env.rho, []
    for _ in range(4000):
        start = env.state[n:].copy()
        for _ in range(k):
            env.step(np.zeros(n))
        errors.append((env.state[n:] - rho**k * start) ** 2)
    assert np.mean(errors) == pytest.approx(testbed_paths.causal_floor(rho, k), rel=0.05)
    assert testbed_paths.causal_floor(rho, k + 1) > testbed_paths.causal_floor(rho, k)


def test_one_fit_reports_both_variable_groups_both_tests_and_the_jacobian():
    line = testbed_paths.paths("SpuriousCorrelation-v0", 200, 0, test_size=100, config=FitConfig(updates=2, batch_size=8))
    for part in ("reliance", "in_distribution x", "in_distribution d", "shifted x", "shifted d", "causal floor d"):
        assert part in line
    assert all(entry in line for entry in ("d'<-d", "d'<-a", "x'<-a", "x'<-d"))
