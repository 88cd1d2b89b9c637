"""
The field's statistics for a few runs per env (Agarwal et al., "Deep RL at the Edge of the Statistical Precipice",
2021), through their ``rliable`` package: the interquartile mean (IQM) and the probability of improvement, each with
a stratified-bootstrap 95% interval (runs resampled within each env), and performance profiles.

A bootstrap of 10,000 resamples takes seconds, and a report needs dozens, so each estimate is kept in a small JSON
cache beside the report, keyed by a hash of everything it depends on (the scores, the statistic, the resamples and
the bootstrap's seed). Every estimate has its own seeded generator, so any one cached estimate can be computed again
on its own and must come out the same (``tests/test_evidence_report.py`` does so): the cache saves time, it cannot
hold a number that rliable would not give for those scores.
"""

import hashlib
import json
import logging
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_invariant_mbrl.files import write_atomically

#: Resamples of the IQM's intervals, and of the probability of improvement's (rliable's README uses 2,000 for the
#: latter, whose statistic is a Mann-Whitney test per env).
IQM_REPS = 10_000
IMPROVEMENT_REPS = 2_000
#: The seed of every bootstrap's generator.
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its 95% interval."""

    value: float
    low: float
    high: float

    def above(self, threshold: float) -> bool:
        """Whether the interval lies wholly above ``threshold``."""
        return self.low > threshold

    def below(self, threshold: float) -> bool:
        """Whether the interval lies wholly below ``threshold``."""
        return self.high < threshold


@contextmanager
def seeded_bootstrap(seed: int) -> Iterator[None]:
    """
    Run rliable's bootstraps with NumPy's global generator seeded by ``seed`` (and put back after): rliable 1.2's
    ``StratifiedBootstrap`` draws its resamples from it whatever ``random_state`` says. The root logger's handlers are
    put back too.
    """
    from absl import logging as absl_logging  # rliable's logging

    # absl's handler keeps the sys.stderr of its import and closes that stream when logging's handlers are shut down
    # unless it is the process's own: under a capture (pytest), a later shutdown would close the capture's file
    absl_logging.get_absl_handler().python_handler.stream = sys.__stderr__
    state, handlers = np.random.get_state(), list(logging.root.handlers)
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch's notice about RandomState, which rliable passes
            yield
    finally:
        np.random.set_state(state)
        # rliable logs through absl, whose first call runs logging.basicConfig(): a root handler on the sys.stderr of
        # that moment (in a test, a capture that is closed later). Leave the root logger as it was.
        logging.root.handlers[:] = handlers


def _iqm(scores: np.ndarray) -> np.ndarray:
    from rliable import metrics

    return np.array([metrics.aggregate_iqm(scores)])


def compute(statistic: str, arrays: list[np.ndarray], reps: int, seed: int = BOOTSTRAP_SEED) -> Estimate:
    """
    rliable's estimate of ``statistic`` with its stratified-bootstrap 95% percentile interval.

    :param statistic: ``"iqm"`` (``arrays``: one ``(runs, envs)`` array) or ``"improvement"`` (``arrays``: X's and Y's
        ``(runs, envs)`` arrays, the same shape: P(X > Y), averaged over envs).
    :param reps: Bootstrap resamples.
    """
    from rliable import library, metrics

    if statistic == "iqm":
        data: Any = {"x": arrays[0]}
        function = _iqm
    elif statistic == "improvement":
        data = {"x": tuple(arrays)}
        function = metrics.probability_of_improvement
    else:
        raise ValueError(f"unknown statistic {statistic!r}: 'iqm' or 'improvement'")
    with seeded_bootstrap(seed):
        points, intervals = library.get_interval_estimates(data, function, reps=reps, random_state=np.random.RandomState(seed))
    value, (low, high) = np.ravel(points["x"])[0], np.ravel(intervals["x"])
    return Estimate(float(value), float(low), float(high))


def cache_key(statistic: str, arrays: list[np.ndarray], reps: int, seed: int) -> str:
    arrays_text = [np.asarray(array, dtype=float).round(9).tolist() for array in arrays]
    text = json.dumps(dict(statistic=statistic, arrays=arrays_text, reps=reps, seed=seed))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class IntervalCache:
    """
    :func:`compute`'s estimates, kept in ``path`` (JSON: key -> the estimate and its inputs); :meth:`save` writes only
    those used since loading, so the file holds exactly what the report shows.
    """

    def __init__(self, path: Path | None, iqm_reps: int = IQM_REPS, improvement_reps: int = IMPROVEMENT_REPS) -> None:
        self.path = path
        self.iqm_reps, self.improvement_reps = iqm_reps, improvement_reps
        self.entries: dict[str, dict[str, Any]] = {}
        if path is not None and Path(path).exists():
            self.entries = json.loads(Path(path).read_text())
        self.used: dict[str, dict[str, Any]] = {}

    def estimate(self, statistic: str, arrays: list[np.ndarray], reps: int, seed: int = BOOTSTRAP_SEED) -> Estimate:
        arrays = [np.asarray(array, dtype=float).round(9) for array in arrays]  # what the key and the file hold
        key = cache_key(statistic, arrays, reps, seed)
        entry = self.used.get(key) or self.entries.get(key)
        if entry is None:
            estimate = compute(statistic, arrays, reps, seed)
            entry = dict(
                statistic=statistic,
                reps=reps,
                seed=seed,
                arrays=[array.round(9).tolist() for array in arrays],
                estimate=[estimate.value, estimate.low, estimate.high],
            )
        self.used[key] = entry
        return Estimate(*entry["estimate"])

    def iqm(self, scores: np.ndarray, reps: int | None = None) -> Estimate:
        """The IQM of ``scores`` (``(runs, envs)``), over every run of every env, with its interval."""
        return self.estimate("iqm", [scores], reps or self.iqm_reps)

    def improvement(self, x: np.ndarray, y: np.ndarray) -> Estimate:
        """P(X > Y), rliable's probability of improvement, with its interval."""
        return self.estimate("improvement", [x, y], self.improvement_reps)

    def save(self) -> None:
        if self.path is not None:
            write_atomically(self.path, json.dumps(dict(sorted(self.used.items())), indent=0) + "\n")
