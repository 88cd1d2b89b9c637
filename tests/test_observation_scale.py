"""benchmarks/observation_scale.py: the blocks' shares of the normalised one-step change, and its table's record."""

import numpy as np
import pytest

from benchmarks import observation_scale


def test_shares_are_taken_in_the_clipped_units_the_world_model_is_fit_in():
    rng = np.random.default_rng(0)
    n = 20000
    small = rng.normal(size=(n, 1))  # std 1, changes of std 1
    large = 100 * rng.normal(size=(n, 1))  # std 100, clipped to 10: changes of std 50 count as 5 normalised
    observations = np.hstack([small, large])
    next_observations = observations + np.hstack([rng.normal(size=(n, 1)), 50 * rng.normal(size=(n, 1))])
    rows = observation_scale.block_scales(observations, next_observations, {"small": (0, 1), "large": (1, 2)})
    by_name = {row["block"]: row for row in rows}
    assert by_name["large"]["above_max_std"] == 1 and by_name["small"]["above_max_std"] == 0
    assert by_name["large"]["change_variance_per_dim"] == pytest.approx(25, rel=0.05)  # not 0.25 (unclipped std)
    assert by_name["large"]["change_variance_share"] == pytest.approx(25 / 26, abs=0.01)
    assert by_name["all"]["change_variance_per_dim"] == pytest.approx(13, rel=0.05)
    assert by_name["all"]["change_variance_share"] == pytest.approx(1.0)
    # beyond 5 clipped std: |x| > 5 for the small block (a normal's two tails, 5.7e-7), |x| > 50 for the clipped one
    assert by_name["small"]["real_states_out_of_range"] < 1e-3
    assert by_name["large"]["real_states_out_of_range"] == pytest.approx(0.617, abs=0.02)  # P(|N(0, 1)| > 0.5)


def test_humanoid_blocks_cover_its_observation_in_order():
    blocks = observation_scale.humanoid_blocks()
    edges = list(blocks.values())
    assert edges[0] == (0, 45) and edges[-1][1] == 376  # the truncated observation's 45 first, contact forces last
    assert all(a[1] == b[0] for a, b in zip(edges, edges[1:]))
