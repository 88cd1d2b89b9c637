"""
The long benchmarks' run claims (benchmarks/claims.py: two processes given the same command never run the same run) and verdict
lines.
"""

import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_under_test", REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


claims, presets, compare_algorithms = load("claims"), load("presets"), load("compare_algorithms")


def test_a_run_is_claimed_once_and_a_recorded_one_never(tmp_path):
    record = tmp_path / "learning" / "SAC__Pendulum-v1__0.json"
    assert claims.claim(record)
    assert not claims.claim(record)  # claimed by a live process (this one)
    record.write_text("{}")
    record.with_suffix(".claim").unlink()
    assert not claims.claim(record)  # recorded


def test_a_dead_processs_claim_is_taken_over(tmp_path):
    record = tmp_path / "SAC__Pendulum-v1__1.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    record.with_suffix(".claim").write_text(dead.stdout.strip())
    assert claims.claim(record)
    assert record.with_suffix(".claim").read_text() == str(__import__("os").getpid())


def test_run_jobs_skips_the_runs_another_process_holds_and_releases_its_own(tmp_path):
    done = []
    held, free = tmp_path / "held.json", tmp_path / "free.json"
    held.with_suffix(".claim").write_text(str(__import__("os").getppid()))  # a live process that is not us
    jobs = [(held, (lambda: done.append("held") or {"x": 1},)), (free, (lambda: done.append("free") or {"x": 2},))]
    presets.run_jobs(jobs, "learning", lambda: "")
    assert done == ["free"] and free.exists() and not held.exists()
    assert not free.with_suffix(".claim").exists()


def test_an_empty_claim_counts_as_dead_and_a_claim_made_after_the_record_is_dropped(tmp_path, monkeypatch):
    record = tmp_path / "SAC__Pendulum-v1__2.json"
    record.with_suffix(".claim").write_text("")
    assert claims.claim(record)
    claims.release(record)
    real_open = claims.os.open

    def record_then_open(*args, **kwargs):  # another process records the run between the check and the claim
        record.write_text("{}")
        return real_open(*args, **kwargs)

    monkeypatch.setattr(claims.os, "open", record_then_open)
    assert not claims.claim(record)
    assert not record.with_suffix(".claim").exists()


def test_compare_algorithms_skips_a_run_another_process_holds_and_releases_its_own(tmp_path, monkeypatch):
    trained = []

    def fake_run_one(algorithm, env_id, seed, checkpoints, eval_episodes):
        trained.append(seed)
        return {"returns": [1.0], "seconds_per_step": 0.001}

    monkeypatch.setattr(compare_algorithms, "run_one", fake_run_one)
    held = compare_algorithms.run_path("SAC", "Pendulum-v1", 0, tmp_path)
    held.with_suffix(".claim").write_text(str(__import__("os").getppid()))
    assert "skipped" in compare_algorithms.run_and_save(("SAC", "Pendulum-v1", 0, [1000], 1, tmp_path))
    compare_algorithms.run_and_save(("SAC", "Pendulum-v1", 1, [1000], 1, tmp_path))
    assert trained == [1] and not held.exists()
    free = compare_algorithms.run_path("SAC", "Pendulum-v1", 1, tmp_path)
    assert free.exists() and not free.with_suffix(".claim").exists()


def test_presets_learning_verdict_waits_for_every_seed_and_then_says_met_or_missed():
    def records(finals: dict[str, list[float]]) -> list[dict]:
        # negated at 15k, so that a verdict read at the wrong checkpoint flips
        return [
            dict(algorithm=a, env="Pendulum-v1", seed=s, checkpoints=[15000, 30000], returns=[-v, v], seconds_per_step=0.01)
            for a, vs in finals.items()
            for s, v in enumerate(vs)
        ]

    sac, low, high = [100.0, 110.0, 120.0], [50.0, 60.0, 70.0], [200.0, 210.0, 220.0]
    partial = presets.learning_lines(
        records({"SAC": sac, presets.COMPARED[1]: high[:2], presets.COMPARED[2]: low}), ["Pendulum-v1"], [0, 1, 2]
    )
    assert any("at least SAC's 110 (3 seeds); not decided" in line for line in partial)
    assert any("below SAC's 110 (3 seeds); target missed." in line for line in partial)
    done = presets.learning_lines(
        records({"SAC": sac, presets.COMPARED[1]: high, presets.COMPARED[2]: low}), ["Pendulum-v1"], [0, 1, 2]
    )
    assert any(
        f"- {presets.COMPARED[1]}: mean return 210 at 30k (3 seeds), at least SAC's 110 (3 seeds); target met." == line
        for line in done
    )
