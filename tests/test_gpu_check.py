"""python -m benchmarks.gpu_check: it refuses without CUDA, its dry run writes the whole record; the timing script on CUDA."""

import copy
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

from benchmarks import gpu_check

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(th.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_refuses_in_one_line_without_cuda(tmp_path, capsys):
    assert gpu_check.main(["--output", str(tmp_path / "record.json")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "no CUDA device" in error and "--dry-run" in error
    assert not list(tmp_path.iterdir())  # nothing written


def test_dry_run_runs_the_tests_and_every_row_and_writes_the_record(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):  # compiling takes minutes on a CPU: the compiled rows fall back, and must say so
        raise RuntimeError("no compiler in this test")

    monkeypatch.setattr(th, "compile", refuse)
    output = tmp_path / "gpu_check.json"
    assert gpu_check.main(["--dry-run", "--output", str(output)]) == 0
    record = json.loads(output.read_text())
    assert record["complete"] and record["dry_run"] and record["device"] == "CPU"
    tests = record["tests"]
    assert tests["returncode"] == 0 and tests["failed"] == tests["errors"] == 0
    assert tests["skipped"] == len(tests["skips"]) >= 5 and tests["passed"] == 0  # without CUDA every cuda test skips
    agents = [*gpu_check.EAGER_AGENTS, *gpu_check.COMPILED_AGENTS]
    assert [row["agent"] for row in record["timings"]] == agents
    for row in record["timings"]:
        assert row["env"] == "Pendulum-v1" and row["ms_per_env_step"] > 0
        assert (row["ms_per_model_update"] is None) == (row["agent"] == "SAC")
    compiled = [row for row in record["timings"] if row["agent"] in gpu_check.COMPILED_AGENTS]
    assert all("critic loss" in row["fell_back"] and "value expansion" in row["fell_back"] for row in compiled)
    table = output.with_suffix(".md").read_text()
    assert "dry run" in table and "fell back to eager" in table and "Incomplete" not in table
    assert len(re.findall(r"^\| InvariantSACSVG-H3 fused \| \d", table, flags=re.M)) == 1


def test_rows_past_the_time_limit_are_recorded_as_skipped(tmp_path):
    output = tmp_path / "gpu_check.json"
    assert gpu_check.main(["--dry-run", "--skip-tests", "--time-limit", "0", "--output", str(output)]) == 0
    record = json.loads(output.read_text())
    assert record["tests"] is None and all("skipped: --time-limit" in row["note"] for row in record["timings"])
    assert len(record["timings"]) == len(gpu_check.EAGER_AGENTS) + len(gpu_check.COMPILED_AGENTS)


def test_the_record_is_written_atomically(tmp_path, monkeypatch):
    path = tmp_path / "record.json"
    settings = dict(preset="cpu", envs=[], steps=1, warmup_steps=0, random_steps=1)
    record = dict(device="CPU", torch="x", cuda=None, commit="c", date="d", dry_run=True, settings=settings, tests=None)
    gpu_check.save({**record, "timings": [], "complete": False}, path)
    table = path.with_suffix(".md").read_text()

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        gpu_check.save({**record, "timings": [], "complete": True}, path)
    assert json.loads(path.read_text())["complete"] is False and path.with_suffix(".md").read_text() == table
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json", "record.md"]  # no temporary file left behind


def test_junit_summary_counts_every_outcome(tmp_path):
    report = tmp_path / "junit.xml"
    report.write_text(
        '<?xml version="1.0"?><testsuites><testsuite name="pytest">'
        '<testcase classname="tests.a" name="ok"/>'
        '<testcase classname="tests.a" name="broken"><failure message="x"/></testcase>'
        '<testcase classname="tests.b" name="crashed"><error message="y"/></testcase>'
        '<testcase classname="tests.b" name="later"><skipped message="z"/></testcase>'
        "</testsuite></testsuites>"
    )
    summary = gpu_check.junit_summary(report)
    assert (summary["passed"], summary["failed"], summary["errors"], summary["skipped"]) == (1, 1, 1, 1)
    assert summary["failures"] == ["tests.a::broken", "tests.b::crashed"] and summary["skips"] == ["tests.b::later"]


def test_every_file_with_cuda_tests_is_run_by_the_check():
    marked = {f"tests/{path.name}" for path in (REPO / "tests").glob("test_*.py") if "pytest.mark.cuda" in path.read_text()}
    assert marked == set(gpu_check.CUDA_TEST_FILES)


@pytest.mark.cuda
def test_timing_script_runs_on_cuda(tmp_path):
    output = tmp_path / "timing.md"
    command = [sys.executable, "-m", "benchmarks.step_timing", "--env", "Pendulum-v1", "--steps", "10", "--repeats", "1"]
    command += ["--updates", "1", "--device", "cuda", "--output", str(output)]
    environment = gpu_check.repo_environment()
    completed = subprocess.run(command, cwd=REPO, env=environment, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr[-2000:]
    table = output.read_text()
    assert "device cuda" in table and "| InvariantSACSVG-H3 |" in table
    assert output.with_suffix(".csv").exists()


def test_a_test_run_past_its_timeout_keeps_the_lines_of_the_tests_that_finished(monkeypatch):
    def too_slow(command, timeout, **kwargs):
        raise subprocess.TimeoutExpired(command, timeout, output=b"tests/test_a.py::test_one[cuda] PASSED\n")

    monkeypatch.setattr(subprocess, "run", too_slow)
    result = gpu_check.run_cuda_tests(timeout=7)
    assert result["returncode"] is None and result["note"] == "timed out after 7 s"
    assert "test_one[cuda] PASSED" in result["output_tail"]


def test_the_sac_baseline_leaves_the_preset_tables_as_they_were():
    from sb3_invariant_mbrl.algorithms.presets import SAC_SVG_PRESETS

    before = copy.deepcopy(SAC_SVG_PRESETS)
    model = gpu_check.make_agent("SAC", "Pendulum-v1", "cpu", "cpu", random_steps=10, buffer_size=100)
    assert type(model).__name__ == "SAC" and model.policy_kwargs["use_sde"] is False  # SB3 wrote into its own copy
    assert SAC_SVG_PRESETS == before
