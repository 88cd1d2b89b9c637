"""
benchmarks/invariance.py's report: a stage whose records are all there is rebuilt from them; one whose records are
missing (or a rerun in progress) keeps its earlier section, marked as not rebuilt from records.
"""

from benchmarks import invariance


def expected_runs(stage: str) -> int:
    spec = invariance.STAGES[stage]
    return len(spec["trainers"]) * len(spec["sizes"]) * len(spec["seeds"])


def test_report_rebuilds_complete_stages_and_keeps_and_marks_the_others(tmp_path, monkeypatch):
    (tmp_path / "invariance.md").write_text(
        "# Invariance benchmark\n\n## Stage `alive`\n\n15 of 15 runs recorded.\n\nold alive table\n\n"
        "## Stage `select`\n\nold select table\n\n## Stage `testbed`\n\nold testbed table\n\n## Stage `unknown`\n\ngone\n"
    )
    counts = {"select": expected_runs("select"), "testbed": 3}
    monkeypatch.setattr(invariance, "RESULTS", tmp_path)
    monkeypatch.setattr(invariance, "stage_records", lambda stage: [{}] * counts.get(stage, 0))
    monkeypatch.setattr(
        invariance, "stage_tables", lambda stage, records: [f"## Stage `{stage}`", "", f"new {stage} table", ""]
    )
    invariance.report()
    text = (tmp_path / "invariance.md").read_text()
    marks = {
        stage: f"Records not committed; rerun with `OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage {stage}` (a "
        f"rerun commits its records under `benchmarks/results/invariance/runs/{stage}/`; this section is rebuilt from "
        "them once all are there)."
        for stage in ("alive", "testbed")
    }
    assert f"## Stage `alive`\n\n{marks['alive']}\n\n15 of 15 runs recorded.\n\nold alive table\n" in text
    assert f"## Stage `select`\n\n{counts['select']} of {counts['select']} runs recorded.\n\nnew select table\n" in text
    assert f"## Stage `testbed`\n\n{marks['testbed']}\n\nold testbed table\n" in text and "new testbed table" not in text
    assert "old select table" not in text and "unknown" not in text
    assert text.index("Stage `alive`") < text.index("Stage `select`") < text.index("Stage `testbed`")
    invariance.report()  # the next report keeps the marks once, never repeats them
    assert (tmp_path / "invariance.md").read_text() == text
    counts["testbed"] = expected_runs("testbed")  # the rerun is complete: rebuilt from its records
    invariance.report()
    text = (tmp_path / "invariance.md").read_text()
    assert "new testbed table" in text and "old testbed table" not in text and text.count("Records not committed") == 1
