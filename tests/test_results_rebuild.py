"""
Every table in benchmarks/results/ whose records are committed is what its report command rebuilds from them, byte
for byte (or, where the file also holds what no record keeps, every table in it number for number), so that a table
can never drift from its records. The tables that cannot be rebuilt yet are listed here with the reason, and each
says so in its own file; the hand-written notes beside the tables (no table generated from records) are listed too, and
so are the tables whose command recomputes them without records (the tabular experiment's), with the test that reruns
them.
"""

import json
import re
import shutil
from pathlib import Path

import pytest

from benchmarks import (
    causal,
    causal_edges,
    causal_run_cost,
    chaos,
    compare_algorithms,
    evidence_report,
    expansion,
    fig5_tables,
    invariance,
    observation_scale,
    paper_report,
    parent_test_calibration,
    parent_test_floor,
    parent_test_probe,
    presets_vs_sac,
    step_timing,
    tqcsvg_vs_tqc,
)
from benchmarks.interval_estimates import IntervalCache
from benchmarks.records import load_records
from sb3_invariant_mbrl.offline.report import markdown_table, read_csv

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"

#: Tables without committed records, and why; the first line of each file says the same and gives the rerun command.
NOT_REBUILDABLE: dict[str, str] = {}
#: Stages of invariance.md whose records are not all committed: their sections are the earlier report's, marked.
INVARIANCE_NOT_REBUILT: dict[str, str] = {}
#: Hand-written notes, not tables: no command writes them, so there is nothing to rebuild; why each is here.
HAND_WRITTEN = {
    "causal/selection_rule.md": "the selection rule written before the runs, quoting the outcome table of causal.md",
    "paper/issue23_causal/README.md": "what the archived issue 23 rows are, and what their labels meant then",
}
#: Tables that no record holds because their command recomputes them whole, and the test that reruns them.
RERUN_ELSEWHERE = {
    "tabular/table.md": "tests/test_tabular.py reruns the default run's rows of 100 and 1000 samples and its MAE at 300000",
}
#: Tables rebuilt from their records by the tests below.
REBUILT = {
    "presets.md",
    "compare_algorithms.md",
    "tqc_svg.md",
    "paper_experiments.md",
    "paper/curves.md",
    "invariance.md",
    "model_error.md",
    "causal/causal.md",
    "causal/mujoco_edges.md",
    "expansion.md",
    "timing.md",
    "timing_compiled.md",
    "expansion_observation.md",
    "chaos.md",
    "evidence.md",
    "causal/parent_test_probe.md",
    "causal/parent_test_calibration.md",
    "causal/parent_test_calibration_share.md",
    "causal/parent_test_calibration_band.md",
    "causal/parent_test_calibration_decay.md",
    "causal/run_cost.md",
    "causal/parent_test_floor.md",
}


def test_every_table_is_rebuilt_below_or_listed_with_its_reason():
    tables = {str(path.relative_to(RESULTS)) for path in RESULTS.rglob("*.md")}
    assert tables == REBUILT | set(NOT_REBUILDABLE) | set(HAND_WRITTEN) | set(RERUN_ELSEWHERE)
    for name in NOT_REBUILDABLE:
        first_line = (RESULTS / name).read_text().splitlines()[0]
        assert first_line.startswith("Records not committed; rerun with `"), name


def test_presets_tables_are_rebuilt_from_their_records(tmp_path):
    presets_vs_sac.write_tables(presets_vs_sac.ENVS, [0, 1, 2], tmp_path / "presets.md")  # `... presets_vs_sac tables`
    assert (tmp_path / "presets.md").read_text() == (RESULTS / "presets.md").read_text()


def test_tqc_svg_tables_are_rebuilt_from_their_records(tmp_path):
    tqcsvg_vs_tqc.write_tables(["HalfCheetah-v4"], [0, 1, 2], tmp_path / "tqc_svg.md")  # `... tqcsvg_vs_tqc tables`
    assert (tmp_path / "tqc_svg.md").read_text() == (RESULTS / "tqc_svg.md").read_text()


def test_compare_algorithms_tables_are_rebuilt_from_their_records(tmp_path):
    # `python -m benchmarks.compare_algorithms --algorithms SAC SACSVG-H3 InvariantSACSVG-H3 --tables-only`
    algorithms, envs = ["SAC", "SACSVG-H3", "InvariantSACSVG-H3"], ["HalfCheetah-v4", "InvertedPendulum-v4"]
    compare_algorithms.write_tables(algorithms, envs, [0, 1, 2], RESULTS / "runs", tmp_path / "compare_algorithms.md")
    assert (tmp_path / "compare_algorithms.md").read_text() == (RESULTS / "compare_algorithms.md").read_text()


def test_paper_report_and_its_curve_tables_are_rebuilt_from_their_records(tmp_path, monkeypatch):
    results = tmp_path / "benchmarks" / "results"
    shutil.copytree(RESULTS / "paper", results / "paper")
    monkeypatch.setattr(paper_report, "REPOSITORY", tmp_path)
    monkeypatch.setattr(paper_report, "plot_error_curves", lambda rows, path, **kwargs: Path(path))  # figures: not tables
    monkeypatch.setattr(fig5_tables, "plot_error_curves", lambda rows, path, **kwargs: Path(path))
    paper_report.write_report(results / "paper", tmp_path / "paper_experiments.md")  # `paper_experiments report`
    assert (tmp_path / "paper_experiments.md").read_text() == (RESULTS / "paper_experiments.md").read_text()
    assert (results / "paper" / "curves.md").read_text() == (RESULTS / "paper" / "curves.md").read_text()


def test_causal_edges_table_is_rebuilt_from_its_records():
    # `python -m benchmarks.causal_edges --report`
    assert causal_edges.table(load_records(causal_edges.RUNS)) == (RESULTS / "causal/mujoco_edges.md").read_text()


def test_expansion_tables_are_rebuilt_from_their_records(tmp_path):
    expansion.write_tables(tmp_path / "expansion.md")  # `python -m benchmarks.expansion report`
    assert (tmp_path / "expansion.md").read_text() == (RESULTS / "expansion.md").read_text()


def test_invariance_report_is_rebuilt_from_its_records(tmp_path, monkeypatch):
    for path in [RESULTS / "invariance.md", *RESULTS.glob("invariance_*.csv")]:
        shutil.copy(path, tmp_path)
    monkeypatch.setattr(invariance, "RESULTS", tmp_path)
    monkeypatch.setattr(invariance, "plot_error_curves", lambda *args, **kwargs: None)
    invariance.report()  # `python -m benchmarks.invariance --stage report`
    assert (tmp_path / "invariance.md").read_text() == (RESULTS / "invariance.md").read_text()
    sections = invariance.earlier_sections(RESULTS / "invariance.md")
    assert set(sections) == set(invariance.STAGES)
    for stage, section in sections.items():
        marked = section.split("\n\n")[1].startswith("Records not committed")
        assert marked == (stage in INVARIANCE_NOT_REBUILT), stage
        if not marked:  # rebuilt: its CSVs are the records' rows
            assert invariance.stage_records(stage), stage
            for csv in RESULTS.glob(f"invariance_{stage}*.csv"):
                assert (tmp_path / csv.name).read_bytes() == csv.read_bytes(), csv.name


def test_causal_report_is_rebuilt_from_its_records(tmp_path, monkeypatch):
    folder = RESULTS / "causal"
    for stage in ("select", "testbed"):
        shutil.copytree(folder / stage, tmp_path / stage)
    for file_name, _ in causal.COST_SIZES.values():
        shutil.copy(folder / file_name, tmp_path)
    monkeypatch.setattr(causal, "RESULTS", tmp_path)
    causal.report()  # `python -m benchmarks.causal --stage report`
    assert (tmp_path / "causal.md").read_text() == (folder / "causal.md").read_text()


def test_the_causal_selection_note_quotes_the_rule_and_the_outcome_of_its_records():
    """selection_rule.md is hand-written; its rule is the script's, and its outcome table is the report's."""
    note = (RESULTS / "causal" / "selection_rule.md").read_text()
    assert " ".join(line.removeprefix("> ") for line in note.splitlines() if line.startswith("> ")) == causal.SELECTION_RULE
    outcome = note.split("| rule | runs |")[1].split("\n\n")[0]
    assert "| rule | runs |" + outcome in (RESULTS / "causal" / "causal.md").read_text()


@pytest.mark.parametrize(
    "csv, keys, column, value",
    [
        ("model_error.csv", ("horizon", "trainer"), "size", "error"),
        ("model_error.csv", ("horizon", "trainer"), "size", "raw_error"),
        ("model_error_mask.csv", ("scheme",), "horizon", "error"),
    ],
)
def test_model_error_tables_are_their_csvs(csv, keys, column, value):
    """model_error.md also holds stage times from a git-ignored file, so its tables are compared one by one."""
    rows = read_csv(RESULTS / csv)
    if "updates" in rows[0]:
        rows = [row for row in rows if row["updates"] == max(r["updates"] for r in rows)]  # the report's final updates
    table = markdown_table(rows, keys, column, value)
    assert table in (RESULTS / "model_error.md").read_text()
    assert re.search(r"\d", table)


@pytest.mark.parametrize("name", ["timing.md", "timing_compiled.md"])
def test_timing_tables_are_rebuilt_from_their_csv_and_settings(name):
    output = RESULTS / name  # `python -m benchmarks.step_timing --report --output benchmarks/results/<name>`
    assert step_timing.render(*step_timing.read_record(output), output) == output.read_text()


def test_the_humanoid_observation_table_is_rebuilt_from_its_record():
    # `python -m benchmarks.observation_scale --report`
    record = load_records(observation_scale.RECORD.parent)[0]
    assert observation_scale.table(record) == observation_scale.OUTPUT.read_text()


def test_chaos_rows_of_this_install_are_rebuilt(tmp_path):
    """The nudged-start rows need only this install; the rows of other installs need their virtualenvs (`--python`)."""
    import mujoco

    committed = (RESULTS / "chaos.md").read_text()
    ours = f"| mujoco {mujoco.__version__}, start nudged by"
    if ours not in committed:
        pytest.skip(f"chaos.md was made under another MuJoCo than this install's {mujoco.__version__}")
    chaos.main(["--output", str(tmp_path / "chaos.md")])
    rebuilt = [line for line in (tmp_path / "chaos.md").read_text().splitlines() if ours in line]
    assert rebuilt and rebuilt == [line for line in committed.splitlines() if ours in line]


def test_evidence_report_is_rebuilt_from_its_records(tmp_path):
    """`python -m benchmarks.evidence report`, from the committed records and bootstrap estimates (the figures apart)."""
    cache = IntervalCache(tmp_path / "intervals.json")
    cache.entries = json.loads((RESULTS / "evidence" / "intervals.json").read_text())
    evidence_report.write_report(output=tmp_path / "evidence.md", cache=cache, figures=None)
    assert (tmp_path / "evidence.md").read_text() == (RESULTS / "evidence.md").read_text()
    assert set(cache.used) <= set(cache.entries)  # the rest are the figures' (per checkpoint of the curves)


def test_parent_test_probe_table_is_rebuilt_from_its_records():
    # `python -m benchmarks.parent_test_probe --report`
    committed = (RESULTS / "causal" / "parent_test_probe.md").read_text()
    assert parent_test_probe.table(load_records(parent_test_probe.RUNS)) + "\n" == committed


@pytest.mark.parametrize("name", sorted(parent_test_calibration.ROUNDS))
def test_parent_test_calibration_tables_are_rebuilt_from_their_records(name):
    # `python -m benchmarks.parent_test_calibration --round <name> --stage report`
    calibration = parent_test_calibration.ROUNDS[name]
    committed = calibration.output.read_text()
    rows = read_csv(calibration.walker_csv) if calibration.walker_csv.exists() else []
    assert parent_test_calibration.table(calibration, load_records(calibration.runs), rows) + "\n" == committed


def test_causal_run_cost_table_is_rebuilt_from_its_record():
    # `python -m benchmarks.causal_run_cost --report`
    record = json.loads(causal_run_cost.RECORD.read_text())
    assert causal_run_cost.table(record) + "\n" == causal_run_cost.OUTPUT.read_text()


def test_parent_test_floor_table_is_rebuilt_from_its_records():
    # `python -m benchmarks.parent_test_floor --report`
    assert parent_test_floor.table(load_records(parent_test_floor.RUNS)) == parent_test_floor.OUTPUT.read_text()
