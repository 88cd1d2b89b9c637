"""
The paper's model-learning experiments at a scale that can tell, with the living invariant trainer (issue 11).

Stages (each resumable: a stage skips what it has already recorded, so rerun the same command after a stop):

- ``collect``: SB3 SAC buffers of 100k steps (10k random first) on HalfCheetah-v4, Hopper-v4 and Humanoid-v4
  with the package's own ``offline collect`` -> ``benchmarks/data/<env>_sac_100k.pkl`` (git-ignored).
- ``fig5``: Figure 5 on HalfCheetah-v4 and Hopper-v4 with ``offline shift`` on each buffer: MLE, the literal
  pseudocode (``invariant_literal``), the default invariant trainer and ``invariant_living`` (critic at the CPU
  preset's size), fit from scratch on the first N transitions (N = 5k..80k), every model the same number of
  gradient steps (1000), 5 seeds, scored on
  H = 1, 3, 5 both ways: on the 10k transitions right after the training slice (``in_distribution``: the newest
  data when the fit ends, as the callback scores it) and on the buffer's last 10k (``shifted``: a later policy).
  One CSV per env, written after every fit.
- ``causal``: issue 40's Figure 5 rows: MLE, the causal trainer with its defaults (the statistical drop test,
  ``discovery="drop_test"``), the dense control (``discovery="dense"``) and the fixed-ratio drop rule that was the
  default before (``discovery="drop"``, for the before and after) and the calibration's fourth-round choice
  (``causal_decay``: ``floor_decay=0.5``), with fig5's sizes, seeds, fits and scoring, all on
  the same buffer, into ``causal_fig5_<env>.csv``. A rebuilt buffer need not be the one ``fig5_<env>.csv`` was fit on
  (``offline collect`` is not bit-reproducible across machines), so the file holds its own MLE rows; the report
  compares them with the committed ones to say whether it is the same buffer. Issue 23's rows (its ``causal`` was the
  drop rule, on an earlier rebuilt buffer) are kept in ``issue23_causal/``.
- ``knee``: issue 40's Humanoid left knee: ``offline parents`` on the Humanoid buffer with the causal trainer's default
  rule, the drop rule it replaced and the fourth round's choice (``causal_decay``), 3 seeds -> ``knee_humanoid.npz``
  and its learned masks (``knee_humanoid_masks.npz``, both git-ignored); the report counts the masks' edges into the
  knee (``knee_humanoid_mask.csv``, committed). Issue 23's count (the drop rule, an earlier buffer) is in ``issue23_causal/``.
- ``fig4``: Figure 4 with ``offline mask`` on the Humanoid buffer, one CSV per seed.
- ``parents``: ``offline parents`` heat maps (Humanoid with the knee figure, and HalfCheetah), with the causal
  trainer's learned masks beside them (the Humanoid left knee's learned parents against the paper's joints).
- ``ablation``: the appendix's per-state against per-variable invariance on the Humanoid buffer (``invariant_living``
  both ways, ``invariance="per_state"`` for the second), N = 20k, 5 seeds, with MLE for scale.
- ``curves``: learning curves with ``benchmarks.compare_algorithms`` (SB3 SAC, SACSVG-H3, InvariantSACSVG-H3, CPU-sized,
  50k steps, checkpoints every 5k, 3 seeds, one JSON record per run).
- ``report``: the tables and the verdicts -> ``benchmarks/results/paper_experiments.md``.

    OMP_NUM_THREADS=1 python -m benchmarks.paper_experiments collect fig4 parents fig5 curves report
    OMP_NUM_THREADS=1 python -m benchmarks.paper_experiments fig5 --envs Hopper-v4   # one part
    OMP_NUM_THREADS=1 python -m benchmarks.paper_experiments curves --curve-envs Walker2d-v4   # the curves' extra env

Every command is printed as it would be typed; with ``--device cuda`` the fits run on a GPU.
"""

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

if not __package__:  # run by its path (python benchmarks/paper_experiments.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from benchmarks.paper_report import write_report
from benchmarks.records import read_record, save_record

ROOT = Path(__file__).resolve().parent
DATA = ROOT / "data"
RESULTS = ROOT / "results" / "paper"
TIMINGS = RESULTS / "stage_seconds.json"

FIG5_ENVS = ["HalfCheetah-v4", "Hopper-v4"]
#: The learning curves run on FIG5_ENVS by default; Walker2d-v4 is the issue's "if time allows".
CURVE_ENVS = [*FIG5_ENVS, "Walker2d-v4"]
HUMANOID = "Humanoid-v4"
BUFFER_STEPS = 100_000
SIZES = ["5000", "10000", "20000", "40000", "80000"]
SEEDS = ["0", "1", "2", "3", "4"]
TRAINERS = ["mle", "invariant_literal", "invariant", "invariant_living"]
#: Issue 40's Figure 5 rows: the causal trainer with its defaults (the statistical drop test, per-variable (32, 32)
#: networks), the same per-variable architecture with every edge (``discovery="dense"``, the control that tells the
#: mask from the architecture), the fixed-ratio drop rule it replaced (``discovery="drop"``) and MLE refit on the same
#: buffer (the ratios' denominators), into ``causal_fig5_<env>.csv``.
#: ``causal_decay`` is the calibration's fourth-round choice, the floor falling with the data (``floor_decay=0.5``),
#: measured here before it may become the default.
CAUSAL_TRAINERS = ["mle", "causal", "causal_dense=causal", "causal_drop=causal", "causal_decay=causal"]
#: Issue 40's knee fits: the causal trainer's default rule, the drop rule it replaced, and the fourth round's choice.
KNEE_TRAINERS = ["causal", "causal_drop=causal", "causal_decay=causal"]
KNEE_KWARGS = json.dumps({"causal_drop": {"discovery": "drop"}, "causal_decay": {"discovery_kwargs": {"floor_decay": 0.5}}})
#: One fit configuration for every trainer: 1000 gradient steps per model, width 128, windows of 5 transitions.
FIT = ["--updates", "1000", "--batch-size", "128", "--hidden", "128", "--max-test-windows", "2000"]
#: The invariant trainers' critic g at the CPU preset's size (64 hidden units, 32 outputs): the paper's 512 x 128
#: critic costs about 11x an MLE update's arithmetic at these sizes, which this CPU cannot afford 200 times over.
CRITIC = {"critic_hidden": [64], "critic_output_dim": 32}
INVARIANT_KWARGS = json.dumps({label: CRITIC for label in ("invariant_literal", "invariant", "invariant_living")})
CAUSAL_KWARGS = json.dumps(
    {
        "causal_dense": {"discovery": "dense"},
        "causal_drop": {"discovery": "drop"},
        "causal_decay": {"discovery_kwargs": {"floor_decay": 0.5}},
    }
)


def shift_scoring(seeds: list[str]) -> list[str]:
    """How ``offline shift`` scores every fit here: the next and the last 10k transitions, H = 1, 3, 5, ``seeds``, FIT."""
    return ["--test-size", "10000", "--horizons", "1", "3", "5", "--seeds", *seeds, *FIT]


SHIFT_SCORING = shift_scoring(SEEDS)
CURVE_CHECKPOINTS = [str(5000 * k) for k in range(1, 11)]


def buffer_path(env_id: str) -> Path:
    return DATA / f"{env_id.split('-')[0].lower()}_sac_{BUFFER_STEPS // 1000}k.pkl"


def offline(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb3_invariant_mbrl.offline", *args]


def shown(command: list[str]) -> str:
    """The command as a reader types it, from the repository root."""
    text = shlex.join(["python", *command[1:]] if command[0] == sys.executable else command)
    return text.replace(str(ROOT.parent) + "/", "")


def run(stage: str, command: list[str]) -> None:
    print("$", shown(command), flush=True)
    start = time.perf_counter()
    subprocess.run(
        command, check=True, cwd=ROOT.parent, env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    )
    if (
        stage == "curves"
    ):  # each run records its own training time; the stage's, split over processes and sessions, would mislead
        return
    timings = read_record(TIMINGS) or {}
    timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - start
    save_record(TIMINGS, timings)


def resumed_into(output: Path, threads: list[str], figure: bool = True) -> list[str]:
    """An offline command's last arguments: resume into ``output``, its figure beside it (``<stem>_figure.png``)."""
    drawn = ["--figure", str(output.with_name(f"{output.stem}_figure.png"))] if figure else []
    return ["--resume", "--output", str(output), *drawn, *threads]


def commands(stage: str, envs: list[str], device: str, jobs: int = 1, curve_envs: list[str] | None = None) -> list[list[str]]:
    """
    The commands of one stage, those whose output already exists left out (``curve_envs``: the curves' envs, ``envs`` by
    default).
    """
    threads = ["--threads", "1", "--device", device]
    if stage == "collect":
        return [
            offline(
                "collect",
                "--env",
                env_id,
                "--steps",
                str(BUFFER_STEPS),
                "--learning-starts",
                "10000",
                "--seed",
                "0",
                "--output",
                str(buffer_path(env_id)),
                "--threads",
                "1",
            )
            for env_id in [*envs, HUMANOID]
            if not buffer_path(env_id).exists()
        ]
    if stage in ("fig5", "causal"):
        trainers, kwargs, prefix = (
            (TRAINERS, INVARIANT_KWARGS, "") if stage == "fig5" else (CAUSAL_TRAINERS, CAUSAL_KWARGS, "causal_")
        )
        return [
            offline(
                "shift",
                str(buffer_path(env_id)),
                "--trainers",
                *trainers,
                "--trainer-kwargs",
                kwargs,
                "--sizes",
                *SIZES,
                *SHIFT_SCORING,
                *resumed_into(RESULTS / f"{prefix}fig5_{env_id}.csv", threads),
            )
            for env_id in envs
        ]
    if stage == "fig4":
        return [
            offline(
                "mask",
                str(buffer_path(HUMANOID)),
                "--env",
                HUMANOID,
                "--test-size",
                "10000",
                "--horizons",
                "3",
                "5",
                "--seeds",
                seed,
                *FIT,
                "--updates",
                "2000",
                "--output",
                str(RESULTS / "fig4_runs" / f"seed{seed}.csv"),
                "--figure",
                str(RESULTS / "fig4_runs" / f"seed{seed}.png"),
                *threads,
            )
            for seed in SEEDS
            if not (RESULTS / "fig4_runs" / f"seed{seed}.csv").exists()
        ]
    if stage == "parents":
        return [
            parents_command(HUMANOID, "parents_humanoid", threads, env_flag=True),
            parents_command("HalfCheetah-v4", "parents_halfcheetah", threads, env_flag=False),
        ]
    if stage == "knee":
        return [
            offline(
                "parents",
                str(buffer_path(HUMANOID)),
                "--env",
                HUMANOID,
                "--trainers",
                *KNEE_TRAINERS,
                "--trainer-kwargs",
                KNEE_KWARGS,
                "--seeds",
                *SEEDS[:3],
                "--test-size",
                "10000",
                *FIT,
                *resumed_into(RESULTS / "knee_humanoid.npz", threads),
            )
        ]
    if stage == "ablation":
        return [
            offline(
                "shift",
                str(buffer_path(HUMANOID)),
                "--trainers",
                "mle",
                "per_dim=invariant_living",
                "per_state=invariant_living",
                "--trainer-kwargs",
                json.dumps({"per_dim": CRITIC, "per_state": {"invariance": "per_state", **CRITIC}}),
                "--sizes",
                "20000",
                *SHIFT_SCORING,
                *resumed_into(RESULTS / "ablation_Humanoid-v4.csv", threads),
            )
        ]
    if stage == "curves":
        return [
            [
                sys.executable,
                "-m",
                "benchmarks.compare_algorithms",
                "--envs",
                *(curve_envs or envs),
                "--algorithms",
                "SAC",
                "SACSVG-H3",
                "InvariantSACSVG-H3",
                *(["SACSVG-H3-causal"] if set(curve_envs or envs) <= set(FIG5_ENVS) else []),  # issue 23's envs only
                "--seeds",
                "0",
                "1",
                "2",
                "--checkpoints",
                *CURVE_CHECKPOINTS,
                "--jobs",
                str(jobs),
                "--runs-dir",
                str(RESULTS / "curves_runs"),
                "--output",
                str(RESULTS / "curves.md"),
            ]
        ]
    raise ValueError(stage)


def parents_command(env_id: str, name: str, threads: list[str], env_flag: bool) -> list[str]:
    """
    ``offline parents`` on the env's buffer (MLE and the two invariant trainers, 3 seeds) -> ``<name>.npz`` and its figure;
    ``env_flag`` passes ``--env`` (the Humanoid knee figure needs the env's joint names).
    """
    return offline(
        "parents",
        str(buffer_path(env_id)),
        *(["--env", env_id] if env_flag else []),
        "--trainers",
        "mle",
        "invariant",
        "invariant_living",
        "causal",  # issue 23: its learned mask (``<name>_masks.npz``) beside the Jacobians
        "--seeds",
        "0",
        "1",
        "2",
        "--trainer-kwargs",
        json.dumps({label: CRITIC for label in ("invariant", "invariant_living")}),
        "--test-size",
        "10000",
        *FIT,
        *resumed_into(RESULTS / f"{name}.npz", threads),
    )


STAGES = ["collect", "fig5", "causal", "knee", "fig4", "parents", "ablation", "curves", "report"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stages", nargs="+", choices=STAGES)
    parser.add_argument(
        "--envs", nargs="+", default=FIG5_ENVS, choices=FIG5_ENVS, help="envs of fig5 and curves (collect adds Humanoid)"
    )
    parser.add_argument("--curve-envs", nargs="+", choices=CURVE_ENVS, help="envs of curves (default: --envs)")
    parser.add_argument("--device", default="cpu", help="torch device of the offline fits (cpu, cuda)")
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="curves: learning runs at a time, one process each (2 on a 2-core machine with nothing else running)",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands that would run")
    args = parser.parse_args()
    DATA.mkdir(parents=True, exist_ok=True)
    (RESULTS / "fig4_runs").mkdir(parents=True, exist_ok=True)
    for stage in args.stages:
        if stage == "report":
            print(write_report(RESULTS, ROOT.parent / "benchmarks" / "results" / "paper_experiments.md").read_text())
            continue
        for command in commands(stage, args.envs, args.device, args.jobs, args.curve_envs):
            missing = [part for part in command if part.startswith(str(DATA)) and not Path(part).exists()]
            if missing and stage != "collect":
                print(f"skipped ({shown([missing[0]])} is missing: run the collect stage first):", shown(command), flush=True)
            elif args.dry_run:
                print("$", shown(command))
            else:
                run(stage, command)


if __name__ == "__main__":
    main()
