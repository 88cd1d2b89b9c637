"""The resumable job loop of the benchmarks: run each job whose record is missing, under a claim, and record it."""

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.claims import claim, release
from benchmarks.machine import machine_stamp
from benchmarks.records import is_recorded, save_record

#: One job: the path of its record, and ``(function, *args)`` whose call returns the record.
Job = tuple[Path, tuple]


def run_jobs(jobs: list[Job], part: str, write: Callable[[], str]) -> None:
    """
    Run the jobs whose record is not there yet (or does not parse), one at a time: claim each just before it
    starts (:func:`benchmarks.claims.claim`, so that a second process with the same command runs the other jobs
    alongside), save its record with the machine's 1-minute load average (the machine is shared: how busy it was)
    and :func:`benchmarks.machine.machine_stamp` (runs repeat only on one machine and software), then ``write()``
    the tables; print them at the end.

    :param part: What the jobs are, for the progress lines.
    """
    jobs = [(path, job) for path, job in jobs if not is_recorded(path)]
    print(f"{len(jobs)} {part} runs to do", flush=True)
    for index, (path, (function, *job_args)) in enumerate(jobs, 1):
        if not claim(path):
            print(f"[{index}/{len(jobs)}] {path.stem}: recorded or running in another process, skipped", flush=True)
            continue
        start = time.perf_counter()
        try:
            record: dict[str, Any] = function(*job_args)
            save_record(path, {**record, "load_average_1min": os.getloadavg()[0], "machine": machine_stamp()})
        finally:
            release(path)
        rate = (
            f": {1000 * record['seconds_per_step']:.1f} ms/step" if isinstance(record.get("seconds_per_step"), float) else ""
        )
        returns = f", returns {[round(r) for r in record['returns']]}" if "returns" in record else ""
        print(f"[{index}/{len(jobs)}] {path.stem}{rate}{returns} ({time.perf_counter() - start:.0f} s)", flush=True)
        write()
    print(write())
