"""
SACSVG, InvariantSACSVG and SB3's SAC on the same envs, seeds and checkpoints, on a CPU.

    python -m benchmarks.compare_algorithms --jobs 2

Every (algorithm, env, seed) run trains in its own process with one torch thread, evaluates the
deterministic policy at fixed step checkpoints (evaluation time is excluded from the training time), and
writes a small JSON record under ``benchmarks/results/runs/`` (runs already recorded are skipped, so an
interrupted benchmark resumes; each run is claimed as it starts, so the same command in a second process runs
the others alongside). The tables go to stdout and ``benchmarks/results/``: returns at each checkpoint
(mean +- std. error over seeds), wall seconds per environment step, how SACSVG's training time splits between
its phases, and the invariant trainer's cost per model update against the MLE trainer's. Every algorithm is
the CPU-sized configuration :data:`benchmarks.agents.SMALL`.
"""

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/compare_algorithms.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.agents import make_agent, run_one
from benchmarks.claims import claim, release
from benchmarks.machine import machine_stamp, record_sets_note
from benchmarks.records import is_recorded, load_records, save_record
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.summary import format_mean_sem, welch_difference

RESULTS = Path(__file__).resolve().parent / "results"

#: Row label -> the agent (:data:`benchmarks.agents.AGENTS`) it trains: the CPU-sized configuration of each algorithm.
ALGORITHMS: dict[str, str] = {
    "SAC": "SAC-small",
    "SACSVG-H0": "SACSVG-H0-small",
    "SACSVG-H3": "SACSVG-H3-small",
    "InvariantSACSVG-H3": "InvariantSACSVG-H3-small",
    "SACSVG-H3-causal": "SACSVG-H3-causal-small",
}


def make_model(algorithm: str, env_id: str, seed: int, device: str = "cpu", **extra: Any):
    """The model of the row ``algorithm``; ``extra`` arguments (e.g. ``compile_model=True``) go to its constructor."""
    return make_agent(ALGORITHMS[algorithm], env_id, seed, device=device, **extra)


def run_path(algorithm: str, env_id: str, seed: int, runs_dir: Path = RESULTS / "runs") -> Path:
    """Where the record of one run goes."""
    return runs_dir / f"{algorithm}__{env_id}__{seed}.json"


def run_and_save(job: tuple) -> str:
    """Claim, train and record one run (skipped when another process holds it: the same command twice splits the runs)."""
    algorithm, env_id, seed, checkpoints, eval_episodes, runs_dir = job
    path = run_path(algorithm, env_id, seed, runs_dir)
    if not claim(path):
        return f"{algorithm} {env_id} seed {seed}: recorded or running in another process, skipped"
    try:
        record = run_one(algorithm, env_id, seed, checkpoints, eval_episodes, agent=ALGORITHMS[algorithm])
        save_record(path, {**record, "machine": machine_stamp()})
    finally:
        release(path)
    returns = [round(r) for r in record["returns"]]
    return f"{algorithm} {env_id} seed {seed}: returns {returns}, {record['seconds_per_step'] * 1000:.2f} ms/step"


def tables(records: list[dict[str, Any]], algorithms: list[str], envs: list[str]) -> str:
    """The markdown tables, from whatever runs are recorded (first, which record sets they come from)."""
    lines = record_sets_note([r for r in records if r["algorithm"] in algorithms and r["env"] in envs])
    for env_id in envs:
        runs = {a: [r for r in records if r["algorithm"] == a and r["env"] == env_id] for a in algorithms}
        checkpoints = next((r["checkpoints"] for rs in runs.values() for r in rs), [])
        lines += [f"#### {env_id}: evaluation return (mean ± std. error over seeds)", ""]
        lines.append(
            "| algorithm | seeds | "
            + " | ".join(f"{c // 1000}k" for c in checkpoints)
            + " | ms / env step | training minutes |"
        )
        lines.append("|---" * (len(checkpoints) + 4) + "|")
        for algorithm, rs in runs.items():
            if not rs:
                continue
            cells = [format_mean_sem([r["returns"][i] for r in rs], lone_value=True) for i in range(len(checkpoints))]
            step_ms = format_mean_sem([1000 * r["seconds_per_step"] for r in rs], lone_value=True)
            minutes = format_mean_sem([r["train_seconds"] / 60 for r in rs], lone_value=True)
            lines.append(f"| {algorithm} | {len(rs)} | " + " | ".join(cells) + f" | {step_ms} | {minutes} |")
        lines.append("")
        lines += difference_lines(runs, "InvariantSACSVG-H3", "SACSVG-H3")
        phase_rows = [(a, rs) for a, rs in runs.items() if rs and "phase_seconds" in rs[0]]
        if phase_rows:
            phases = ["model", "critic", "actor", "temperature", "reward_termination", "target"]
            lines += [f"#### {env_id}: where the training time goes (share of wall time, mean over seeds)", ""]
            lines.append("| algorithm | " + " | ".join(phases) + " | env + rest | ms per model update |")
            lines.append("|---" * (len(phases) + 3) + "|")
            for algorithm, rs in phase_rows:
                shares = []
                for phase in phases:
                    shares.append(np.mean([r["phase_seconds"].get(phase, 0.0) / r["train_seconds"] for r in rs]))
                rest = 1.0 - sum(shares)
                per_update = [
                    1000 * r["phase_seconds"].get("model", 0.0) / r["model_updates"] for r in rs if r.get("model_updates")
                ]
                update_cell = f"{np.mean(per_update):.2f}" if per_update else "-"
                lines.append(
                    f"| {algorithm} | "
                    + " | ".join(f"{100 * s:.0f}%" for s in shares)
                    + f" | {100 * rest:.0f}% | {update_cell} |"
                )
            lines.append("")
        lines += ratio_lines(runs)
    return "\n".join(lines)


def write_tables(algorithms: list[str], envs: list[str], seeds: list[int], runs_dir: Path, output: Path) -> str:
    """Write (atomically) and return the tables of the recorded runs of these algorithms, envs and seeds."""
    records = [r for r in load_records(runs_dir) if r["seed"] in seeds]  # tables() picks the algorithms and envs
    text = tables(records, algorithms, envs)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(output, text + "\n")
    return text


def difference_lines(runs: dict[str, list[dict[str, Any]]], algorithm: str, baseline: str) -> list[str]:
    """``algorithm`` minus ``baseline`` in final return, with a 95% Welch confidence interval (seeds are independent runs)."""
    a = [r["returns"][-1] for r in runs.get(algorithm, [])]
    b = [r["returns"][-1] for r in runs.get(baseline, [])]
    if len(a) < 2 or len(b) < 2:
        return []
    diff, low, high = welch_difference(a, b)
    return [
        f"- {algorithm} - {baseline}, final return: {diff:+.1f} (95% CI {low:+.1f} to {high:+.1f}, Welch, {len(a)} vs "
        f"{len(b)} seeds).",
        "",
    ]


def ratio_lines(runs: dict[str, list[dict[str, Any]]]) -> list[str]:
    """The two ratios the issues set targets for."""

    def mean_of(algorithm: str, fn) -> float | None:
        values = [fn(r) for r in runs.get(algorithm, []) if fn(r) is not None]
        return float(np.mean(values)) if values else None

    lines = []
    sac, h0 = mean_of("SAC", lambda r: r["seconds_per_step"]), mean_of("SACSVG-H0", lambda r: r["seconds_per_step"])
    if sac and h0:
        lines.append(f"- SACSVG with horizon 0 takes {h0 / sac:.2f}x SAC's time per environment step (target: at most 1.15x).")

    def per_update(r):
        return r["phase_seconds"].get("model", 0.0) / r["model_updates"] if r.get("model_updates") else None

    mle, inv = mean_of("SACSVG-H3", per_update), mean_of("InvariantSACSVG-H3", per_update)
    if mle and inv:
        lines.append(
            f"- The invariant trainer costs {inv / mle:.2f}x the MLE trainer per model update (target: at most 2.2x)."
        )
    return lines + [""] if lines else []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v4", "InvertedPendulum-v4"])
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--checkpoints", nargs="+", type=int, default=[5000, 10000, 15000, 20000])
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel, one core each")
    parser.add_argument("--tables-only", action="store_true", help="only rebuild the tables from recorded runs")
    parser.add_argument("--output", type=Path, default=RESULTS / "compare_algorithms.md")
    parser.add_argument(
        "--runs-dir",
        type=Path,
        default=RESULTS / "runs",
        help="where the per-run JSON records go (small; commit them so that a later session resumes)",
    )
    args = parser.parse_args()

    jobs = [
        (algorithm, env_id, seed, args.checkpoints, args.eval_episodes, args.runs_dir)
        for env_id in args.envs
        for seed in args.seeds
        for algorithm in args.algorithms
        if not is_recorded(run_path(algorithm, env_id, seed, args.runs_dir))
    ]
    if jobs and not args.tables_only:
        print(f"{len(jobs)} runs to do, {args.jobs} at a time")
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for line in pool.map(run_and_save, jobs):
                print(line, flush=True)
    print(write_tables(args.algorithms, args.envs, args.seeds, args.runs_dir, args.output))


if __name__ == "__main__":
    main()
