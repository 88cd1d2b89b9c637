"""
The long benchmarks' run claims (benchmarks/claims.py: two processes given the same command never run the same run,
and a claim dies with its holder), their records (benchmarks/records.py: atomic writes; a broken record is run again)
and verdict lines.
"""

import json
import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from benchmarks import causal, claims, compare_algorithms, invariance, jobs, presets_vs_sac, records
from tests.conftest import assert_stamped

REPO = Path(__file__).resolve().parents[1]


class Holder:
    """A child process that claims ``record`` (benchmarks.claims) and holds it until killed."""

    def __init__(self, record: Path):
        code = (
            "import sys, time\n"
            "from benchmarks.claims import claim\n"
            f"print(claim(__import__('pathlib').Path({str(record)!r})), flush=True)\n"
            "time.sleep(600)\n"
        )
        self.process = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True)
        assert self.process.stdout.readline().strip() == "True"  # it holds the claim now

    def kill_and_leave_a_zombie(self) -> None:
        """``kill -9``, not reaped: the pid stays taken (a zombie), as right after a crash under a parent that waits late."""
        self.process.send_signal(signal.SIGKILL)
        status = Path(f"/proc/{self.process.pid}/status")
        for _ in range(500):
            if "zombie" in status.read_text():
                return
            time.sleep(0.01)
        raise AssertionError("the killed holder did not become a zombie")

    def close(self) -> None:
        self.process.kill()
        self.process.wait()


@pytest.fixture
def holder(tmp_path):
    made = []

    def make(record: Path) -> Holder:
        made.append(Holder(record))
        return made[-1]

    yield make
    for one in made:
        one.close()


def test_a_run_is_claimed_once_and_a_recorded_one_never(tmp_path):
    record = tmp_path / "learning" / "SAC__Pendulum-v1__0.json"
    assert claims.claim(record)
    assert not claims.claim(record)  # held (by this process)
    record.write_text("{}")
    claims.release(record)
    assert not record.with_suffix(".claim").exists()
    assert not claims.claim(record)  # recorded


def test_a_claim_held_by_a_live_process_blocks_whatever_its_file_says(tmp_path, holder):
    record = tmp_path / "SAC__Pendulum-v1__1.json"
    holder(record)
    assert not claims.claim(record)
    record.with_suffix(".claim").write_text("")  # as between a holder's creating the file and writing its pid
    assert not claims.claim(record)


def test_after_kill_9_of_the_holder_a_restart_takes_the_run(tmp_path, holder):
    record = tmp_path / "SAC__Pendulum-v1__2.json"
    held = holder(record)
    held.kill_and_leave_a_zombie()  # os.kill(pid, 0) still succeeds on it
    assert claims.claim(record)
    claims.release(record)


def test_a_stale_claim_file_naming_a_live_unrelated_process_does_not_block(tmp_path):
    record = tmp_path / "SAC__Pendulum-v1__3.json"
    record.with_suffix(".claim").write_text(str(os.getppid()))  # left by a dead claimer whose pid was reused
    assert claims.claim(record)
    assert record.with_suffix(".claim").read_text() == str(os.getpid())  # for a reader only
    claims.release(record)


def test_a_claim_made_after_the_record_landed_is_dropped(tmp_path, monkeypatch):
    record = tmp_path / "SAC__Pendulum-v1__4.json"
    real_flock = claims.fcntl.flock

    def record_then_lock(*args):  # another process records the run between the check and the claim
        record.write_text("{}")
        return real_flock(*args)

    monkeypatch.setattr(claims.fcntl, "flock", record_then_lock)
    assert not claims.claim(record)
    assert not record.with_suffix(".claim").exists() and record not in claims._held


def test_run_jobs_skips_the_runs_another_process_holds_and_releases_its_own(tmp_path, holder):
    done = []
    held, free = tmp_path / "held.json", tmp_path / "free.json"
    holder(held)
    work = [(held, (lambda: done.append("held") or {"x": 1},)), (free, (lambda: done.append("free") or {"x": 2},))]
    jobs.run_jobs(work, "learning", lambda: "")
    assert done == ["free"] and json.loads(free.read_text())["x"] == 2 and not held.exists()
    assert not free.with_suffix(".claim").exists()
    assert_stamped(json.loads(free.read_text()))


def test_compare_algorithms_skips_a_run_another_process_holds_and_releases_its_own(tmp_path, monkeypatch, holder):
    trained = []

    def fake_run_one(algorithm, env_id, seed, checkpoints, eval_episodes, agent):
        trained.append((seed, agent))
        return {"returns": [1.0], "seconds_per_step": 0.001}

    monkeypatch.setattr(compare_algorithms, "run_one", fake_run_one)
    held = compare_algorithms.run_path("SAC", "Pendulum-v1", 0, tmp_path)
    holder(held)
    assert "skipped" in compare_algorithms.run_and_save(("SAC", "Pendulum-v1", 0, [1000], 1, tmp_path))
    compare_algorithms.run_and_save(("SAC", "Pendulum-v1", 1, [1000], 1, tmp_path))
    assert trained == [(1, "SAC-small")] and not held.exists()
    free = compare_algorithms.run_path("SAC", "Pendulum-v1", 1, tmp_path)
    assert free.exists() and not free.with_suffix(".claim").exists()
    assert_stamped(json.loads(free.read_text()))


def test_causal_skips_recorded_and_held_runs_and_writes_sorted_records(tmp_path, monkeypatch, holder):
    """benchmarks/causal.py's run loop: a run recorded or claimed by another process is not run; its own record is saved
    with sorted keys, as the committed ones are, and its claim released."""
    ran = []

    def fake_run(data, env_id, size, label, seed):
        ran.append((env_id, size, label))
        return {"trainer": label, "error": {"shifted_k1": 1.0, "in_distribution_k1": 2.0}, "env": env_id}

    monkeypatch.setattr(causal, "RESULTS", tmp_path)
    monkeypatch.setattr(causal, "STAGES", {"select": dict(sizes=(10,), seeds=(100,), trainers=("oracle", "drop", "gated"))})
    monkeypatch.setattr(causal, "TESTBED_ENVS", ("Env-v0",))
    monkeypatch.setattr(causal, "testbed_data", lambda *args, **kwargs: None)
    monkeypatch.setattr(causal, "one_run", fake_run)
    records.save_record(causal.record_path("select", "Env-v0", 10, "oracle", 100), {"trainer": "oracle"})
    held = causal.record_path("select", "Env-v0", 10, "gated", 100)
    holder(held)
    causal.run_stage("select")
    assert ran == [("Env-v0", 10, "drop")] and not held.exists()
    written = causal.record_path("select", "Env-v0", 10, "drop", 100)
    assert written.read_text() == json.dumps(json.loads(written.read_text()), indent=1, sort_keys=True)
    assert list(json.loads(written.read_text())) == ["env", "error", "trainer"]
    assert not written.with_suffix(".claim").exists()


# ---------------------------------------------------------------- records


def test_a_record_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / "runs" / "a.json"
    records.save_record(path, {"returns": [1.0]})
    real_replace = os.replace

    def crash(*args):
        raise KeyboardInterrupt  # the process dies after writing the temporary file, before it replaces the record

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        records.save_record(path, {"returns": [2.0] * 1000})
    monkeypatch.setattr(os, "replace", real_replace)
    assert records.read_record(path) == {"returns": [1.0]}
    assert [p.name for p in path.parent.iterdir()] == ["a.json"]  # no temporary file left behind


def test_a_truncated_record_is_run_again_with_a_warning_and_left_out_of_the_tables(tmp_path, monkeypatch):
    ran = []
    good, cut = tmp_path / "good.json", tmp_path / "cut.json"
    records.save_record(good, {"x": 1})
    cut.write_text(json.dumps({"x": 2, "returns": [1.0, 2.0]})[:15])  # a write cut short
    with pytest.warns(records.BrokenRecordWarning, match="cut.json does not parse"):
        assert records.load_records(tmp_path) == [{"x": 1}]
    work = [(path, (lambda name=path.stem: ran.append(name) or {"x": 3},)) for path in (good, cut)]
    with pytest.warns(records.BrokenRecordWarning):
        jobs.run_jobs(work, "learning", lambda: "")
    assert ran == ["cut"] and json.loads(cut.read_text())["x"] == 3


def test_compare_algorithms_reruns_a_truncated_record_and_its_tables_do_not_crash(tmp_path, monkeypatch):
    def fake_run_one(algorithm, env_id, seed, checkpoints, eval_episodes, agent):
        return dict(
            algorithm=algorithm,
            env=env_id,
            seed=seed,
            checkpoints=checkpoints,
            returns=[5.0],
            train_seconds=6.0,
            seconds_per_step=0.5,
        )

    monkeypatch.setattr(compare_algorithms, "run_one", fake_run_one)
    path = compare_algorithms.run_path("SAC", "Pendulum-v1", 0, tmp_path)
    path.write_text('{"algorithm": "SAC", "env": "Pendulum-v1", "seed": 0, "checkpoints": [1000], "retu')
    argv = ["compare_algorithms", "--envs", "Pendulum-v1", "--algorithms", "SAC", "--seeds", "0", "--checkpoints", "1000"]
    monkeypatch.setattr(sys, "argv", [*argv, "--runs-dir", str(tmp_path), "--output", str(tmp_path / "t.md"), "--jobs", "1"])
    with pytest.warns(records.BrokenRecordWarning):
        compare_algorithms.main()
    assert records.read_record(path)["returns"] == [5.0]
    assert "| SAC | 1 | 5.0 | 500.0 |" in (tmp_path / "t.md").read_text()


def test_compare_algorithms_tables_show_only_the_asked_algorithms_envs_and_seeds(tmp_path):
    def record(algorithm, env_id, seed, value):
        returns = dict(checkpoints=[1000], returns=[value], train_seconds=6.0, seconds_per_step=0.5)
        records.save_record(
            compare_algorithms.run_path(algorithm, env_id, seed, tmp_path),
            dict(returns, algorithm=algorithm, env=env_id, seed=seed),
        )

    record("SAC", "Pendulum-v1", 0, 5.0)
    record("SAC", "Pendulum-v1", 1, 7.0)
    record("SAC", "Pendulum-v1", 9, 1000.0)  # a seed not asked for
    record("SACSVG-H3", "Pendulum-v1", 0, 2000.0)  # an algorithm not asked for
    record("SAC", "InvertedPendulum-v4", 0, 3000.0)  # an env not asked for
    text = compare_algorithms.write_tables(["SAC"], ["Pendulum-v1"], [0, 1], tmp_path, tmp_path / "t.md")
    assert (tmp_path / "t.md").read_text() == text + "\n"
    assert "| SAC | 2 | 6.0 ± 1.0 |" in text
    assert "SACSVG-H3" not in text and "InvertedPendulum" not in text


def test_invariance_reruns_a_truncated_record_and_its_report_does_not_crash(tmp_path, monkeypatch):
    monkeypatch.setattr(invariance, "RECORDS", tmp_path / "runs")
    monkeypatch.setattr(invariance, "RESULTS", tmp_path)
    stage = dict(invariance.STAGES["alive"], trainers={"mle": ("mle", {})}, seeds=(0,))
    monkeypatch.setattr(invariance, "STAGES", {"alive": stage})
    fits = []

    def fake_shift_run(trainer, data, size, seed, horizons, config, check_every, on_fit):
        fits.append(seed)
        rows = [
            dict(trainer="mle", test=t, horizon=k, size=size, seed=seed, error=0.5)
            for t in ("in_distribution", "shifted")
            for k in horizons
        ]
        return rows, None, types.SimpleNamespace()

    monkeypatch.setattr(invariance, "shift_run", fake_shift_run)
    monkeypatch.setattr(invariance, "testbed_data", lambda *args, **kwargs: None)
    monkeypatch.setattr(invariance, "plot_error_curves", lambda *args, **kwargs: None)
    path = invariance.record_path("alive", "mle", 1000, 0)
    path.parent.mkdir(parents=True)
    path.write_text('{"label": "mle", "size": 1000, "seed": 0, "rows": [{"test": "shif')
    with pytest.warns(records.BrokenRecordWarning):
        invariance.run_stage("alive", progress=False)
    assert fits == [0] and records.read_record(path)["rows"][0]["error"] == 0.5
    path.write_text(path.read_text()[:40])  # broken again: the report leaves it out instead of crashing
    with pytest.warns(records.BrokenRecordWarning):
        invariance.report()
    assert "## Stage `alive`" not in (tmp_path / "invariance.md").read_text()


# ---------------------------------------------------------------- verdicts


def test_presets_learning_verdict_waits_for_every_seed_and_then_says_met_or_missed():
    def records_of(finals: dict[str, list[float]]) -> list[dict]:
        # negated at 15k, so that a verdict read at the wrong checkpoint flips
        return [
            dict(algorithm=a, env="Pendulum-v1", seed=s, checkpoints=[15000, 30000], returns=[-v, v], seconds_per_step=0.01)
            for a, vs in finals.items()
            for s, v in enumerate(vs)
        ]

    presets, compared = presets_vs_sac, presets_vs_sac.COMPARED
    sac, low, high = [100.0, 110.0, 120.0], [50.0, 60.0, 70.0], [200.0, 210.0, 220.0]
    partial = presets.learning_lines(
        records_of({"SAC": sac, compared[1]: high[:2], compared[2]: low}), ["Pendulum-v1"], [0, 1, 2]
    )
    assert any("at least SAC's 110 (3 seeds); not decided" in line for line in partial)
    assert any("below SAC's 110 (3 seeds); target missed." in line for line in partial)
    done = presets.learning_lines(records_of({"SAC": sac, compared[1]: high, compared[2]: low}), ["Pendulum-v1"], [0, 1, 2])
    assert any(
        f"- {compared[1]}: mean return 210 at 30k (3 seeds), at least SAC's 110 (3 seeds); target met." == line
        for line in done
    )


def test_a_compare_algorithms_table_with_one_seed_shows_the_value_alone_not_plus_minus_nan():
    record = dict(
        algorithm="SAC",
        env="Pendulum-v1",
        seed=0,
        checkpoints=[1000],
        returns=[-812.5],
        seconds_per_step=0.01,
        train_seconds=60.0,
    )
    text = compare_algorithms.tables([record], ["SAC"], ["Pendulum-v1"])
    assert "| SAC | 1 | -812.5 | 10.0 | 1.0 |" in text and "nan" not in text
