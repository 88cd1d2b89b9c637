"""
The benchmarks' per-run JSON records: written atomically, read through one function, and a record that does not
parse (a write cut short before records were atomic, a hand edit) is reported with a warning and run again.

A new benchmark stage needs three calls: :func:`is_recorded` to skip what is done, :func:`save_record` when a run
ends, :func:`load_records` to build its tables (take the runs under :func:`benchmarks.claims.claim`, or hand
``(path, job)`` pairs to :func:`benchmarks.jobs.run_jobs`, which does all of it).
"""

import argparse
import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_invariant_mbrl.files import write_atomically


class BrokenRecordWarning(UserWarning):
    """A record file exists but does not hold a JSON object: it is left out of the tables and run again."""


def save_record(path: Path, record: dict[str, Any], sort_keys: bool = False) -> Path:
    """
    Write ``record`` to ``path`` as JSON, atomically (a temporary file in the same folder, then ``os.replace``).

    :param sort_keys: Whether the keys are written sorted (at every level) rather than in the record's order.
    """
    return write_atomically(path, json.dumps(record, indent=1, sort_keys=sort_keys))


def read_record(path: Path) -> dict[str, Any] | None:
    """
    The record at ``path``; None when there is none, or when the file does not parse as a JSON object (then with a
    :class:`BrokenRecordWarning`: the run counts as not done, and it is run again).
    """
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None
    try:
        record = json.loads(text)
    except json.JSONDecodeError as error:
        reason = f"does not parse ({error})"
    else:
        if isinstance(record, dict):
            return record
        reason = f"holds a {type(record).__name__}, not a record"
    warnings.warn(f"{path} {reason}: left out, and run again", BrokenRecordWarning)
    return None


def is_recorded(path: Path) -> bool:
    """Whether the run recorded at ``path`` is done (its record exists and parses)."""
    return read_record(path) is not None


def load_records(folder: Path, pattern: str = "*.json") -> list[dict[str, Any]]:
    """Every record in ``folder`` matching ``pattern``, in file-name order; broken ones left out (with a warning)."""
    records = (read_record(path) for path in sorted(Path(folder).glob(pattern)))
    return [record for record in records if record is not None]


def rebuild_table(table: Callable[[list[dict[str, Any]]], str], runs: Path, output: Path) -> str:
    """``table`` of the records in ``runs``, written atomically to ``output``; the text is returned."""
    text = table(load_records(runs))
    write_atomically(output, text)
    return text


def records_parser(description: str, envs: list[str], seeds: list[int]) -> argparse.ArgumentParser:
    """The command line of a benchmark of one record per (env, ..., seed) run: ``--envs``, ``--seeds`` and ``--report``."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=envs, choices=envs)
    parser.add_argument("--seeds", nargs="+", type=int, default=seeds)
    parser.add_argument("--report", action="store_true", help="only rebuild the table from the records")
    return parser
