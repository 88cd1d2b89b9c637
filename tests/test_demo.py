"""The quickstart demo (``python -m sb3_invariant_mbrl.demo``): every bad argument is one line before any work."""

import pytest

from sb3_invariant_mbrl import demo


def refused_before_any_work(monkeypatch, capsys, argv: list[str]) -> str:
    """The one ``error:`` line of ``demo.main(argv)``, which must exit 2 before its first evaluation."""
    monkeypatch.setattr(demo, "evaluate_policy", lambda *args, **kwargs: pytest.fail("the demo started its work"))
    with pytest.raises(SystemExit) as exit_:
        demo.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--steps", "-5"], "argument --steps: expected an integer >= 1, got -5"),
        (["--eval-episodes", "0"], "argument --eval-episodes: expected an integer >= 1, got 0"),
        (["--trainer", "bogus"], "argument --trainer: invalid choice: 'bogus'"),
        (["--env", "NoSuchEnv-v0"], "argument --env: Environment `NoSuchEnv` doesn't exist"),
        (["--env", "CartPole-v1"], "SACSVG supports continuous (gymnasium.spaces.Box) actions only"),
        (["--seed", "-1"], "argument --seed: expected an integer >= 0, got -1"),
    ],
)
def test_a_bad_argument_is_one_line_and_exit_2_before_any_work(monkeypatch, tmp_path, capsys, argv, message):
    assert message in refused_before_any_work(monkeypatch, capsys, [*argv, "--output-dir", str(tmp_path / "runs")])


def test_an_output_folder_that_cannot_be_written_is_refused_before_any_work(monkeypatch, tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    err = refused_before_any_work(monkeypatch, capsys, ["--output-dir", str(tmp_path / "file" / "runs")])
    assert "Cannot write the output" in err
