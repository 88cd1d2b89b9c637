"""benchmarks/presets.py's run claims: two processes given the same command never run the same run."""

import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
spec = importlib.util.spec_from_file_location("presets_under_test", REPO / "benchmarks" / "presets.py")
presets = importlib.util.module_from_spec(spec)
spec.loader.exec_module(presets)


def test_a_run_is_claimed_once_and_a_recorded_one_never(tmp_path):
    record = tmp_path / "learning" / "SAC__Pendulum-v1__0.json"
    assert presets.claim(record)
    assert not presets.claim(record)  # claimed by a live process (this one)
    record.write_text("{}")
    record.with_suffix(".claim").unlink()
    assert not presets.claim(record)  # recorded


def test_a_dead_processs_claim_is_taken_over(tmp_path):
    record = tmp_path / "SAC__Pendulum-v1__1.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    record.with_suffix(".claim").write_text(dead.stdout.strip())
    assert presets.claim(record)
    assert record.with_suffix(".claim").read_text() == str(__import__("os").getpid())


def test_run_jobs_skips_the_runs_another_process_holds_and_releases_its_own(tmp_path):
    done = []
    held, free = tmp_path / "held.json", tmp_path / "free.json"
    held.with_suffix(".claim").write_text(str(__import__("os").getppid()))  # a live process that is not us
    jobs = [(held, (lambda: done.append("held") or {"x": 1},)), (free, (lambda: done.append("free") or {"x": 2},))]
    presets.run_jobs(jobs, "learning", lambda: "")
    assert done == ["free"] and free.exists() and not held.exists()
    assert not free.with_suffix(".claim").exists()
