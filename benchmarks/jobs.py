"""The resumable job loop of the benchmarks: run each job whose record is missing, under a claim, and record it."""

import inspect
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.claims import claim, release
from benchmarks.machine import REPO, machine_stamp
from benchmarks.records import is_recorded, save_record
from benchmarks.run_state import RunCheckpoint

#: One job: the path of its record, and ``(function, *args)`` whose call returns the record.
Job = tuple[Path, tuple]


def commit_record(path: Path, repo: Path = REPO) -> None:
    """``git commit`` the record at ``path`` alone, in ``repo`` (a message naming it); a failure is printed, not raised."""
    relative = Path(path).resolve().relative_to(repo)
    message = f"Record: {relative.stem.replace('__', ', ')} ({relative.parent})"
    for command in (["add", "--", str(relative)], ["commit", "-q", "-m", message, "--", str(relative)]):
        done = subprocess.run(["git", *command], cwd=repo, capture_output=True, text=True)
        if done.returncode != 0:
            print(f"git {command[0]} {relative} failed: {done.stderr.strip()}", flush=True)
            return


def run_jobs(
    jobs: list[Job], part: str, write: Callable[[], str], commit: bool = False, checkpoints: Path | None = None
) -> None:
    """
    Run the jobs whose record is not there yet (or does not parse), one at a time: claim each just before it
    starts (:func:`benchmarks.claims.claim`, so that a second process with the same command runs the other jobs
    alongside), save its record with the machine's 1-minute load average (the machine is shared: how busy it was)
    and :func:`benchmarks.machine.machine_stamp` (runs repeat only on one machine and software), then ``write()``
    the tables; print them at the end.

    A job whose function takes a ``checkpoint`` argument gets the :class:`~benchmarks.run_state.RunCheckpoint` of
    its record: a run killed before (its claim died with it) resumes from its last checkpoint, and the checkpoint is
    deleted once the record is saved (and committed, with ``commit``).

    :param part: What the jobs are, for the progress lines.
    :param commit: ``git commit`` each record as soon as it is saved (:func:`commit_record`).
    :param checkpoints: Where the runs' checkpoints go (default :func:`benchmarks.run_state.checkpoint_root`).
    """
    jobs = [(path, job) for path, job in jobs if not is_recorded(path)]
    print(f"{len(jobs)} {part} runs to do", flush=True)
    for index, (path, (function, *job_args)) in enumerate(jobs, 1):
        if not claim(path):
            print(f"[{index}/{len(jobs)}] {path.stem}: recorded or running in another process, skipped", flush=True)
            continue
        start = time.perf_counter()
        keywords: dict[str, Any] = {}
        if "checkpoint" in inspect.signature(function).parameters:
            keywords["checkpoint"] = RunCheckpoint.for_record(path, checkpoints)
        try:
            record: dict[str, Any] = function(*job_args, **keywords)
            save_record(path, {**record, "load_average_1min": os.getloadavg()[0], "machine": machine_stamp()})
            if commit:
                commit_record(path)
            if "checkpoint" in keywords:
                keywords["checkpoint"].delete()
        finally:
            release(path)
        rate = (
            f": {1000 * record['seconds_per_step']:.1f} ms/step" if isinstance(record.get("seconds_per_step"), float) else ""
        )
        returns = f", returns {[round(r) for r in record['returns']]}" if "returns" in record else ""
        resumed = f", resumed from {record['resumed_from']}" if record.get("resumed_from") else ""
        print(f"[{index}/{len(jobs)}] {path.stem}{rate}{returns}{resumed} ({time.perf_counter() - start:.0f} s)", flush=True)
        write()
    print(write())
