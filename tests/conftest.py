"""Shared fixtures: tiny configurations so every test runs in seconds on two CPU cores."""

import argparse
import os
import random
from pathlib import Path

import numpy as np
import pytest
import torch as th

from benchmarks.agents import tiny_sac_svg_kwargs  # noqa: F401  (the tests import it from here)

os.environ.setdefault("OMP_NUM_THREADS", "1")
th.set_num_threads(1)


@pytest.fixture(autouse=True)
def seeded_generators():
    """
    Every test starts from the same global generator states: torch seeds its default generator at random in each
    process, so a test that builds a network before seeding would otherwise differ from run to run.
    """
    random.seed(0)
    np.random.seed(0)
    th.manual_seed(0)


@pytest.fixture
def tiny_kwargs():
    return tiny_sac_svg_kwargs


def pytest_collection_modifyitems(config, items):
    """Skip the tests marked ``cuda`` where no CUDA device is (``python -m benchmarks.gpu_check`` runs them on one)."""
    if th.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device (python -m benchmarks.gpu_check runs these on a GPU)")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)


def experiment_manager(algo: str, env_id: str, folder: Path, hyperparams: dict, config: Path | None = None):
    """
    rl-zoo3's ExperimentManager for one step of ``algo`` on ``env_id`` with ``hyperparams`` over the yml ``config``
    (default: the shipped ``zoo_hyperparams/<algo>.yml``).
    """
    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_invariant_mbrl.zoo import default_conf_file, register

    register()
    return ExperimentManager(
        argparse.Namespace(),
        algo,
        env_id,
        str(folder),
        n_timesteps=1,
        eval_freq=-1,
        verbose=0,
        hyperparams=hyperparams,
        config=str(config or default_conf_file(algo)),
        seed=0,
        device="cpu",
    )


def assert_stamped(record: dict) -> None:
    """The record says what it ran on: this checkout's commit, this process's torch, numpy, MuJoCo, cores and CPU."""
    import json

    import mujoco
    import numpy as np

    from benchmarks.machine import cpu_model, git_commit

    machine = record["machine"]
    assert (machine["versions"]["torch"], machine["versions"]["numpy"]) == (th.__version__, np.__version__)
    assert machine["versions"]["mujoco"] == mujoco.__version__ and machine["cores"] == os.cpu_count()
    assert machine["cpu"] == cpu_model() and machine["commit"] == git_commit() and "host" not in json.dumps(machine)
