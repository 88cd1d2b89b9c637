"""
Summaries of repeated measurements (seeds, repeats): mean, standard deviation and standard error, a t-interval,
and Welch's interval for a difference of means. The benchmarks' tables and the offline reports use these, so that
every "mean ± std. error" in the project is computed one way.
"""

import math
from collections.abc import Sequence

import numpy as np


def mean_std_sem(values: Sequence[float], lone: float = math.nan) -> tuple[float, float, float]:
    """
    Mean, sample standard deviation (``ddof=1``) and standard error of the mean (std / sqrt(n)).

    :param values: One value per seed (or repeat); at least one.
    :param lone: The standard deviation and error given for a single value (NaN: undefined; 0.0 where a table prints it).
    :return: ``(mean, std, sem)``.
    """
    array = np.asarray(values, dtype=float)
    if array.size == 0:
        raise ValueError("mean_std_sem needs at least one value")
    if array.size < 2:
        return float(array.mean()), lone, lone
    std = float(array.std(ddof=1))
    return float(array.mean()), std, std / math.sqrt(array.size)


def mean_sem(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean; the error is NaN for a single value."""
    mean, _, sem = mean_std_sem(values)
    return mean, sem


def format_mean_sem(values: Sequence[float], digits: int = 1, lone_value: bool = False) -> str:
    """
    ``"mean ± sem"`` with ``digits`` decimals.

    :param lone_value: Whether a single value is written alone (``"12.3"``) rather than as ``"12.3 ± nan"``.
    """
    mean, sem = mean_sem(values)
    if lone_value and len(values) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {sem:.{digits}f}"


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float, float]:
    """``(mean, sem, lower, upper)``: the two-sided t-interval of the mean (NaN error and bounds for a single value)."""
    from scipy import stats

    mean, sem = mean_sem(values)
    if math.isnan(sem):
        return mean, math.nan, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + confidence / 2, len(values) - 1)) * sem
    return mean, sem, mean - half, mean + half


def welch_difference(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``a`` minus mean of ``b``, and its two-sided Welch interval (independent samples, unequal variances)."""
    from scipy import stats

    a_array, b_array = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    va, vb = a_array.var(ddof=1) / len(a_array), b_array.var(ddof=1) / len(b_array)
    dof = (
        (va + vb) ** 2 / (va**2 / (len(a_array) - 1) + vb**2 / (len(b_array) - 1))
        if va + vb > 0
        else len(a_array) + len(b_array) - 2
    )
    half = stats.t.ppf(0.5 + confidence / 2, dof) * math.sqrt(va + vb)
    diff = float(a_array.mean() - b_array.mean())
    return diff, diff - half, diff + half
