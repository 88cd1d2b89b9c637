"""
A checksum of the MLE path: SHA-256 of every parameter and statistic after a short seeded SACSVG run (value
expansion on), and of the windows the sampler draws on a fixed buffer. Run it on two versions of the package
to check that a change left learning bit-identical.

    OMP_NUM_THREADS=1 python -m benchmarks.mle_checksum
"""

import hashlib
import sys
from pathlib import Path

if not __package__:  # run by its path (python benchmarks/mle_checksum.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from benchmarks.agents import tiny_sac_svg_kwargs
from sb3_invariant_mbrl import SACSVG
from sb3_invariant_mbrl.buffers import sample_window_starts


def sampler_digest(episode: int = 50) -> str:
    """Digest of 80 seeded window batches from a 2-env buffer whose episodes last ``episode`` steps."""
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(300, spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)), n_envs=2)
    for t in range(190):
        obs = rng.normal(size=(2, 3)).astype(np.float32)
        done = np.array([(t + k) % episode == episode - 1 for k in range(2)])
        buffer.add(obs, obs + 1, rng.uniform(-1, 1, (2, 2)), rng.normal(size=2), done, [{}, {}])
    digest = hashlib.sha256()
    np.random.seed(3)
    for length in (1, 3, 5):
        for _ in range(20):
            for array in sample_window_starts(buffer, 64, length):
                digest.update(array.astype(np.int64).tobytes())
    generator = np.random.default_rng(5)
    for _ in range(20):
        for array in sample_window_starts(buffer, 64, 3, time_range=(10, 120), rng=generator):
            digest.update(array.astype(np.int64).tobytes())
    return digest.hexdigest()


def training_digest() -> str:
    """
    Digest of the policy, world model, heads and normalizer after 300 seeded steps on Pendulum-v1 (SAC-SVG's literal
    expansion, ``expansion_trust=None``, so that digests before and after the presets' trust rule compare).
    """
    model = SACSVG(
        "Pendulum-v1", **tiny_sac_svg_kwargs(model_gradient_steps=2, value_expansion_starts=150, expansion_trust=None)
    )
    model.learn(300)
    digest = hashlib.sha256()
    world_model = model.world_model
    for part in (
        model.policy,
        world_model.trainer.model,
        world_model.reward_model,
        world_model.termination_model,
        world_model.normalizer,
    ):
        for tensor in part.state_dict().values():
            digest.update(tensor.detach().cpu().numpy().tobytes())
    return digest.hexdigest()


if __name__ == "__main__":
    th.set_num_threads(1)
    print("sampler, long episodes:", sampler_digest())
    print("training:", training_digest())
