"""benchmarks/step_timing.py: the tables a measurement writes are the ones its records rebuild (``--report``)."""

import sys

import pytest

from benchmarks import step_timing

#: What :func:`benchmarks.step_timing.measure` returns, as a run with one trust rule would (made-up numbers).
ROWS = [
    dict(kind="env_step", name="SAC", ms=10.0, ratio=1.0),
    dict(kind="env_step", name="SACSVG-H0", ms=10.5, ratio=1.05),
    dict(kind="env_step", name="SACSVG-H3", ms=30.0, ratio=3.0, ms_model_update=8.0),
    dict(kind="env_step", name="InvariantSACSVG-H3", ms=80.0, ratio=8.0, ms_model_update=50.0),
    dict(kind="env_step", name="SACSVG-H3 trust=in_range", ms=33.0, ratio=3.3, ms_model_update=8.1),
    *[
        dict(kind="model_update", name=f"{trainer}, {size}", ms=ms, ratio=ms / mle, ratio_per_model_step=ms / steps / mle)
        | dict(gflop=gflop, fraction_of_peak=gflop / ms * 1000 / 150.0)
        for size, mle in (("CPU-sized", 4.0), ("reference", 400.0))
        for trainer, ms, steps, gflop in (("mle", mle, 1, 0.1), ("invariant", 10 * mle, 2, 1.5))
    ],
    dict(kind="matmul_peak", name="float32 512x1024@1024x512", gflop_per_s=150.0),
]


def run_main(monkeypatch, *argv: str) -> None:
    monkeypatch.setattr(sys, "argv", ["step_timing.py", *argv])
    step_timing.main()


def test_a_measurement_writes_the_tables_its_records_rebuild(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(step_timing, "measure", lambda args: ROWS)
    output = tmp_path / "t.md"
    run_main(monkeypatch, "--steps", "7", "--repeats", "2", "--output", str(output))
    written = output.read_text()
    assert "(7 timed training steps" in written and "median of 2 interleaved repeats" in written
    assert "| SACSVG-H3 trust=in_range | 33.00 | 3.30x | 8.10 |" in written and "| SAC | 10.00 | 1.00x | - |" in written
    assert "- SACSVG-H3 trust=in_range: 1.10x SACSVG-H3 per env step" in written
    assert "6.25x inside training" in written  # 50 / 8: the agents' model updates, not the trainers alone
    monkeypatch.setattr(step_timing, "measure", lambda args: pytest.fail("--report must not measure"))
    output.write_text("")
    run_main(monkeypatch, "--report", "--output", str(output))
    assert output.read_text() == written


def test_report_without_records_is_one_line(tmp_path, monkeypatch, capsys):
    with pytest.raises(SystemExit) as exit_:
        run_main(monkeypatch, "--report", "--output", str(tmp_path / "none.md"))
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "no record" in err and "run the measurement first" in err
