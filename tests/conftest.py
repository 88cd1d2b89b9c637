"""Shared fixtures: tiny configurations so every test runs in seconds on two CPU cores."""

import os

import pytest
import torch as th

from benchmarks.agents import tiny_sac_svg_kwargs  # noqa: F401  (the tests import it from here)

os.environ.setdefault("OMP_NUM_THREADS", "1")
th.set_num_threads(1)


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
