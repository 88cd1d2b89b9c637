"""
Reproduce the invariance paper's Tables 1 and 2 through the rl-zoo CLI.

Every (algorithm, env, horizon, seed) of the grid is one ``python -m sb3_invariant_mbrl.zoo train`` run with
its own log folder, evaluated by rl-zoo3's EvalCallback (``--eval-freq``, ``--eval-episodes``); the returns
at the requested steps are read back from rl-zoo3's ``evaluations.npz`` and printed as markdown tables in
the paper's layout (mean ± std. error over seeds), the paper's numbers beside ours.

    # Table 2 (H-3/4/5, 10 seeds, 200k steps) on this machine, 2 runs at a time
    python -m benchmarks.paper_tables --table 2 --jobs 2 --root runs/table2
    # the same grid as a SLURM job array (submitit), then the tables once the jobs are done
    python -m benchmarks.paper_tables --table 2 --launcher submitit --slurm-partition gpu --no-wait
    python -m benchmarks.paper_tables --table 2 --collect-only
    # smoke test: 300 steps on Pendulum-v1, learning from step 100 (the yml's learning_starts is 500)
    python -m benchmarks.paper_tables --envs Pendulum-v1 --algos sac_svg --horizons 3 --seeds 0 --steps 300 \\
        --eval-freq 150 --eval-episodes 1 --hyperparams learning_starts:100 value_expansion_starts:200 --root runs/smoke

A run that fails or a job that does not finish (a timeout, a crash) is reported; the table is still written
from the runs that finished, and the script then exits with status 1. A grid whose --steps would not pass
the yml's learning_starts is refused before anything is launched.

Table 1's POPLIN environments (no early termination, a different reward) are not in Gymnasium: by default
its columns are filled from the Gymnasium -v4 envs, which are then not comparable with the paper's numbers.
"""

import argparse
import math
import shlex
import subprocess
import sys
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

if not __package__:  # run by its path (python benchmarks/paper_tables.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from sb3_invariant_mbrl.cli_args import check_writable
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.summary import mean_sem

COLUMNS = ("Cheetah", "Walker", "Hopper", "Ant")

#: Gymnasium env of each column of the paper's tables (the MBPO envs correspond to these -v4 ones).
DEFAULT_ENVS = {"Cheetah": "HalfCheetah-v4", "Walker": "Walker2d-v4", "Hopper": "Hopper-v4", "Ant": "Ant-v4"}

#: The step the paper reports its tables at.
PAPER_STEP = 200_000

#: rl-zoo algorithm of our rows -> the paper's row name ("Ours" is the invariant model learner).
ROW_NAMES = {"sac": "SAC", "sac_svg": "SAC-SVG", "invariant_sac_svg": "Ours"}

# The paper's numbers (returns at 200k steps, mean and std. error over 10 seeds), column order COLUMNS.
# Table 1, POPLIN environments; rows marked * there are as reported by POPLIN.
PAPER_TABLE_1: dict[str, tuple[tuple[int, int], ...]] = {
    "*PETS": ((2288, 510), (282, 250), (114, 311), (1165, 113)),
    "*POPLIN-A": ((1562, 568), (-105, 125), (202, 481), (1148, 219)),
    "*POPLIN-P": ((4235, 566), (597, 239), (2055, 206), (2330, 160)),
    "*METRPO": ((2283, 450), (-1609, 328), (1272, 250), (282, 9)),
    "*SAC": ((4035, 134), (-382, 424), (2020, 346), (836, 34)),
    "SAC-SVG H-3": ((8211, 408), (-242, 606), (1869, 389), (3977, 357)),
    "Ours H-3": ((8509, 470), (-768, 427), (1801, 355), (4521, 307)),
}
# Table 2, MBPO environments.
PAPER_TABLE_2: dict[str, tuple[tuple[int, int], ...]] = {
    "SAC-SVG H-3": ((7296, 462), (3274, 364), (3055, 91), (3090, 160)),
    "Ours H-3": ((7253, 395), (2882, 416), (3090, 109), (3424, 320)),
    "SAC-SVG H-4": ((6917, 564), (3190, 374), (3109, 1126), (828, 435)),
    "Ours H-4": ((7206, 327), (3392, 407), (3204, 115), (2222, 383)),
    "SAC-SVG H-5": ((4305, 1025), (2538, 492), (2820, 316), (2440, 479)),
    "Ours H-5": ((6602, 345), (2916, 442), (3009, 280), (2162, 490)),
}
PAPER_TABLES = {1: PAPER_TABLE_1, 2: PAPER_TABLE_2}
TABLE_HORIZONS = {1: (3,), 2: (3, 4, 5)}
TABLE_CAPTIONS = {
    1: "Table 1 (POPLIN envs in the paper; ours on the Gymnasium envs named below, not return-comparable)",
    2: "Table 2 (MBPO envs in the paper; ours on the Gymnasium envs named below)",
}


@dataclass(frozen=True)
class Run:
    """One training run of the grid; ``horizon`` is None for algorithms without one (``sac``)."""

    algo: str
    env: str
    horizon: int | None
    seed: int

    @property
    def name(self) -> str:
        return f"{self.algo}/h{self.horizon if self.horizon is not None else '-'}/{self.env}/seed{self.seed}"

    def folder(self, root: Path) -> Path:
        """The ``-f`` log folder of this run alone (rl-zoo3 adds ``<algo>/<env>_<id>/`` below it)."""
        return root / self.name


def column_of(env: str) -> str:
    """The paper's column name of an env id (``HalfCheetah-v5`` -> ``Cheetah``), else the id itself."""
    family = env.split("-v")[0]
    for column, default in DEFAULT_ENVS.items():
        if default.split("-v")[0] == family:
            return column
    return env


def build_grid(algos: Sequence[str], envs: Sequence[str], horizons: Sequence[int], seeds: Sequence[int]) -> list[Run]:
    """The algorithm x env x horizon x seed grid (one horizon-less run per env and seed for ``sac``)."""
    grid = []
    for algo in algos:
        for horizon in [None] if algo == "sac" else horizons:
            grid += [Run(algo, env, horizon, seed) for env in envs for seed in seeds]
    return grid


def train_command(
    run: Run,
    root: Path,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    extra_hyperparams: Sequence[str],
    zoo_args: Sequence[str],
) -> list[str]:
    """The CLI call that trains ``run``; ``steps=0`` keeps the yml's ``n_timesteps``."""
    command = [sys.executable, "-m", "sb3_invariant_mbrl.zoo", "train", "--algo", run.algo, "--env", run.env]
    command += [
        "--seed",
        str(run.seed),
        "-f",
        str(run.folder(root)),
        "--eval-freq",
        str(eval_freq),
        "--eval-episodes",
        str(eval_episodes),
    ]
    if steps > 0:
        command += ["-n", str(steps)]
    hyperparams = ([f"horizon:{run.horizon}"] if run.horizon is not None else []) + list(extra_hyperparams)
    if hyperparams:
        command += ["--hyperparams", *hyperparams]  # one flag: rl-zoo3 keeps only the last --hyperparams
    return command + list(zoo_args)


def evaluations_file(run: Run, root: Path) -> Path | None:
    """The latest ``evaluations.npz`` rl-zoo3 wrote for ``run``, or None."""

    def experiment_id(path: Path) -> int:
        suffix = path.parent.name.rsplit("_", 1)[-1]
        return int(suffix) if suffix.isdigit() else -1

    experiments = sorted((run.folder(root) / run.algo).glob(f"{run.env}_*/evaluations.npz"), key=experiment_id)
    return experiments[-1] if experiments else None


def return_at(evaluations: Path, step: int, tolerance: int) -> float | None:
    """Mean evaluation return at the last evaluation at or before ``step``, if it is within ``tolerance`` of it."""
    with np.load(evaluations) as data:
        timesteps, results = data["timesteps"], data["results"]
    before = np.flatnonzero(timesteps <= step)
    if before.size == 0 or step - timesteps[before[-1]] >= max(tolerance, 1):
        return None
    return float(np.mean(results[before[-1]]))


def collect(
    runs: Iterable[Run], root: Path, steps: Sequence[int], tolerance: int
) -> dict[tuple[str, int | None, str, int], list[float]]:
    """``(algo, horizon, env, step) -> [return of each seed that reached step]``."""
    returns: dict[tuple[str, int | None, str, int], list[float]] = {}
    for run in runs:
        path = evaluations_file(run, root)
        for step in steps:
            value = return_at(path, step, tolerance) if path is not None else None
            if value is not None:
                returns.setdefault((run.algo, run.horizon, run.env, step), []).append(value)
    return returns


def format_cell(values: Sequence[float] | None, n_expected: int | None = None) -> str:
    """``"mean ± se"`` rounded as the paper does; ``—`` for no data, ``(n=k)`` when seeds are missing."""
    if not values:
        return "—"
    mean, stderr = mean_sem(values)
    cell = f"{mean:.0f}" if math.isnan(stderr) else f"{mean:.0f} ± {stderr:.0f}"
    if n_expected is not None and len(values) < n_expected:
        cell += f" (n={len(values)})"
    return cell


def _row_name(algo: str, horizon: int | None) -> str:
    name = ROW_NAMES.get(algo, algo)
    return name if horizon is None else f"{name} H-{horizon}"


def format_table(
    table: int,
    returns: dict[tuple[str, int | None, str, int], list[float]],
    algos: Sequence[str],
    envs: Sequence[str],
    horizons: Sequence[int],
    step: int,
    n_seeds: int,
) -> str:
    """One markdown table in the paper's layout: for each row, the paper's numbers then ours."""
    paper = PAPER_TABLES[table]
    columns = [column_of(env) for env in envs]
    lines = [
        f"**{TABLE_CAPTIONS[table]}**: return at {step:,} steps, mean ± std. error over seeds "
        f"(ours: {n_seeds} seeds; paper: 10 seeds at {PAPER_STEP:,} steps). Ours = invariant_sac_svg.",
        "",
        "| | " + " | ".join(f"{column} ({env})" if column != env else env for column, env in zip(columns, envs)) + " |",
        "|---" * (len(envs) + 1) + "|",
    ]

    def paper_cells(name: str) -> list[str]:
        values = paper[name]
        return [f"{values[COLUMNS.index(c)][0]} ± {values[COLUMNS.index(c)][1]}" if c in COLUMNS else "—" for c in columns]

    show_paper = step == PAPER_STEP
    if show_paper:  # the paper's baselines that we did not run come first, as in the paper
        ours = {_row_name(algo, None) for algo in algos}
        for name in paper:
            if " H-" not in name and name.lstrip("*") not in ours:
                lines.append(f"| {name} (paper) | " + " | ".join(paper_cells(name)) + " |")
    for horizon in [None, *horizons]:
        for algo in algos:
            if (algo == "sac") != (horizon is None):
                continue
            name = _row_name(algo, horizon)
            paper_name = next((key for key in paper if key.lstrip("*") == name), None)
            if show_paper and paper_name is not None:
                lines.append(f"| {paper_name} (paper) | " + " | ".join(paper_cells(paper_name)) + " |")
            cells = [format_cell(returns.get((algo, horizon, env, step)), n_seeds) for env in envs]
            lines.append(f"| {name} (this run) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- launching


def run_command(command: Sequence[str], log_file: str) -> int:
    """Run one training command, its output into ``log_file``; returns the exit code (also on SLURM)."""
    Path(log_file).parent.mkdir(parents=True, exist_ok=True)
    with open(log_file, "w") as log:
        return subprocess.run(list(command), stdout=log, stderr=subprocess.STDOUT, check=False).returncode


#: What became of one run: its exit code, or why it has none (the job crashed, timed out, could not start).
Outcome = int | str


def _why(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[-1] if lines else ''}"


def _run_safely(command: Sequence[str], log_file: str) -> Outcome:
    try:
        return run_command(command, log_file)
    except Exception as error:  # one run that cannot even start must not lose the others
        return _why(error)


def launch_local(commands: Sequence[list[str]], logs: Sequence[str], jobs: int) -> list[Outcome]:
    """Run the commands here, ``jobs`` at a time (each one is its own process)."""
    with ThreadPoolExecutor(max_workers=max(jobs, 1)) as pool:
        return list(pool.map(_run_safely, commands, logs))


def make_executor(args: argparse.Namespace):
    """submitit's AutoExecutor (SLURM when present; ``--cluster local`` or ``debug`` without it)."""
    try:
        import submitit
    except ImportError:
        raise SystemExit(
            "error: --launcher submitit needs submitit: pip install submitit (from a clone: pip install -e '.[cluster]')"
        ) from None

    return submitit.AutoExecutor(folder=str(Path(args.root) / "submitit"), cluster=args.cluster)


def launch_submitit(commands: Sequence[list[str]], logs: Sequence[str], args: argparse.Namespace) -> list:
    """
    Submit the commands as one job array. ``--jobs`` caps how many run at once; by default all of them may
    (the scheduler queues what does not fit).
    """
    executor = make_executor(args)
    parameters = {"name": "paper_tables", "timeout_min": args.timeout_min, "cpus_per_task": args.cpus_per_task}
    parameters["slurm_array_parallelism"] = args.jobs or max(len(commands), 1)
    if args.gpus_per_node:
        parameters["gpus_per_node"] = args.gpus_per_node
    if args.slurm_partition:
        parameters["slurm_partition"] = args.slurm_partition
    executor.update_parameters(**parameters)
    return executor.map_array(run_command, commands, logs)


def wait_for(jobs: Sequence) -> list[Outcome]:
    """Each job's exit code, or why it has none: one failed or timed-out job does not stop the others' collection."""
    outcomes: list[Outcome] = []
    for job in jobs:
        try:
            outcomes.append(job.result())
        except Exception as error:  # submitit's FailedJobError, UncompletedJobError (timeout, preemption), ...
            outcomes.append(_why(error))
    return outcomes


def _yml_entry(algo: str, env: str) -> dict:
    """The rl-zoo yml entry a run of ``algo`` on ``env`` starts from (ours, or rl-zoo3's own), or {}."""
    import yaml

    from sb3_invariant_mbrl.zoo import ALGORITHMS, default_conf_file

    if algo in ALGORITHMS:
        path = default_conf_file(algo)
    else:
        import rl_zoo3

        path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    if not path.is_file():
        return {}
    entries = yaml.safe_load(path.read_text()) or {}
    return entries.get(env) or entries.get("default") or {}


def check_training_happens(args: argparse.Namespace) -> None:
    """Refuse a grid in which some run's ``--steps`` would not pass its ``learning_starts``: it would train nothing."""
    if args.steps <= 0:
        return
    overrides = dict(item.split(":", 1) for item in args.hyperparams if ":" in item)
    for algo in args.algos:
        for env in args.envs:
            value = overrides.get("learning_starts", _yml_entry(algo, env).get("learning_starts"))
            if value is not None and args.steps <= int(float(value)):
                raise SystemExit(
                    f"error: --steps {args.steps} does not pass learning_starts {value} of {algo} on {env}: the runs would "
                    "train nothing. "
                    "Raise --steps or pass --hyperparams learning_starts:N (with the other overrides, in the one flag)."
                )


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--table", type=int, choices=(1, 2), default=2, help="which paper table (sets the default horizons)")
    parser.add_argument(
        "--algos", nargs="+", default=["sac_svg", "invariant_sac_svg"], help="rl-zoo algorithms; 'sac' adds rl-zoo3's SAC"
    )
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS.values()))
    parser.add_argument("--horizons", nargs="+", type=int, default=None, help="default: 3 (table 1) or 3 4 5 (table 2)")
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--steps", type=int, default=PAPER_STEP, help="training steps (-n); 0 keeps the yml's n_timesteps")
    parser.add_argument("--report-at", nargs="+", type=int, default=None, help="steps to tabulate (default: --steps, or 200k)")
    parser.add_argument("--eval-freq", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--hyperparams", nargs="*", default=[], help="extra rl-zoo KEY:VALUE overrides for every run")
    parser.add_argument("--zoo-args", default="--verbose 0 --num-threads 1", help="extra rl-zoo train flags, one string")
    parser.add_argument("--root", default="runs/paper_tables", help="one log folder per run below it")
    parser.add_argument("--output", default=None, help="markdown file (default: ROOT/table<N>.md)")
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="runs at a time (local, default 1) / array parallelism (submitit, default: the whole grid)",
    )
    parser.add_argument("--launcher", choices=("local", "submitit"), default="local")
    parser.add_argument("--cluster", default=None, help="submitit cluster: None picks SLURM when present; 'local', 'debug'")
    parser.add_argument("--slurm-partition", default=None)
    parser.add_argument("--timeout-min", type=int, default=72 * 60)
    parser.add_argument("--cpus-per-task", type=int, default=2)
    parser.add_argument("--gpus-per-node", type=int, default=0)
    parser.add_argument("--no-wait", action="store_true", help="submitit: submit and exit; collect later")
    parser.add_argument("--collect-only", action="store_true", help="only read the evaluations and print the tables")
    parser.add_argument("--rerun", action="store_true", help="train again runs whose evaluations already cover --report-at")
    args = parser.parse_args(argv)
    args.horizons = args.horizons or list(TABLE_HORIZONS[args.table])
    args.report_at = args.report_at or [args.steps or PAPER_STEP]
    return args


def main(argv: Sequence[str] | None = None) -> str:
    """
    Train the grid (unless ``--collect-only``) and return (and print, and write) the markdown tables.

    :raise SystemExit: With status 1 after writing the tables, when some run failed or did not finish.
    """
    args = parse_args(argv)
    root = Path(args.root)
    grid = build_grid(args.algos, args.envs, args.horizons, args.seeds)
    last_step = max(args.report_at)
    output = Path(args.output) if args.output else root / f"table{args.table}.md"
    try:
        check_writable(output)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    failures = []
    if not args.collect_only:
        check_training_happens(args)
        todo = [
            run
            for run in grid
            if args.rerun
            or (path := evaluations_file(run, root)) is None
            or return_at(path, last_step, args.eval_freq) is None
        ]
        commands = [
            train_command(
                run, root, args.steps, args.eval_freq, args.eval_episodes, args.hyperparams, shlex.split(args.zoo_args)
            )
            for run in todo
        ]
        logs = [str(run.folder(root) / "train.log") for run in todo]
        print(f"{len(todo)} of {len(grid)} runs to train ({args.launcher})", file=sys.stderr)
        if args.launcher == "submitit":
            jobs = launch_submitit(commands, logs, args)
            print(f"submitted {len(jobs)} jobs: {jobs[0].job_id if jobs else '-'} ...", file=sys.stderr)
            if args.no_wait:
                return ""
            outcomes = wait_for(jobs)
        else:
            outcomes = launch_local(commands, logs, args.jobs or 1)
        failures = [(run, log, outcome) for run, log, outcome in zip(todo, logs, outcomes) if outcome != 0]
        for run, log, outcome in failures:
            print(f"FAILED ({outcome}): {run.name}, see {log}", file=sys.stderr)
    returns = collect(grid, root, args.report_at, args.eval_freq)
    markdown = "\n".join(
        format_table(args.table, returns, args.algos, args.envs, args.horizons, step, len(args.seeds))
        for step in args.report_at
    )
    write_atomically(output, markdown)
    print(markdown)
    if failures:
        print(
            f"{len(failures)} of {len(todo)} runs failed or did not finish; {output} holds the runs that finished.",
            file=sys.stderr,
        )
        raise SystemExit(1)
    return markdown


if __name__ == "__main__":
    main()
