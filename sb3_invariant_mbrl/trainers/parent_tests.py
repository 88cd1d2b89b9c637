"""
A parent test whose threshold is a statistical one (issue 40): an edge ``j -> i`` stays when dropping input ``j``
raises variable ``i``'s one-step squared error by more than chance allows at the sample size, with the false
discovery rate controlled over all the edges tested.

Per transition ``t`` (one per scored window, so the transitions are distinct draws) the paired difference
``d_t = e_t(i | all but j) - e_t(i | all)`` is taken; the one-sided paired test of ``E[d] > 0`` uses the normal
approximation of the t statistic (hundreds of transitions or more), and Benjamini and Hochberg's step-up procedure
keeps the edges whose p-values pass at level ``fdr``. With more data the same real effect gives a larger statistic,
so the mask grows denser where the dynamics need it; an input with no effect has ``E[d] = 0`` whatever ``N``, so at
most a share ``fdr`` of the kept edges are such inputs in expectation.

A floor on the effect keeps out edges that are significant but negligible (a fitted network's small reliance on a
proxy). The effect is the mean rise ``mean(d)`` over a per-variable scale: the variable's error with every input (the
relative rise, :func:`relative_rise`), or the variance of its one-step change (the share of that variance the input
explains, :func:`change_variance`), which does not grow large where a variable is fit almost exactly.
"""

import torch as th


def paired_improvement_pvalues(full_errors: th.Tensor, dropped_errors: th.Tensor) -> th.Tensor:
    """
    One-sided p-values of "dropping the input raises the error", per (variable, input).

    :param full_errors: ``(n, obs_dim)``: each transition's squared error of each variable with every input.
    :param dropped_errors: ``(n, obs_dim, inputs)``: the same with each input dropped in turn.
    :return: ``(obs_dim, inputs)``: ``1 - Phi(t)`` with ``t = mean(d) / (std(d) / sqrt(n))``; 0.5 where ``d`` is 0
        throughout (no evidence either way), 0 where it is a positive constant.
    """
    n = full_errors.shape[0]
    if n < 2:
        raise ValueError(f"the paired test needs at least 2 transitions, got {n}")
    differences = dropped_errors - full_errors.unsqueeze(-1)
    mean = differences.mean(dim=0)
    std = differences.std(dim=0, unbiased=True)
    statistic = th.where(std > 0, mean / (std / n**0.5), th.where(mean > 0, th.inf, th.zeros_like(mean)))
    return 1.0 - th.special.ndtr(statistic)


def benjamini_hochberg(pvalues: th.Tensor, fdr: float, tested: th.Tensor | None = None) -> th.Tensor:
    """
    Benjamini-Hochberg's step-up procedure: which of ``pvalues`` are discoveries at false discovery rate ``fdr``.

    :param tested: Boolean, the same shape: the hypotheses tested (default all); the others are never discoveries
        and do not count in the number of tests.
    :return: Boolean, the shape of ``pvalues``.
    """
    if not 0.0 < fdr < 1.0:
        raise ValueError(f"fdr must be in (0, 1), got {fdr}")
    tested = th.ones_like(pvalues, dtype=th.bool) if tested is None else tested
    values = pvalues[tested]
    count = values.numel()
    discoveries = th.zeros_like(pvalues, dtype=th.bool)
    if count == 0:
        return discoveries
    ordered, order = th.sort(values)
    below = ordered <= fdr * th.arange(1, count + 1, device=values.device, dtype=values.dtype) / count
    passed = th.zeros(count, dtype=th.bool, device=values.device)
    if below.any():
        largest = int(th.nonzero(below).max())
        passed[order[: largest + 1]] = True
    discoveries[tested] = passed
    return discoveries


def relative_rise(full_errors: th.Tensor, dropped_errors: th.Tensor) -> th.Tensor:
    """
    The mean relative rise of the error when each input is dropped, ``mean(dropped - full) / mean(full)``, per
    (variable, input), ``(obs_dim, inputs)``; the arguments as :func:`paired_improvement_pvalues`'.
    """
    return scaled_rise(full_errors, dropped_errors, full_errors.mean(dim=0))


def scaled_rise(full_errors: th.Tensor, dropped_errors: th.Tensor, scale: th.Tensor) -> th.Tensor:
    """
    The mean rise of the error when each input is dropped over a per-variable ``scale`` (``(obs_dim,)``),
    ``mean(dropped - full) / scale``, ``(obs_dim, inputs)``; the errors as :func:`paired_improvement_pvalues`'.
    """
    rise = (dropped_errors - full_errors.unsqueeze(-1)).mean(dim=0)
    return rise / scale.clamp_min(1e-12).unsqueeze(-1)


def change_variance(observations: th.Tensor, next_observations: th.Tensor) -> th.Tensor:
    """Per state variable, the variance of its one-step change ``next - current`` over the transitions, ``(obs_dim,)``."""
    return (next_observations - observations).var(dim=0, unbiased=True)


def significant_edges(
    full_errors: th.Tensor,
    dropped_errors: th.Tensor,
    fdr: float,
    min_rise: float,
    tested: th.Tensor | None = None,
    scale: th.Tensor | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """
    The edges the test keeps: significant at false discovery rate ``fdr`` (:func:`benjamini_hochberg` over the
    ``tested`` edges) and with a rise of at least ``min_rise`` over ``scale``.

    :param scale: Per variable, what the rise is measured against (:func:`scaled_rise`); None: the variable's error
        with every input, the :func:`relative_rise`.
    :return: The kept edges (boolean, ``(obs_dim, inputs)``; untested edges are False) and the p-values.
    """
    pvalues = paired_improvement_pvalues(full_errors, dropped_errors)
    scale = full_errors.mean(dim=0) if scale is None else scale
    kept = benjamini_hochberg(pvalues, fdr, tested) & (scaled_rise(full_errors, dropped_errors, scale) >= min_rise)
    return kept, pvalues
