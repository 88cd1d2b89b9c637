"""benchmarks/machine.py: the stamp every benchmark record carries (CPU model, commit, library versions)."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from benchmarks import gpu_check
from benchmarks.machine import cpu_model, git_commit, record_sets_note
from tests.conftest import assert_stamped

CPUINFO = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Example CPU @ 2.00GHz
flags\t\t: fpu vme
"""


def test_cpu_model_reads_the_model_name_line_and_falls_back_without_the_file(tmp_path, monkeypatch):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(CPUINFO)
    assert cpu_model(cpuinfo) == "Example CPU @ 2.00GHz"
    monkeypatch.setattr("platform.processor", lambda: "")
    assert cpu_model(tmp_path / "missing") == "unknown"
    cpuinfo.write_text("processor\t: 0\n")  # no model line (some ARM kernels)
    monkeypatch.setattr("platform.processor", lambda: "aarch64")
    assert cpu_model(cpuinfo) == "aarch64"


def git(repo: Path, *args: str) -> str:
    command = ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args]
    return subprocess.run(command, cwd=repo, capture_output=True, text=True, check=True).stdout.strip()


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_commit_names_the_code_commit_and_says_when_tracked_files_differ(tmp_path):
    assert git_commit(tmp_path) == "unknown"  # not a checkout
    git(tmp_path, "init", "-q")
    assert git_commit(tmp_path) == "unknown"  # no commit yet
    (tmp_path / "a.py").write_text("x = 1\n")
    table = tmp_path / "benchmarks" / "results" / "table.md"
    table.parent.mkdir(parents=True)
    table.write_text("| a |\n")
    git(tmp_path, "add", "a.py", str(table))
    git(tmp_path, "commit", "-q", "-m", "first")
    head = git(tmp_path, "rev-parse", "--short", "HEAD")
    (tmp_path / "untracked.txt").write_text("a result file\n")  # untracked outputs do not make it dirty
    table.write_text("| b |\n")  # nor a table the benchmark rewrote
    assert git_commit(tmp_path) == head
    git(tmp_path, "commit", "-q", "-am", "a record lands")  # a results-only commit: the code's commit is unchanged
    assert git(tmp_path, "rev-parse", "--short", "HEAD") != head
    assert git_commit(tmp_path) == head
    (tmp_path / "a.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == head + "+dirty"
    git(tmp_path, "commit", "-q", "-am", "code")
    assert git_commit(tmp_path) == git(tmp_path, "rev-parse", "--short", "HEAD")


def test_the_gpu_check_record_carries_the_stamp(tmp_path):
    output = tmp_path / "gpu_check.json"
    assert gpu_check.main(["--dry-run", "--skip-tests", "--time-limit", "0", "--output", str(output)]) == 0
    record = json.loads(output.read_text())
    assert_stamped(record)
    assert record["commit"] == record["machine"]["commit"]


def test_record_sets_note_counts_the_sets_and_says_when_a_table_mixes_them():
    stamped = {"machine": {"library_set": "set-a"}}
    mixed = record_sets_note([stamped, stamped, {"returns": [1.0]}])
    assert "mixes record sets (2 set-a, 1 unstamped;" in mixed[0]
    assert "comes from one record set (2 set-a;" in record_sets_note([stamped, stamped])[0]
    assert "mixes" in record_sets_note([{}])[0]  # unstamped alone: the set is unknown
    assert record_sets_note([]) == []


def test_the_lock_file_pins_every_library_a_stamp_names():
    """`LOCKED=1 bash scripts/install.sh` installs requirements/lock.txt: it must fix every version the stamp reads."""
    from benchmarks.evidence_report import locked_versions
    from benchmarks.machine import VERSIONED

    pins = locked_versions()
    assert {name.lower() for name in VERSIONED} <= set(pins)
    assert pins["rliable"] and int(pins["pandas"].split(".")[0]) < 3  # rliable's arch<8 needs pandas 2
