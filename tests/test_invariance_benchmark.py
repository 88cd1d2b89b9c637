"""benchmarks/invariance.py's report: a stage whose records are not here keeps its earlier section, marked as such."""

from benchmarks import invariance


def test_report_rewrites_the_stages_it_has_records_for_and_keeps_the_others(tmp_path, monkeypatch):
    (tmp_path / "invariance.md").write_text(
        "# Invariance benchmark\n\n## Stage `alive`\n\n15 of 15 runs recorded.\n\nold alive table\n\n"
        "## Stage `select`\n\nold select table\n\n## Stage `unknown`\n\ngone\n"
    )
    monkeypatch.setattr(invariance, "RESULTS", tmp_path)
    monkeypatch.setattr(invariance, "stage_records", lambda stage: [{}, {}] if stage == "select" else [])
    monkeypatch.setattr(invariance, "stage_tables", lambda stage, records: [f"## Stage `{stage}`", "", "new select table", ""])
    invariance.report()
    text = (tmp_path / "invariance.md").read_text()
    expected = (
        len(invariance.STAGES["select"]["trainers"])
        * len(invariance.STAGES["select"]["sizes"])
        * len(invariance.STAGES["select"]["seeds"])
    )
    note = "Records not committed; rerun with `OMP_NUM_THREADS=1 python -m benchmarks.invariance --stage alive`."
    assert f"## Stage `alive`\n\n{note}\n\n15 of 15 runs recorded.\n\nold alive table\n" in text
    assert f"## Stage `select`\n\n2 of {expected} runs recorded.\n\nnew select table\n" in text
    assert "old select table" not in text and "unknown" not in text
    assert text.index("Stage `alive`") < text.index("Stage `select`")
    invariance.report()  # a second report marks the kept section once
    assert (tmp_path / "invariance.md").read_text().count(note) == 1
