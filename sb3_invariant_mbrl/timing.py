"""Cheap wall-clock accounting of where training time goes, read by the benchmarks."""

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager

import torch as th


class PhaseTimer:
    """
    Accumulates wall seconds per named phase. On a GPU, phases are timed without synchronizing by default, so
    they show where the Python side waits rather than kernel time; with ``synchronize=True`` (the benchmarks'
    ``--device cuda``) the device is synchronized at both ends of every phase, so each phase gets its own
    kernel time (at the cost of the overlap the asynchronous launches would give).

    :param synchronize: Synchronize the CUDA device around every measured phase (ignored without CUDA).
    """

    def __init__(self, synchronize: bool = False) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.synchronize = synchronize

    def _sync(self) -> None:
        if self.synchronize and th.cuda.is_available():
            th.cuda.synchronize()

    @contextmanager
    def measure(self, phase: str) -> Iterator[None]:
        self._sync()
        start = time.perf_counter()
        try:
            yield
        finally:
            self._sync()
            self.seconds[phase] += time.perf_counter() - start

    def reset(self) -> None:
        self.seconds.clear()
