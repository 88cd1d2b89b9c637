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
