"""The paper-table runner's launchers: parallelism, failed and unfinished jobs, and runs that would not train."""

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
GRID = ["--envs", "Pendulum-v1", "--algos", "sac_svg", "--horizons", "3", "--seeds", "0", "1", "2", "--steps", "1000"]


@pytest.fixture
def tables():
    from benchmarks import paper_tables

    return paper_tables


def write_evaluations(folder: Path, value: float, step: int = 1000) -> None:
    """What rl-zoo3 leaves in a run's -f folder: <algo>/<env>_1/evaluations.npz."""
    run = folder / "sac_svg" / "Pendulum-v1_1"
    run.mkdir(parents=True, exist_ok=True)
    np.savez(
        run / "evaluations.npz", timesteps=np.array([step]), results=np.array([[value, value]]), ep_lengths=np.ones((1, 2))
    )


def run_folder(command: list[str]) -> Path:
    return Path(command[command.index("-f") + 1])


class FakeJob:
    def __init__(self, outcome):
        self.job_id, self.outcome = "fake", outcome

    def result(self):
        if isinstance(self.outcome, Exception):
            raise self.outcome
        return self.outcome


class FakeExecutor:
    """Records the array's parameters; seed 0 trains (returns -100), seed 1 exits 3, seed 2 times out."""

    def __init__(self):
        self.parameters = {}

    def update_parameters(self, **parameters):
        self.parameters.update(parameters)

    def map_array(self, function, commands, logs):
        jobs = []
        for command in commands:
            seed = command[command.index("--seed") + 1]
            if seed == "0":
                write_evaluations(run_folder(command), -100.0)
            jobs.append(FakeJob({"0": 0, "1": 3}.get(seed, TimeoutError("Job 17 (task: 2) timed out after 4320 min"))))
        return jobs


def test_submitit_runs_the_whole_grid_at_once_and_keeps_what_finished(tables, tmp_path, monkeypatch, capsys):
    executors = []
    monkeypatch.setattr(tables, "make_executor", lambda args: executors.append(FakeExecutor()) or executors[-1])
    with pytest.raises(SystemExit) as exit_:
        tables.main([*GRID, "--launcher", "submitit", "--root", str(tmp_path)])
    assert exit_.value.code == 1
    err = capsys.readouterr().err
    assert executors[0].parameters["slurm_array_parallelism"] == 3  # the whole grid, not one at a time
    assert "FAILED (3): sac_svg/h3/Pendulum-v1/seed1" in err
    assert "FAILED (TimeoutError: Job 17 (task: 2) timed out after 4320 min): sac_svg/h3/Pendulum-v1/seed2" in err
    assert "2 of 3 runs failed or did not finish" in err
    row = next(
        line for line in (tmp_path / "table2.md").read_text().splitlines() if line.startswith("| SAC-SVG H-3 (this run)")
    )
    assert row == "| SAC-SVG H-3 (this run) | -100 (n=1) |"  # the one run that finished
    # --jobs caps the parallelism; the finished run is not submitted again
    with pytest.raises(SystemExit):
        tables.main([*GRID, "--launcher", "submitit", "--root", str(tmp_path), "--jobs", "1"])
    assert executors[1].parameters["slurm_array_parallelism"] == 1
    assert "2 of 3 runs to train" in capsys.readouterr().err


def test_submitit_local_executor_reports_a_crashed_job_and_writes_the_table(tables, tmp_path, monkeypatch, capsys):
    pytest.importorskip("submitit")
    script = (
        "import sys, numpy as np, pathlib\n"
        "folder, value = pathlib.Path(sys.argv[1]) / 'sac_svg' / 'Pendulum-v1_1', float(sys.argv[2])\n"
        "if value > 0: sys.exit(3)\n"
        "folder.mkdir(parents=True)\n"
        "np.savez(folder / 'evaluations.npz', timesteps=np.array([1000]), results=np.array([[value]]), "
        "ep_lengths=np.ones((1, 1)))\n"
    )
    values = {0: "-50", 1: "1"}  # seed 0 trains, seed 1 exits 3, seed 2's job cannot even open its log

    def fake_train_command(run, root, *args):
        return [sys.executable, "-c", script, str(run.folder(root)), values.get(run.seed, "-1")]

    monkeypatch.setattr(tables, "train_command", fake_train_command)
    blocked = tmp_path / "sac_svg" / "h3" / "Pendulum-v1" / "seed2"
    blocked.parent.mkdir(parents=True)
    blocked.write_text("a file where the run's folder should be")
    with pytest.raises(SystemExit) as exit_:
        tables.main(
            [
                *GRID,
                "--launcher",
                "submitit",
                "--cluster",
                "local",
                "--root",
                str(tmp_path),
                "--timeout-min",
                "5",
                "--cpus-per-task",
                "1",
            ]
        )
    assert exit_.value.code == 1
    err = capsys.readouterr().err
    assert "FAILED (3): sac_svg/h3/Pendulum-v1/seed1" in err
    assert "FAILED (FailedJobError" in err and "sac_svg/h3/Pendulum-v1/seed2" in err
    assert "| SAC-SVG H-3 (this run) | -50 (n=1) |" in (tmp_path / "table2.md").read_text()


def test_a_grid_that_would_not_train_is_refused(tables, tmp_path, monkeypatch):
    monkeypatch.setattr(tables, "launch_local", lambda *args: pytest.fail("launched"))
    command = [
        "--envs",
        "Pendulum-v1",
        "--algos",
        "sac_svg",
        "--horizons",
        "3",
        "--seeds",
        "0",
        "--steps",
        "300",
        "--root",
        str(tmp_path),
    ]
    with pytest.raises(SystemExit, match="--steps 300 does not pass learning_starts 500 of sac_svg on Pendulum-v1"):
        tables.main(command)
    launched = []
    monkeypatch.setattr(tables, "launch_local", lambda commands, logs, jobs: launched.extend(commands) or [0] * len(commands))
    tables.main([*command, "--hyperparams", "learning_starts:100", "value_expansion_starts:200"])
    (launched_command,) = launched
    assert launched_command[launched_command.index("--hyperparams") :][:4] == [
        "--hyperparams",
        "horizon:3",
        "learning_starts:100",
        "value_expansion_starts:200",
    ]


def test_a_local_run_that_cannot_start_does_not_lose_the_others(tables, tmp_path, monkeypatch, capsys):
    def fake_run(command, log_file):
        if "1" == command[command.index("--seed") + 1]:
            raise FileNotFoundError("no such interpreter")
        write_evaluations(run_folder(command), -10.0 * (1 + int(command[command.index("--seed") + 1])))
        return 0

    monkeypatch.setattr(tables, "run_command", fake_run)
    with pytest.raises(SystemExit):
        tables.main([*GRID, "--root", str(tmp_path), "--jobs", "2"])
    assert "FAILED (FileNotFoundError: no such interpreter): sac_svg/h3/Pendulum-v1/seed1" in capsys.readouterr().err
    assert "| SAC-SVG H-3 (this run) | -20 ± 10 (n=2) |" in (tmp_path / "table2.md").read_text()


def test_the_documented_smoke_test_trains(tables):
    doc = tables.__doc__.replace("\\\n", " ")
    line = next(line for line in doc.splitlines() if "--steps 300" in line)
    argv = line.split("benchmarks.paper_tables", 1)[1].split()
    args = tables.parse_args(argv)
    tables.check_training_happens(args)  # raises SystemExit for a grid that would train nothing
    overrides = dict(item.split(":", 1) for item in args.hyperparams)
    assert args.steps > int(overrides["learning_starts"]) and args.steps > int(overrides["value_expansion_starts"])
