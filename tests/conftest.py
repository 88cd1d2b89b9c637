"""Shared fixtures: tiny configurations so every test runs in seconds on two CPU cores."""

import os

import pytest
import torch as th

os.environ.setdefault("OMP_NUM_THREADS", "1")
th.set_num_threads(1)


def tiny_sac_svg_kwargs(**overrides):
    """Keyword arguments that make SACSVG tiny and fast; override any of them per test."""
    kwargs = dict(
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
    kwargs.update(overrides)
    return kwargs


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
