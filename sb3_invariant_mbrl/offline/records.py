"""
The offline commands' records on disk, kept so that ``--resume`` can trust them.

- Every file is written whole or not at all (:func:`atomic_output`: a temporary file in the same folder, then
  ``os.replace``), so a crash keeps the previous version.
- The settings a record was made with live beside it, in ``<output>_settings.json`` (:func:`begin_record`): a
  resume with other settings (the data's digest included) is refused in one line naming them. Only the run grid
  may grow on resume: more seeds, sizes or trainer labels (a label already recorded must keep its trainer and
  options).
- A CSV record is read row by row (:func:`read_record`): a row without its line end (a write cut short) or with a
  cell that does not parse is dropped, and :func:`complete_runs` keeps a run only when every row it should have
  is there once, so a damaged run runs again instead of being kept in part. A file whose header is not the
  command's is refused (and left as it is): it is not a record of this command.
"""

import csv
import io
import json
import os
import sys
from collections import Counter
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from sb3_invariant_mbrl.offline.errors import OfflineInputError

#: Columns that hold text or whole numbers in the offline CSVs; every other column is a float.
TEXT_COLUMNS = ("trainer", "test", "scheme")
INTEGER_COLUMNS = ("seed", "size", "horizon", "updates")


@contextmanager
def atomic_output(path: str | Path, binary: bool = False) -> Iterator[IO[Any]]:
    """
    A file object to write ``path`` through: a temporary file in the same folder, moved onto ``path`` with
    ``os.replace`` once the block ends without error (removed otherwise), so readers see the old file or the new
    one, never a part. Text mode uses ``newline=""`` (what ``csv`` needs).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        with open(temporary, "wb") if binary else open(temporary, "w", newline="") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def write_csv(rows: Sequence[Mapping[str, Any]], path: str | Path, fields: Sequence[str]) -> Path:
    """``rows`` under the header ``fields`` (other keys ignored), written atomically (:func:`atomic_output`)."""
    with atomic_output(path) as file:
        writer = csv.DictWriter(file, fieldnames=list(fields), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    return Path(path)


def column_types(fields: Sequence[str]) -> dict[str, type]:
    """The type each column of an offline CSV is read back as (:data:`TEXT_COLUMNS`, :data:`INTEGER_COLUMNS`, floats)."""
    return {name: str if name in TEXT_COLUMNS else int if name in INTEGER_COLUMNS else float for name in fields}


def read_record(path: str | Path, fields: Sequence[str], command: str) -> tuple[list[dict[str, Any]], int]:
    """
    The rows of a CSV record that are whole and parse (see :func:`column_types`), and how many rows were dropped.

    :raise OfflineInputError: When the file's header is not ``fields`` (the file is not a record of ``command``).
    """
    path = Path(path)
    if not path.exists():
        return [], 0
    try:
        text = path.read_text()
    except UnicodeDecodeError as error:
        raise OfflineInputError(_not_a_record(path, command, f"it is not text ({error})")) from error
    if not text:
        return [], 0
    lines = list(csv.reader(io.StringIO(text)))
    if lines[0] != list(fields):
        raise OfflineInputError(_not_a_record(path, command, f"its columns are {lines[0]}, not {list(fields)}"))
    types = column_types(fields)
    body = lines[1:-1] if not text.endswith("\n") else lines[1:]  # a last row without its line end was cut short
    rows = []
    for cells in body:
        try:
            if len(cells) != len(fields):
                raise ValueError(f"{len(cells)} cells")
            rows.append({name: types[name](cell) for name, cell in zip(fields, cells)})
        except ValueError:
            pass
    return rows, len(lines) - 1 - len(rows)


def _not_a_record(path: Path, command: str, why: str) -> str:
    return f"{path} is not a record of `{command}`: {why}. Use another --output, or rerun without --resume to replace it."


def complete_runs(
    rows: Iterable[Mapping[str, Any]], run_columns: Sequence[str], cell_columns: Sequence[str], cells: Iterable[tuple]
) -> set[tuple]:
    """
    The runs (values of ``run_columns``) whose rows hold each of ``cells`` (values of ``cell_columns``) exactly once
    and nothing else: the runs that are finished.
    """
    found: dict[tuple, Counter] = {}
    for row in rows:
        found.setdefault(tuple(row[c] for c in run_columns), Counter())[tuple(row[c] for c in cell_columns)] += 1
    expected = Counter(cells)
    return {run for run, seen in found.items() if seen == expected}


def settings_path(output: str | Path) -> Path:
    """Where the settings of the record ``output`` are kept: ``<output>_settings.json`` beside it."""
    output = Path(output)
    return output.with_name(output.stem + "_settings.json")


def write_json(path: str | Path, value: Any) -> Path:
    """``value`` as indented JSON, written atomically."""
    with atomic_output(path) as file:
        json.dump(value, file, indent=1, sort_keys=True)
        file.write("\n")
    return Path(path)


def _json_value(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples become lists), so that recorded and current settings compare."""
    return json.loads(json.dumps(value))


def _read_settings(path: Path) -> dict[str, Any]:
    try:
        recorded = json.loads(path.read_text())
        if not (isinstance(recorded.get("settings"), dict) and isinstance(recorded.get("trainers"), dict)):
            raise ValueError("no settings and trainers entries")
    except (ValueError, AttributeError, OSError) as error:
        raise OfflineInputError(
            f"Cannot read the settings record {path} ({error}); rerun without --resume (starts over) or use another --output."
        ) from error
    return recorded


def _differences(recorded: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """
    ``'NAME recorded (now current)'`` for each setting, and each trainer label, that both hold and that differs (a
    setting the record predates is :func:`begin_record`'s warning, not a difference).
    """
    show = json.dumps
    differences = [
        f"{name} {show(recorded['settings'][name])} (now {show(value)})"
        for name, value in current["settings"].items()
        if name in recorded["settings"] and recorded["settings"][name] != value
    ]
    differences += [
        f"trainer {label} {show(recorded['trainers'][label])} (now {show(choice)})"
        for label, choice in current["trainers"].items()
        if label in recorded["trainers"] and recorded["trainers"][label] != choice
    ]
    return differences


def begin_record(
    output: str | Path,
    settings: Mapping[str, Any],
    trainers: Mapping[str, Any],
    resume: bool,
    start_fresh: Callable[[], None],
) -> bool:
    """
    Open the record ``output`` before the first run.

    With ``resume`` and a settings file, refuse ``settings`` or a recorded trainer label's choice that differ from
    the recorded ones; new trainer labels are added, and a setting the file predates is warned about and recorded.
    With ``resume`` and results but no settings file (a record of an older version), warn and record these settings.
    Otherwise ``start_fresh()`` empties the results first, then the settings are written (so the settings file never
    speaks for older results).

    :param settings: What the results depend on, by option name (e.g. ``{"--horizons": [1, 3]}``).
    :param trainers: Each trainer label's trainer and options.
    :return: Whether the stored results are to be kept (a resume).
    :raise OfflineInputError: For a resume whose settings differ, or an unreadable settings file.
    """
    path = settings_path(output)
    current = _json_value({"settings": dict(settings), "trainers": dict(trainers)})
    if resume and path.exists():
        recorded = _read_settings(path)
        differences = _differences(recorded, current)
        if differences:
            raise OfflineInputError(
                f"--resume: {output} was recorded with other settings: {'; '.join(differences)}. Rerun with the recorded "
                "settings, without --resume (starts over), or with another --output."
            )
        unchecked = [name for name in current["settings"] if name not in recorded["settings"]]
        if unchecked:
            print(
                f"warning: {path.name} was written by an older version that did not record {', '.join(unchecked)}; "
                "resuming without checking the stored results against it.",
                file=sys.stderr,
            )
        current["trainers"] = {**recorded["trainers"], **current["trainers"]}
    elif resume and Path(output).exists():
        print(
            f"warning: {output} has no settings record {path.name} (made by an older version); resuming it as if it had "
            "been made with these settings.",
            file=sys.stderr,
        )
    else:
        start_fresh()
    write_json(path, current)
    return resume


@dataclass
class RecordFile:
    """
    One CSV of a :class:`RunRecord`.

    :param path: The CSV.
    :param fields: Its columns.
    :param cell_columns: The columns that tell a run's rows apart (e.g. ``("test", "horizon")``; none: one row a run).
    :param cells: The values of ``cell_columns`` that a finished run has one row each of.
    """

    path: Path
    fields: Sequence[str]
    cell_columns: Sequence[str] = ()
    cells: Collection[tuple] = ((),)
    rows: list[dict[str, Any]] = field(default_factory=list)


class RunRecord:
    """
    The CSV files a command writes after every run, as one record: a run counts as finished only when every file
    holds all its rows (a crash between two files' writes leaves a run that runs again, not one file behind).

    :param command: The command's name, for messages.
    :param files: The CSVs; the first one's path names the record (and its settings file).
    :param run_columns: The columns that name a run.
    """

    def __init__(
        self, command: str, files: Sequence[RecordFile], run_columns: Sequence[str] = ("trainer", "seed", "size")
    ) -> None:
        self.command = command
        self.files = list(files)
        self.run_columns = tuple(run_columns)
        self.finished: set[tuple] = set()

    def begin(self, settings: Mapping[str, Any], trainers: Mapping[str, Any], resume: bool) -> None:
        """
        On resume, read the files (refusing one that is not this command's record), then :func:`begin_record`, then keep
        the finished runs only (rewriting the files where anything was dropped).
        """
        unreadable = 0
        if resume:
            for file in self.files:
                file.rows, dropped = read_record(file.path, file.fields, self.command)
                unreadable += dropped
        if begin_record(self.files[0].path, settings, trainers, resume, self.write):
            self._keep_finished(unreadable)

    def _run(self, row: Mapping[str, Any]) -> tuple:
        return tuple(row[c] for c in self.run_columns)

    def _keep_finished(self, unreadable: int) -> None:
        self.finished = set.intersection(
            *(complete_runs(file.rows, self.run_columns, file.cell_columns, file.cells) for file in self.files)
        )
        unfinished = sorted({self._run(row) for file in self.files for row in file.rows} - self.finished, key=str)
        for file in self.files:
            file.rows = [row for row in file.rows if self._run(row) in self.finished]
        if unfinished or unreadable:
            runs = ", ".join(" ".join(map(str, run)) for run in unfinished)
            print(
                f"warning: {self.files[0].path}: dropped {unreadable} unreadable row(s) and the rows of {len(unfinished)} "
                f"unfinished run(s){f' ({runs})' if runs else ''}; what is missing runs again.",
                file=sys.stderr,
            )
            self.write()

    def done(self, *run: Any) -> bool:
        """Whether the run named by the values of ``run_columns`` is finished."""
        return tuple(run) in self.finished

    def add(self, *rows: Sequence[Mapping[str, Any]]) -> None:
        """A finished run's rows, one sequence per file (in ``files`` order), written at once."""
        for file, new in zip(self.files, rows, strict=True):
            file.rows.extend(dict(row) for row in new)
        self.write()

    def write(self) -> None:
        """Every file, each atomically, in ``files`` order."""
        for file in self.files:
            write_csv(file.rows, file.path, file.fields)
