"""
TQC-SVG against sb3-contrib's TQC (and SACSVG beside it) on HalfCheetah-v4, on a CPU.

    OMP_NUM_THREADS=1 python -m benchmarks.tqcsvg_vs_tqc learning  # 30k steps x 3 seeds, evaluation returns
    OMP_NUM_THREADS=1 python -m benchmarks.tqcsvg_vs_tqc timing    # TQC vs TQCSVG(horizon=0) per env step, one run
    python -m benchmarks.tqcsvg_vs_tqc tables                      # only rebuild the table

(``python benchmarks/tqc_svg.py ...``, the old path, runs the same.)

Algorithms: ``TQC`` is ``sb3_contrib.TQC("MlpPolicy", env)`` with every default; ``TQCSVG-H3`` is
``TQCSVG(env, preset="cpu")`` and ``SACSVG-H3`` is ``SACSVG(env, preset="cpu")`` (both ``horizon=3``, the
default); ``TQCSVG-H0`` is ``TQCSVG(env, horizon=0)`` with TQC's defaults spelled out (learning rate, batch,
temperature, 2 x 256 networks, ``learning_starts=100``), i.e. the same algorithm as ``TQC`` plus this package's
input normalisation and per-phase timers.

- ``learning``: each run to the last checkpoint, the deterministic policy evaluated (5 episodes) at each one,
  as ``benchmarks.presets_vs_sac learning`` does. ``SACSVG-H3`` is the same agent as that benchmark's ``SACSVG-cpu``:
  where its records exist (``benchmarks/results/presets/runs/learning/SACSVG-cpu__<env>__<seed>.json``) they
  are used instead of a rerun, and the table says so.
- ``timing``: ``TQC`` and ``TQCSVG-H0`` in turn, ``--repeats`` interleaved repeats in one process; after the
  random warm-up steps and 20 untimed training steps, ``--steps`` training steps are timed. One record.

Every run writes one small JSON record under ``benchmarks/results/tqc_svg/runs/<part>/`` (commit them: the table is
rebuilt from them); recorded runs are skipped, so an interrupted benchmark resumes with the same command. The table,
from whatever is recorded, goes to ``benchmarks/results/tqc_svg.md`` after every record (the folder and file keep the
benchmark's old name).
"""

import argparse
import sys
import time
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/tqcsvg_vs_tqc.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.agents import make_agent, run_one
from benchmarks.jobs import Job, run_jobs
from benchmarks.machine import record_sets_note
from benchmarks.presets_vs_sac import RUNS as PRESET_RUNS
from benchmarks.presets_vs_sac import add_learning_arguments, load_note, one_thread, return_table, seed_count
from benchmarks.records import load_records, read_record
from sb3_invariant_mbrl.files import write_atomically

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "tqc_svg" / "runs"
LEARNING = ["TQC", "TQCSVG-H3", "SACSVG-H3"]
TIMING = ["TQC", "TQCSVG-H0"]
#: Row label -> the agent (:data:`benchmarks.agents.AGENTS`) it trains.
AGENT_OF = {"TQC": "TQC", "TQCSVG-H0": "TQCSVG-H0", "TQCSVG-H3": "TQCSVG-cpu", "SACSVG-H3": "SACSVG-cpu"}
#: TQCSVG(horizon=0)'s time per step, as a multiple of TQC's, that the issue asks for.
COST_TARGET = 1.05


def cited_path(algorithm: str, env_id: str, seed: int) -> Path | None:
    """The presets benchmark's record of the same agent, which stands in for a rerun (SACSVG-H3 only)."""
    return PRESET_RUNS / "learning" / f"SACSVG-cpu__{env_id}__{seed}.json" if algorithm == "SACSVG-H3" else None


def learning_path(algorithm: str, env_id: str, seed: int) -> Path:
    return RUNS / "learning" / f"{algorithm}__{env_id}__{seed}.json"


def learning_records(env_id: str, seeds: list[int]) -> dict[str, list[dict[str, Any]]]:
    """Per algorithm, the records done (own first, else the cited one), each with ``cited`` set."""
    runs: dict[str, list[dict[str, Any]]] = {}
    for algorithm in LEARNING:
        runs[algorithm] = []
        for seed in seeds:
            own = read_record(learning_path(algorithm, env_id, seed))
            cited_at = cited_path(algorithm, env_id, seed)
            cited = read_record(cited_at) if own is None and cited_at is not None else None
            if own is not None:
                runs[algorithm].append({**own, "cited": False})
            elif cited is not None:
                runs[algorithm].append({**cited, "cited": True})
    return runs


def timing_record(env_id: str, repeats: int, steps: int, warmup_steps: int = 20) -> dict[str, Any]:
    """Seconds per env step of each timed algorithm, interleaved repeats in this one process."""
    seconds: dict[str, list[float]] = {algorithm: [] for algorithm in TIMING}
    for repeat in range(repeats):
        for algorithm in TIMING:
            model = make_agent(AGENT_OF[algorithm], env_id, seed=repeat)
            model.learn(model.learning_starts + warmup_steps)
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            seconds[algorithm].append((time.perf_counter() - start) / steps)
            print(f"  repeat {repeat}: {algorithm} {1000 * seconds[algorithm][-1]:.2f} ms/step", flush=True)
    return dict(env=env_id, repeats=repeats, steps=steps, warmup_steps=warmup_steps, seconds_per_step=seconds)


# ------------------------------------------------------------------ tables


def learning_lines(env_id: str, seeds: list[int]) -> list[str]:
    runs = learning_records(env_id, seeds)
    checkpoints = next((r["checkpoints"] for rs in runs.values() for r in rs), None)
    if checkpoints is None:
        return [f"- {env_id}: no learning run done yet (all {len(LEARNING) * len(seeds)} to do).", ""]
    cited = {
        a: f"{a} (records of `python -m benchmarks.presets_vs_sac learning`, SACSVG-cpu: the same call)"
        for a, rs in runs.items()
        if any(r["cited"] for r in rs)
    }
    lines = [f"#### {env_id}: evaluation return (mean ± std. error over the seeds done; 5 episodes per evaluation)", ""]
    lines += [*return_table(runs, checkpoints, cited), ""]
    if runs["TQCSVG-H3"] and runs["TQC"]:
        ours, theirs = (float(np.mean([r["returns"][-1] for r in runs[a]])) for a in ("TQCSVG-H3", "TQC"))
        complete = all(len(runs[a]) == len(seeds) for a in ("TQCSVG-H3", "TQC"))
        ahead = ours >= theirs
        verdict = (
            ("met" if ahead else "not met")
            if complete
            else f"not settled ({'ahead' if ahead else 'behind'} on the seeds done)"
        )
        lines.append(
            f"- Target (TQCSVG-H3's mean return at {checkpoints[-1] // 1000}k >= TQC's, {len(seeds)} seeds each): {verdict}; "
            f"TQCSVG-H3 {ours:.0f} ({seed_count(runs['TQCSVG-H3'])}) against TQC {theirs:.0f} ({seed_count(runs['TQC'])})."
        )
    missing = [f"{a} seed {s}" for a in LEARNING for s in seeds if not any(r["seed"] == s for r in runs[a])]
    lines += [f"- Not run yet: {', '.join(missing)}." if missing else f"- All {len(LEARNING) * len(seeds)} runs done.", ""]
    return lines + load_note([r for rs in runs.values() for r in rs if not r["cited"]])


def timing_lines(records: list[dict[str, Any]]) -> list[str]:
    lines = []
    for r in records:
        per = {a: r["seconds_per_step"][a] for a in TIMING}
        lines += [
            f"#### {r['env']}: time per environment step, TQC against TQCSVG(horizon=0) ({r['repeats']} interleaved repeats "
            "in one "
            f"process, {r['steps']} timed training steps each, one thread)",
            "",
            "| algorithm | ms / env step, best | ms / env step, mean ± std | x TQC, best | x TQC, mean |",
            "|---|---|---|---|---|",
        ]
        for algorithm, values in per.items():
            lines.append(
                f"| {algorithm} | {1000 * min(values):.2f} | {1000 * np.mean(values):.2f} ± {1000 * np.std(values):.2f} | "
                f"{min(values) / min(per['TQC']):.3f}x | {np.mean(values) / np.mean(per['TQC']):.3f}x |"
            )
        ratio = min(per["TQCSVG-H0"]) / min(per["TQC"])
        lines += [
            "",
            f"- Target (TQCSVG(horizon=0) <= {COST_TARGET}x TQC per step, best of the repeats): "
            f"{'met' if ratio <= COST_TARGET else 'missed'} ({ratio:.3f}x).",
            "",
        ]
    return lines + load_note(records)


def write_tables(envs: list[str], seeds: list[int], output: Path) -> str:
    timing = load_records(RUNS / "timing")
    learning = [record for env_id in envs for runs in learning_records(env_id, seeds).values() for record in runs]
    lines = [*record_sets_note(learning), *[line for env_id in envs for line in learning_lines(env_id, seeds)]]
    text = "\n".join(lines + timing_lines(timing))
    output.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(output, text + "\n")
    return text


# ------------------------------------------------------------------ main


def planned_jobs(args: argparse.Namespace) -> list[Job]:
    """The ``(record path, (function, *args))`` of every run the command asks for (recorded ones are skipped later)."""
    jobs: list[Job] = []
    if args.part == "learning":
        for env_id in args.envs:
            for seed in args.seeds:
                for algorithm in args.algorithms:
                    cited = cited_path(algorithm, env_id, seed)
                    if cited is None or read_record(cited) is None:
                        run = (run_one, algorithm, env_id, seed, args.checkpoints, args.eval_episodes, AGENT_OF[algorithm])
                        jobs.append((learning_path(algorithm, env_id, seed), run))
    elif args.part == "timing":
        for env_id in args.envs:
            jobs.append(
                (
                    RUNS / "timing" / f"{env_id}__{args.repeats}x{args.steps}.json",
                    (timing_record, env_id, args.repeats, args.steps),
                )
            )
    return jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=["learning", "timing", "tables"])
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v4"])
    parser.add_argument("--algorithms", nargs="+", default=LEARNING, choices=LEARNING, help="learning runs to do")
    add_learning_arguments(parser)
    parser.add_argument("--steps", type=int, default=500, help="timed training steps per timing repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--output", type=Path, default=RESULTS / "tqc_svg.md")
    args = parser.parse_args()
    RUNS.mkdir(parents=True, exist_ok=True)  # fail now, not after an hour of training
    one_thread()
    run_jobs(planned_jobs(args), args.part, lambda: write_tables(args.envs, args.seeds, args.output))


if __name__ == "__main__":
    main()
