"""
Where the MLE model's error under the testbed's policy shift comes from (``sb3_invariant_mbrl/envs/spurious.py``):
per seed and size, the k-step error on the controlled variables ``x`` and on the distractors ``d`` (in distribution
and shifted), the causal floor of ``d``'s k-step error, the 1-step Jacobian entries ``d_k' <- d_k``,
``d_k' <- a_k``, ``x_k' <- a_k`` and ``x_k' <- d_k``, and the 1-step reliance on non-parents.

    OMP_NUM_THREADS=1 python -m benchmarks.testbed_paths --env SpuriousCorrelation-v0 --sizes 1000 4000 --seeds 0 1 2

The settings are the invariance benchmark's testbed stage (1000 updates, width 64, batch 128, windows of 5, 2000
test steps), with the data drawn from each seed. The causal floor: a model that knows ``d_0`` and the mechanism
``d' = rho d + sqrt(1 - rho^2) xi`` can do no better than ``(1 - rho^(2k))`` of ``d``'s stationary variance
(1), here divided by the normalizer's variance of ``d`` as the errors are.
"""

import argparse

import gymnasium as gym
import numpy as np
import torch as th

from sb3_invariant_mbrl.buffers import gather_windows
from sb3_invariant_mbrl.evaluation import prediction_error
from sb3_invariant_mbrl.offline.evaluate import FitConfig
from sb3_invariant_mbrl.offline.shift import shift_run, testbed_data
from sb3_invariant_mbrl.sensitivity import input_sensitivity

HORIZONS = (1, 3, 5)
CONFIG = FitConfig(updates=1000, batch_size=128, hidden=64)


def causal_floor(rho: float, k: int) -> float:
    """The least mean squared k-step error on a distractor of stationary variance 1 given its start: ``1 - rho^(2k)``."""
    return 1.0 - rho ** (2 * k)


def paths(env_id: str, size: int, seed: int, test_size: int = 2000, config: FitConfig = CONFIG) -> str:
    """One line of measurements for one MLE fit."""
    data = testbed_data(env_id, [size], test_size, max(HORIZONS), 2000).for_seed(seed)
    fitted = {}
    _, reliance, trainer = shift_run(
        ("mle", {}), data, size, seed, HORIZONS, config, on_fit=lambda done, t, normalizer: fitted.update(n=normalizer)
    )
    normalizer, n = fitted["n"], data.parents.shape[0] // 2
    rho = gym.make(env_id).unwrapped.rho  # type: ignore[attr-defined]
    parts = [f"{env_id} N={size} seed={seed}: reliance {reliance['reliance']:.3f}"]
    for test, (buffer, (starts, envs)) in data.tests.items():
        windows = gather_windows(buffer, starts, envs, max(HORIZONS))
        for name, variables in (("x", range(n)), ("d", range(n, 2 * n))):
            error = prediction_error(trainer.rollout_model, windows, normalizer, variables=variables).normalized
            parts.append(f"{test} {name} k1/3/5 " + "/".join(f"{error[k - 1]:.4f}" for k in HORIZONS))
    variance = float((normalizer.std[n : 2 * n] ** 2).mean())
    parts.append("causal floor d k1/3/5 " + "/".join(f"{causal_floor(rho, k) / variance:.3f}" for k in HORIZONS))
    buffer, (starts, envs) = data.tests["in_distribution"]
    jacobian = input_sensitivity(trainer.rollout_model, gather_windows(buffer, starts, envs, 1), normalizer)
    entries = {  # (predicted variable, input) of pair k: the distractor's own and the action's, for d' and x'
        "d'<-d": lambda k: (n + k, n + k),
        "d'<-a": lambda k: (n + k, 2 * n + k),
        "x'<-a": lambda k: (k, 2 * n + k),
        "x'<-d": lambda k: (k, n + k),
    }
    means = {name: np.mean([jacobian[entry(k)] for k in range(n)]) for name, entry in entries.items()}
    parts.append("1-step Jacobian (in distribution) " + ", ".join(f"{name} {value:.3f}" for name, value in means.items()))
    return " | ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="SpuriousCorrelation-v0")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    th.set_num_threads(1)
    for size in args.sizes:
        for seed in args.seeds:
            print(paths(args.env, size, seed), flush=True)


if __name__ == "__main__":
    main()
