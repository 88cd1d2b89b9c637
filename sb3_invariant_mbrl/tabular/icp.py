"""Invariant Causal Prediction (Peters, Buhlmann and Meinshausen, 2016) for linear models."""

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from sb3_invariant_mbrl.tabular.mdp import Transitions


@dataclass
class ICPResult:
    """
    Outcome of :func:`fit_icp` for one target.

    :param target: Column index of the target.
    :param estimate: Intersection of the accepted sets, ``None`` if every set was rejected
        (a model violation), as in ``causalicp``.
    :param accepted_sets: Predictor sets whose invariance was not rejected.
    :param rejected_sets: Predictor sets whose invariance was rejected.
    :param set_pvalues: p-value of the invariance test of each tested set.
    :param pvalues: Per-variable p-value for "this variable is a parent": the largest p-value of the
        tested sets without it (1 for every variable if all sets were rejected; NaN for the target).
    """

    target: int
    estimate: set[int] | None
    accepted_sets: list[set[int]]
    rejected_sets: list[set[int]]
    set_pvalues: dict[frozenset[int], float]
    pvalues: dict[int, float]


def _check_data(data: Sequence[np.ndarray], target: int) -> list[np.ndarray]:
    arrays = [np.asarray(x, dtype=float) for x in data]
    if len(arrays) < 2:
        raise ValueError("ICP needs data from at least two environments")
    if any(x.ndim != 2 for x in arrays):
        raise ValueError("each environment's data must be a 2-D array (rows = samples, columns = variables)")
    n_cols = {x.shape[1] for x in arrays}
    if len(n_cols) != 1:
        raise ValueError(f"environments have different numbers of variables: {sorted(n_cols)}")
    if not 0 <= target < arrays[0].shape[1]:
        raise ValueError(f"target must be a column index in [0, {arrays[0].shape[1] - 1}]")
    if min(len(x) for x in arrays) < 2:
        raise ValueError(f"ICP's tests need at least 2 samples per environment, got {sorted(len(x) for x in arrays)}")
    return arrays


def pooled_residuals(data: Sequence[np.ndarray], target: int, predictors: Sequence[int]) -> list[np.ndarray]:
    """
    Fit one least-squares regression (with intercept) of the target on the predictors over the
    pooled data, and return its residuals split back by environment.

    :param data: One 2-D array per environment.
    :param target: Column of the response.
    :param predictors: Columns of the predictors (may be empty: intercept only).
    :return: The residuals of each environment.
    """
    pooled = np.vstack(data)
    design = np.column_stack([pooled[:, list(predictors)], np.ones(len(pooled))])
    coefs = np.linalg.lstsq(design, pooled[:, target], rcond=None)[0]
    residuals = pooled[:, target] - design @ coefs
    return np.split(residuals, np.cumsum([len(x) for x in data])[:-1])


def _variance_ratio_pvalue(x: np.ndarray, y: np.ndarray) -> float:
    # Two-sided F-test of equal variances, the test the ``causalicp`` package uses.
    ratio = np.var(x, ddof=1) / np.var(y, ddof=1)
    cdf = stats.f.cdf(ratio, len(x) - 1, len(y) - 1)
    return float(2 * min(cdf, 1 - cdf))


def invariance_pvalue(residuals: Sequence[np.ndarray]) -> float:
    """
    p-value of "the residual distribution is the same in every environment".

    Each environment's residuals are compared with those of all the others, by Welch's t-test
    (means) and a two-sided F-test (variances); the smallest of these ``2 * n_envs`` p-values is
    Bonferroni-corrected by ``2 * (n_envs - 1)``, the factor of ``causalicp`` and of the R package
    (one environment's comparison is implied by the others').

    :param residuals: Residuals of each environment.
    :return: The corrected p-value, at most 1; NaN when a test is undefined (e.g. residuals of zero variance),
        which :func:`fit_icp` counts as a rejection.
    """
    n_envs = len(residuals)
    pvalues = []
    with np.errstate(invalid="ignore", divide="ignore"):  # zero variances give NaN, handled below
        for e in range(n_envs):
            rest = np.concatenate([r for j, r in enumerate(residuals) if j != e])
            pvalues += [
                float(stats.ttest_ind(residuals[e], rest, equal_var=False).pvalue),
                _variance_ratio_pvalue(residuals[e], rest),
            ]
    if np.isnan(pvalues).any():  # Python's min() would drop a NaN or keep it depending on its position
        return float("nan")
    return min(1.0, min(pvalues) * 2 * (n_envs - 1))


def fit_icp(
    data: Sequence[np.ndarray],
    target: int,
    alpha: float = 0.05,
    candidates: Sequence[int] | None = None,
) -> ICPResult:
    """
    Invariant Causal Prediction with the data convention of the ``causalicp`` package.

    Every subset ``S`` of the candidate predictors is tested for invariance (pooled regression of
    the target on ``S``, then :func:`invariance_pvalue` of its residuals); ``S`` is accepted if the
    p-value exceeds ``alpha``. An undefined (NaN) p-value, e.g. residuals of zero variance, does not show
    invariance: the set is rejected, and counts as p = 0 in the per-variable p-values. The estimate is the intersection of
    the accepted sets: with
    probability at least ``1 - alpha`` it is a subset of the target's causal parents.

    :param data: One 2-D array per environment, rows = samples, columns = variables
        (the target included).
    :param target: Column index of the target.
    :param alpha: Level of the tests.
    :param candidates: Columns allowed as predictors (default: every column but the target).
    :return: The estimate, the accepted and rejected sets and the p-values.
    """
    arrays = _check_data(data, target)
    n_cols = arrays[0].shape[1]
    pool = [c for c in (range(n_cols) if candidates is None else candidates) if c != target]
    accepted: list[set[int]] = []
    rejected: list[set[int]] = []
    set_pvalues: dict[frozenset[int], float] = {}
    for size in range(len(pool) + 1):
        for subset in itertools.combinations(pool, size):
            pvalue = invariance_pvalue(pooled_residuals(arrays, target, subset))
            set_pvalues[frozenset(subset)] = pvalue
            (accepted if pvalue > alpha else rejected).append(set(subset))  # NaN > alpha is False
    estimate = set.intersection(*accepted) if accepted else None
    pvalues = {}
    for column in range(n_cols):
        if column == target:
            pvalues[column] = float("nan")
        elif not accepted:
            pvalues[column] = 1.0
        else:
            pvalues[column] = max(0.0 if np.isnan(p) else p for s, p in set_pvalues.items() if column not in s)
    return ICPResult(target, estimate, accepted, rejected, set_pvalues, pvalues)


def icp_data(batches: Sequence[Transitions], variable: int) -> list[np.ndarray]:
    """
    Arrange MDP transitions for ICP: columns ``[x^1_t, ..., x^d_t, a_t, x^variable_{t+1}]``.

    :param batches: One batch of transitions per environment.
    :param variable: The next-state variable to explain.
    :return: One array per environment; the target is the last column.
    """
    return [np.column_stack([b.states, b.actions, b.next_states[:, variable]]).astype(float) for b in batches]


#: Level of ICP's tests in the MDP pipeline. The paper leaves alpha open; with ~1000 samples per
#: environment every wrong set of the linear MDP gets p < 1e-15, so 0.01 costs no power and makes a
#: false rejection of one of the three true sets rarer than at causalicp's default 0.05.
MDP_ALPHA = 0.01


def find_parents(batches: Sequence[Transitions], alpha: float = MDP_ALPHA) -> list[ICPResult]:
    """
    Run ICP for every next-state variable (Algorithm 1, line 3), the candidates being ``(x_t, a_t)``.

    Column ``i < d`` of a result stands for ``x^i_t`` and column ``d`` for ``a_t``.

    :param batches: One batch of transitions per environment.
    :param alpha: Level of the tests (default :data:`MDP_ALPHA`).
    :return: One :class:`ICPResult` per state variable.
    """
    n_vars = batches[0].states.shape[1]
    return [fit_icp(icp_data(batches, i), target=n_vars + 1, alpha=alpha) for i in range(n_vars)]
