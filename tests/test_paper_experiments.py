"""benchmarks/paper_experiments.py: stages resume (done outputs are left out) and stage times are recorded honestly."""

import json

from benchmarks import paper_experiments as experiments


def test_fig4_and_collect_leave_out_what_is_already_recorded(tmp_path, monkeypatch):
    monkeypatch.setattr(experiments, "RESULTS", tmp_path)
    monkeypatch.setattr(experiments, "DATA", tmp_path / "data")
    (tmp_path / "fig4_runs").mkdir()
    (tmp_path / "fig4_runs" / "seed1.csv").write_text("done\n")
    seeds = [command[command.index("--seeds") + 1] for command in experiments.commands("fig4", experiments.FIG5_ENVS, "cpu")]
    assert seeds == [s for s in experiments.SEEDS if s != "1"]
    (tmp_path / "data").mkdir()
    experiments.buffer_path("Hopper-v4").write_text("buffer")
    envs = [command[command.index("--env") + 1] for command in experiments.commands("collect", experiments.FIG5_ENVS, "cpu")]
    assert envs == ["HalfCheetah-v4", experiments.HUMANOID]


def test_stage_time_adds_up_over_commands_but_the_learning_curves_keep_theirs_per_run(tmp_path, monkeypatch):
    monkeypatch.setattr(experiments, "TIMINGS", tmp_path / "stage_seconds.json")
    ran = []
    monkeypatch.setattr(experiments.subprocess, "run", lambda command, **kwargs: ran.append(command))
    clock = iter([0.0, 5.0, 10.0, 12.0, 20.0, 99.0])
    monkeypatch.setattr(experiments.time, "perf_counter", lambda: next(clock))
    experiments.run("fig4", ["true"])
    experiments.run("fig4", ["true"])
    experiments.run("curves", ["true"])
    assert len(ran) == 3
    timings = json.loads((tmp_path / "stage_seconds.json").read_text())
    assert timings == {"fig4": 7.0}


def test_curves_run_on_the_fig5_envs_unless_curve_envs_says_otherwise():
    def curve_envs(**kwargs) -> list[str]:
        (command,) = experiments.commands("curves", experiments.FIG5_ENVS, "cpu", **kwargs)
        return command[command.index("--envs") + 1 : command.index("--algorithms")]

    assert curve_envs() == experiments.FIG5_ENVS
    assert curve_envs(curve_envs=["Walker2d-v4"]) == ["Walker2d-v4"]


def test_causal_rows_are_fit_and_scored_exactly_as_the_committed_figure_5_rows():
    fig5 = experiments.commands("fig5", ["Hopper-v4"], "cpu")[0]
    (causal,) = experiments.commands("causal", ["Hopper-v4"], "cpu")

    def after(command: list[str], flag: str) -> list[str]:  # the settings that follow a flag, up to the next flag
        start = command.index(flag) + 1
        end = next((i for i in range(start, len(command)) if command[i].startswith("--")), len(command))
        return command[start:end]

    for flag in ("--test-size", "--horizons", "--updates", "--batch-size", "--hidden", "--max-test-windows", "--device"):
        assert after(causal, flag) == after(fig5, flag), flag
    assert after(causal, "--sizes") == after(fig5, "--sizes") and after(causal, "--seeds") == after(fig5, "--seeds")
    assert causal[3] == fig5[3]  # the same buffer path
    # MLE refit beside the causal rows (issue 40: the new default, the dense control and the old drop rule)
    assert after(causal, "--trainers") == [
        "mle",
        "causal",
        "causal_dense=causal",
        "causal_drop=causal",
        "causal_decay=causal",
    ]
    kwargs = json.loads(after(causal, "--trainer-kwargs")[0])
    assert kwargs == {
        "causal_dense": {"discovery": "dense"},
        "causal_drop": {"discovery": "drop"},
        "causal_decay": {"discovery_kwargs": {"floor_decay": 0.5}},
    }
    assert "causal" not in kwargs  # the causal row runs the trainer's defaults, whatever they are
    assert after(causal, "--output") == [str(experiments.RESULTS / "causal_fig5_Hopper-v4.csv")]
