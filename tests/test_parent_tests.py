"""The statistical parent test of issue 40: the paired one-sided test and Benjamini-Hochberg, against scipy."""

import numpy as np
import pytest
import torch as th
from scipy import stats

from sb3_invariant_mbrl.trainers.parent_tests import (
    benjamini_hochberg,
    change_variance,
    paired_improvement_pvalues,
    relative_rise,
    significant_edges,
)


def test_benjamini_hochberg_is_the_step_up_procedure():
    pvalues = th.tensor([0.01, 0.04, 0.03, 0.005, 0.5])
    assert benjamini_hochberg(pvalues, 0.05).tolist() == [True, True, True, True, False]
    assert benjamini_hochberg(pvalues, 0.005).tolist() == [False, False, False, False, False]  # 0.005 > 0.005 / 5 x 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        values = np.concatenate([rng.uniform(size=40), rng.uniform(0, 0.01, size=10)])
        expected = stats.false_discovery_control(values, method="bh") <= 0.1
        assert benjamini_hochberg(th.as_tensor(values), 0.1).numpy().tolist() == expected.tolist()


def test_benjamini_hochberg_counts_only_the_tested_edges():
    pvalues = th.tensor([[0.02, 0.9], [0.03, 0.0]])
    tested = th.tensor([[True, True], [True, False]])
    found = benjamini_hochberg(pvalues, 0.05, tested)
    assert found.tolist() == [[True, False], [True, False]]  # 3 tests; 0.03 <= 0.05 * 2 / 3: the two smallest
    with pytest.raises(ValueError, match="fdr"):
        benjamini_hochberg(pvalues, 0.0)


def test_paired_pvalues_are_the_one_sided_paired_t_test_at_large_n():
    rng = np.random.default_rng(1)
    full = rng.exponential(size=(2000, 2))
    dropped = full[:, :, None] + rng.normal([[[0.0, 0.03, 0.2]]], 1.0, size=(2000, 2, 3))
    ours = paired_improvement_pvalues(th.as_tensor(full), th.as_tensor(dropped)).numpy()
    theirs = stats.ttest_rel(dropped, np.repeat(full[:, :, None], 3, axis=2), axis=0, alternative="greater").pvalue
    np.testing.assert_allclose(ours, theirs, atol=2e-3)


def test_the_same_small_effect_is_found_only_with_more_data():
    rng = np.random.default_rng(2)

    def found(n: int) -> bool:
        full = th.as_tensor(rng.exponential(size=(n, 1)))
        dropped = full.unsqueeze(-1) + th.as_tensor(rng.normal(0.05, 1.0, size=(n, 1, 1)))
        return bool(benjamini_hochberg(paired_improvement_pvalues(full, dropped), 0.05).any())

    assert not found(200) and found(20_000)


def test_inputs_without_effect_are_rarely_kept_and_constant_differences_are_decided():
    rng = np.random.default_rng(3)
    full = th.as_tensor(rng.exponential(size=(500, 20)))
    null = full.unsqueeze(-1) + th.as_tensor(rng.normal(0.0, 1.0, size=(500, 20, 50)))  # 1000 edges, no effect
    assert int(benjamini_hochberg(paired_improvement_pvalues(full, null), 0.05).sum()) <= 1
    same = paired_improvement_pvalues(full[:, :1], full[:, :1].unsqueeze(-1).repeat(1, 1, 2) + th.tensor([0.0, 0.5]))
    assert same.tolist() == [[0.5, 0.0]]


def test_significant_edges_needs_significance_and_the_rise_floor():
    rng = np.random.default_rng(3)
    full = th.as_tensor(rng.uniform(0.5, 1.5, size=(400, 2)))
    # input 0: +50% everywhere (significant, large); input 1: +1% (significant at n=400, below a 5% floor);
    # input 2: +-0.1 in turn, a mean change of exactly 0 (not significant)
    no_change = th.where(th.arange(400) % 2 == 0, 0.1, -0.1).to(full.dtype).unsqueeze(-1)
    dropped = th.stack([full * 1.5, full * 1.01, full + no_change], dim=-1)
    assert th.allclose(relative_rise(full, dropped)[:, :2], th.tensor([[0.5, 0.01], [0.5, 0.01]], dtype=full.dtype))
    kept, pvalues = significant_edges(full, dropped, fdr=0.05, min_rise=0.0)
    assert kept[:, :2].all() and not kept[:, 2].any() and pvalues.shape == (2, 3)
    kept, _ = significant_edges(full, dropped, fdr=0.05, min_rise=0.05)
    assert kept[:, 0].all() and not kept[:, 1:].any()
    untested = th.zeros(2, 3, dtype=th.bool)
    assert not significant_edges(full, dropped, 0.05, 0.0, untested)[0].any()


def test_a_variance_scale_judges_the_rise_against_the_change_not_the_error():
    # variable 0 is fit almost exactly (error 0.001 of a change variance of 1): a +50% rise of its error is 0.05% of
    # the change's variance; variable 1 is fit poorly (error 0.5): +10% of its error is 5% of that variance
    rng = np.random.default_rng(4)
    full = th.as_tensor(rng.uniform(0.5, 1.5, size=(1000, 2))) * th.tensor([0.001, 0.5], dtype=th.float64)
    dropped = th.stack([full * th.tensor([1.5, 1.1], dtype=th.float64)], dim=-1)
    observations = th.as_tensor(rng.normal(size=(1000, 2)))
    changes = th.as_tensor(rng.normal(size=(1000, 2)))
    variance = change_variance(observations, observations + changes)
    assert th.allclose(variance, changes.var(dim=0))
    by_error, _ = significant_edges(full, dropped, fdr=0.05, min_rise=0.2)
    assert by_error[:, 0].tolist() == [True, False]  # the relative rise keeps the exactly fit variable's edge
    by_variance, _ = significant_edges(full, dropped, fdr=0.05, min_rise=0.01, scale=variance)
    assert by_variance[:, 0].tolist() == [False, True]  # the variance share keeps the edge that explains 5%
