"""
The offline commands' records: atomic writes, what ``--resume`` keeps (only whole runs of the same settings) and
the one-line answers to damaged records, bad trainer options and sources that are not data.
"""

import json

import numpy as np
import pytest
from stable_baselines3.common.save_util import save_to_pkl

from sb3_invariant_mbrl.offline import cli, parents, shift
from sb3_invariant_mbrl.offline.records import complete_runs
from sb3_invariant_mbrl.offline.replay import data_fingerprint
from sb3_invariant_mbrl.offline.report import read_csv, write_csv
from tests.test_offline_cli import assert_one_line_error, run
from tests.test_parents import known_dynamics_buffer

TINY_FIT = ["--updates", "3", "--hidden", "8", "--batch-size", "16", "--no-progress"]


def shift_args(output, *extra: str) -> list[str]:
    """One MLE run (seed 0, size 300) on the testbed: 2 tests x 2 horizons = 4 error rows and 1 reliance row."""
    base = ["shift", "SpuriousCorrelation-v0", "--sizes", "300", "--seeds", "0", "--trainers", "mle", "--horizons", "1", "2"]
    return [*base, "--test-size", "200", "--output", str(output), *TINY_FIT, *extra]


@pytest.fixture
def count_shift_runs(monkeypatch):
    """The (trainer options, seed, size) of every shift fit that actually runs."""
    runs = []
    original = shift.shift_run

    def counted(choice, data, size, seed, *args, **kwargs):
        runs.append((seed, size))
        return original(choice, data, size, seed, *args, **kwargs)

    monkeypatch.setattr(shift, "shift_run", counted)
    return runs


@pytest.fixture
def no_fit(monkeypatch):
    """Fail the test if any model is fit (the input must be refused before)."""
    from sb3_invariant_mbrl.offline import evaluate

    def fail(*args, **kwargs):
        pytest.fail("a model was fit before the input was checked")

    for module in (evaluate, shift, parents):
        monkeypatch.setattr(module, "fit_trainer", fail)


def finished_shift(tmp_path, capsys, *extra: str):
    output = tmp_path / "shift.csv"
    code, err = run(shift_args(output, *extra), capsys)
    assert code == 0, err
    return output, tmp_path / "shift_reliance.csv"


# ---------------------------------------------------------------- item 1: torn writes


def test_a_failed_csv_write_leaves_the_previous_file_whole(tmp_path):
    path, fields = tmp_path / "runs.csv", ("name", "value")
    write_csv([{"name": "a", "value": 1}], path, fields)
    before = path.read_text()

    class Unprintable:
        def __str__(self) -> str:
            raise RuntimeError("dies mid-write")

    with pytest.raises(RuntimeError, match="mid-write"):
        write_csv([{"name": "b", "value": 2}, {"name": "c", "value": Unprintable()}], path, fields)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["runs.csv"]  # no temporary file left behind


def test_resume_reruns_a_run_cut_to_some_of_its_rows(tmp_path, capsys, count_shift_runs):
    output, _ = finished_shift(tmp_path, capsys)
    lines = output.read_text().splitlines(keepends=True)
    assert len(lines) == 1 + 4
    output.write_text("".join(lines[:2]))  # header + 1 of the run's 4 rows
    count_shift_runs.clear()
    code, err = run(shift_args(output, "--resume"), capsys)
    assert code == 0, err
    assert count_shift_runs == [(0, 300)]
    assert len(read_csv(output)) == 4


def test_resume_reruns_a_run_whose_last_row_is_cut_mid_number(tmp_path, capsys, count_shift_runs):
    output, _ = finished_shift(tmp_path, capsys)
    text = output.read_text()
    output.write_text(text[: len(text) - 6])  # the last raw_error loses its last digits and the line end
    count_shift_runs.clear()
    code, err = run(shift_args(output, "--resume"), capsys)
    assert code == 0, err
    assert count_shift_runs == [(0, 300)]
    assert output.read_text().count("\n") == 1 + 4


# ---------------------------------------------------------------- item 2: the reliance file kept in step


def test_resume_reruns_a_run_whose_reliance_row_was_never_written(tmp_path, capsys, count_shift_runs):
    output, reliance = finished_shift(tmp_path, capsys)
    reliance.write_text(reliance.read_text().splitlines(keepends=True)[0])  # died between the two writes
    count_shift_runs.clear()
    code, err = run(shift_args(output, "--resume"), capsys)
    assert code == 0, err
    assert count_shift_runs == [(0, 300)]
    assert len(read_csv(output)) == 4 and len(read_csv(reliance)) == 1  # both whole, no run twice


# ---------------------------------------------------------------- item 3: the settings recorded with the results


@pytest.mark.parametrize(
    ("changed", "named"),
    [
        (["--horizons", "1", "2", "3"], "--horizons"),
        (["--updates", "4"], "--updates"),
        (["--test-size", "150"], "--test-size"),
        (["--trainer-kwargs", '{"mle": {"max_grad_norm": 0.5}}'], "mle"),
    ],
)
def test_resume_with_other_settings_is_refused_naming_them(tmp_path, capsys, count_shift_runs, changed, named):
    output, _ = finished_shift(tmp_path, capsys)
    before = output.read_text()
    count_shift_runs.clear()
    code, err = run([*shift_args(output, "--resume"), *changed], capsys)
    assert_one_line_error(code, err, named)
    assert "--resume" in err and count_shift_runs == [] and output.read_text() == before


def test_resume_with_the_same_settings_may_add_seeds_and_trainers(tmp_path, capsys, count_shift_runs):
    output, reliance = finished_shift(tmp_path, capsys)
    count_shift_runs.clear()
    code, err = run([*shift_args(output, "--resume"), "--seeds", "0", "1", "--trainers", "mle", "other=mle"], capsys)
    assert code == 0, err
    assert sorted(count_shift_runs) == [(0, 300), (1, 300), (1, 300)]  # other/0, mle/1, other/1; mle/0 kept
    assert len(read_csv(output)) == 4 * 4 and len(read_csv(reliance)) == 4


def test_a_fresh_run_replaces_the_record_of_other_settings(tmp_path, capsys):
    output, _ = finished_shift(tmp_path, capsys)
    code, err = run([*shift_args(output), "--horizons", "3"], capsys)
    assert code == 0, err
    assert {row["horizon"] for row in read_csv(output)} == {3}
    code, err = run([*shift_args(output, "--resume"), "--horizons", "3"], capsys)
    assert code == 0, err  # the new record's settings


def test_a_fresh_run_that_dies_before_its_first_run_leaves_no_old_result_to_resume(tmp_path, capsys, monkeypatch):
    output, _ = finished_shift(tmp_path, capsys)  # --updates 3

    def dies(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(shift, "shift_run", dies)
        with pytest.raises(KeyboardInterrupt):
            run([*shift_args(output), "--updates", "4"], capsys)
    runs = []
    original = shift.shift_run
    monkeypatch.setattr(shift, "shift_run", lambda *args, **kwargs: runs.append(args[3]) or original(*args, **kwargs))
    code, err = run([*shift_args(output, "--resume"), "--updates", "4"], capsys)
    assert code == 0, err
    assert runs == [0]  # the --updates 3 run was not taken for an --updates 4 one


def test_a_record_without_a_settings_file_is_resumed_with_a_warning(tmp_path, capsys, count_shift_runs):
    output, _ = finished_shift(tmp_path, capsys)
    settings = tmp_path / "shift_settings.json"
    settings.unlink()  # as an older version left it
    count_shift_runs.clear()
    code, err = run(shift_args(output, "--resume"), capsys)
    assert code == 0 and "has no settings record" in err, err
    assert count_shift_runs == [] and settings.exists()
    assert_one_line_error(*run([*shift_args(output, "--resume"), "--horizons", "1"], capsys), "--horizons")


def test_a_record_predating_the_data_digest_is_resumed_with_a_warning_naming_it(tmp_path, capsys):
    source, output = tmp_path / "known.pkl", tmp_path / "p.npz"
    save_to_pkl(source, known_dynamics_buffer(200))
    argv = ["parents", str(source), "--output", str(output), "--test-size", "50", "--trainers", "mle", *TINY_FIT]
    assert run(argv, capsys)[0] == 0
    settings = tmp_path / "p_settings.json"
    recorded = json.loads(settings.read_text())
    del recorded["settings"]["data digest"]  # as the version before the digest wrote it
    settings.write_text(json.dumps(recorded))
    code, err = run([*argv, "--resume"], capsys)
    assert code == 0 and "did not record data digest" in err, err
    assert "data digest" in json.loads(settings.read_text())["settings"]  # checked from now on


# ---------------------------------------------------------------- the data a record was made from


def test_data_fingerprint_follows_the_transitions_not_the_file():
    buffer = known_dynamics_buffer(200)
    same, other = known_dynamics_buffer(200), known_dynamics_buffer(200)
    other.rewards[57, 0] = 1e-3
    assert data_fingerprint(buffer) == data_fingerprint(same) != data_fingerprint(other)
    wrapped = known_dynamics_buffer(150)  # the last 150 transitions of buffer, in a ring that has wrapped
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        getattr(wrapped, name)[:] = np.roll(getattr(buffer, name)[50:], 30, axis=0)
    wrapped.pos, wrapped.full = 30, True
    tail = known_dynamics_buffer(150)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        getattr(tail, name)[:] = getattr(buffer, name)[50:]
    tail.pos, tail.full = 0, True
    assert data_fingerprint(wrapped) == data_fingerprint(tail)


@pytest.mark.parametrize("command", ["parents", "shift"])
def test_resume_on_a_buffer_rebuilt_under_the_same_path_is_refused(tmp_path, capsys, command):
    source, output = tmp_path / "buffer.pkl", tmp_path / ("p.npz" if command == "parents" else "s.csv")
    save_to_pkl(source, known_dynamics_buffer(400, seed=0))
    options = ["--sizes", "200", "--horizons", "1"] if command == "shift" else []
    argv = [command, str(source), "--output", str(output), "--test-size", "100", "--trainers", "mle", *options, *TINY_FIT]
    assert run(argv, capsys)[0] == 0
    save_to_pkl(source, known_dynamics_buffer(400, seed=0))  # written again, the same transitions
    assert run([*argv, "--resume"], capsys)[0] == 0
    before = output.read_bytes()
    save_to_pkl(source, known_dynamics_buffer(400, seed=1))  # collected again: other transitions
    code, err = run([*argv, "--resume"], capsys)
    assert_one_line_error(code, err, "data digest")
    assert output.read_bytes() == before


def test_a_run_with_a_row_twice_is_not_finished():
    cells = [("in_distribution", 1), ("shifted", 1)]
    rows = [{"trainer": "mle", "seed": 0, "test": test, "horizon": k} for test, k in cells]
    columns = (("trainer", "seed"), ("test", "horizon"))
    assert complete_runs(rows, *columns, cells) == {("mle", 0)}
    assert complete_runs([*rows, rows[0]], *columns, cells) == set()
    assert complete_runs(rows[:1], *columns, cells) == set()


# ---------------------------------------------------------------- item 8: damaged shift records


def test_resume_on_a_csv_that_is_not_a_shift_record_is_one_line(tmp_path, capsys, no_fit):
    output = tmp_path / "shift.csv"
    output.write_text("garbage,header\n1,2\n")
    code, err = run(shift_args(output, "--resume"), capsys)
    assert_one_line_error(code, err, "is not a record of `shift`")
    assert output.read_text() == "garbage,header\n1,2\n"  # not overwritten


def test_resume_reruns_a_run_with_a_non_numeric_cell_and_drops_the_bad_row(tmp_path, capsys, count_shift_runs):
    output, _ = finished_shift(tmp_path, capsys)
    lines = output.read_text().splitlines(keepends=True)
    cells = lines[2].split(",")
    cells[5] = "not-a-number"
    output.write_text("".join([*lines[:2], ",".join(cells), *lines[3:]]))
    count_shift_runs.clear()
    code, err = run(shift_args(output, "--resume"), capsys)
    assert code == 0, err
    assert count_shift_runs == [(0, 300)]
    rows = read_csv(output)
    assert len(rows) == 4 and all(isinstance(row["error"], float) for row in rows)


# ---------------------------------------------------------------- item 7: trainer options checked before any fit


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ('{"invariant": {"nosuch": 1}}', "unexpected keyword argument 'nosuch'"),
        ('{"invariant": {"critic_update": "sometimes"}}', "Unknown critic_update 'sometimes'. Available: ['literal']"),
        ('{"invariant": 3}', "must be a JSON object of options"),
    ],
)
def test_bad_trainer_kwargs_are_one_line_before_any_fit(tmp_path, capsys, no_fit, kwargs, message):
    argv = [*shift_args(tmp_path / "s.csv"), "--trainers", "mle", "invariant", "--trainer-kwargs", kwargs]
    code, err = run(argv, capsys)
    assert_one_line_error(code, err, message)
    assert "invariant" in err


def test_bad_trainer_kwargs_of_parents_are_one_line_before_any_fit(tmp_path, capsys, no_fit):
    source = tmp_path / "known.pkl"
    save_to_pkl(source, known_dynamics_buffer(200))
    argv = ["parents", str(source), "--output", str(tmp_path / "p.npz"), "--test-size", "50", *TINY_FIT]
    code, err = run([*argv, "--trainer-kwargs", '{"invariant": {"temperature": -1}}'], capsys)
    assert_one_line_error(code, err, "temperature must be > 0")


# ---------------------------------------------------------------- item 9: a damaged .npz


def test_parents_resume_on_a_corrupted_npz_is_one_line(tmp_path, capsys, no_fit):
    source, output = tmp_path / "known.pkl", tmp_path / "p.npz"
    save_to_pkl(source, known_dynamics_buffer(200))
    parents.save_runs(output, {"mle__seed0": np.ones((3, 4))})
    whole = output.read_bytes()
    output.write_bytes(whole[: len(whole) // 2])  # cut, as a full disk would
    argv = ["parents", str(source), "--output", str(output), "--test-size", "50", "--resume", *TINY_FIT]
    code, err = run(argv, capsys)
    assert_one_line_error(code, err, f"Cannot read the fits in {output}")
    assert output.read_bytes() == whole[: len(whole) // 2]


def test_parents_resume_with_other_settings_is_refused(tmp_path, capsys):
    source, output = tmp_path / "known.pkl", tmp_path / "p.npz"
    save_to_pkl(source, known_dynamics_buffer(200))
    argv = ["parents", str(source), "--output", str(output), "--test-size", "50", "--trainers", "mle", *TINY_FIT]
    assert run(argv, capsys)[0] == 0
    code, err = run([*argv, "--resume", "--of", "state"], capsys)
    assert_one_line_error(code, err, "--of")


# ---------------------------------------------------------------- item 12: what a source should be


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ("HalfCheetah-v4", "HalfCheetah-v4 is a Gymnasium env id, not data"),
        ("SpuriousCorrelation-v9", "did you mean SpuriousCorrelation-v0?"),
    ],
)
def test_shift_on_a_source_that_is_not_data_says_what_is_expected(tmp_path, capsys, no_fit, source, message):
    code, err = run(["shift", source, "--sizes", "300", "--output", str(tmp_path / "s.csv")], capsys)
    assert_one_line_error(code, err, message)
    assert "SpuriousCorrelation-Large-v0, SpuriousCorrelation-v0" in err and "replay-buffer file" in err


def test_evaluate_on_a_gymnasium_id_points_at_collect(tmp_path, capsys):
    code, err = run(["evaluate", "Hopper-v4", "--sizes", "300", "--output", str(tmp_path / "e.csv")], capsys)
    assert_one_line_error(code, err, "Hopper-v4 is a Gymnasium env id, not data")
    assert "collect --env Hopper-v4" in err and "SpuriousCorrelation" not in err


def test_parents_with_a_test_size_as_large_as_the_buffer_is_one_line(tmp_path, capsys, no_fit):
    source = tmp_path / "known.pkl"
    save_to_pkl(source, known_dynamics_buffer(600))
    code, err = run(["parents", str(source), "--output", str(tmp_path / "p.npz"), "--test-size", "9000", *TINY_FIT], capsys)
    assert_one_line_error(code, err, "--test-size 9000 leaves no training transitions: the buffer holds 600")


# ---------------------------------------------------------------- issue 22: the help lists every command


def test_the_help_describes_every_command():
    description = cli.build_parser().description
    for command in cli.COMMANDS:
        assert f"\n  {command} " in description, command
