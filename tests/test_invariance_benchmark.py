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
    alive = "Records not committed; rerun with `OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage alive`."
    assert f"## Stage `alive`\n\n{alive}\n\n15 of 15 runs recorded.\n\nold alive table\n" in text
    assert f"## Stage `select`\n\n{counts['select']} of {counts['select']} runs recorded.\n\nnew select table\n" in text
    testbed = (
        "Records not committed; rerun with `OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage testbed`. "
        f"3 of {expected_runs('testbed')} runs are rerun so far"
    )
    assert f"## Stage `testbed`\n\n{testbed}" in text and "old testbed table" in text and "new testbed table" not in text
    assert "old select table" not in text and "unknown" not in text
    assert text.index("Stage `alive`") < text.index("Stage `select`") < text.index("Stage `testbed`")
    counts["testbed"] = 4
    invariance.report()  # the next report replaces the marks, never repeats them
    text = (tmp_path / "invariance.md").read_text()
    assert text.count("Records not committed") == 2 and f"4 of {expected_runs('testbed')} runs" in text
    assert "old testbed table" in text
