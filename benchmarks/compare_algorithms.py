"""
SACSVG, InvariantSACSVG and SB3's SAC on the same envs, seeds and checkpoints, on a CPU.

    python benchmarks/compare_algorithms.py --jobs 2

Every (algorithm, env, seed) run trains in its own process with one torch thread, evaluates the
deterministic policy at fixed step checkpoints (evaluation time is excluded from the training time), and
writes a small JSON record under ``benchmarks/results/runs/`` (committed; runs already recorded are
skipped, so an interrupted benchmark resumes; each run is claimed as it starts, so the same command in a
second process runs the others alongside). The tables go to stdout and ``benchmarks/results/``:
returns at each checkpoint (mean +- std. error over seeds), wall seconds per environment step, how
SACSVG's training time splits between its phases, and the invariant trainer's cost per model update
against the MLE trainer's.
"""

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from claims import claim, release

RESULTS = Path(__file__).parent / "results"

#: One CPU-sized configuration shared by every algorithm (SB3-SAC-style learning rate, smaller networks);
#: the model-based runs add the package's ``preset="cpu"`` (the same networks and batch, a GRU model of width
#: 64, one model update per gradient step, and the invariant trainer's critic at 64 -> 32), so this benchmark,
#: ``presets.py`` and the docs' "CPU preset" are one configuration. Before issue 11's curves, InvariantSACSVG
#: here kept the paper's 512 -> 128 critic (``compare_algorithms.md``'s 20k-step records were made that way).
COMMON = dict(
    learning_rate=3e-4, batch_size=256, learning_starts=1000, buffer_size=100_000, policy_kwargs=dict(net_arch=[128, 128])
)
MODEL_BASED = dict(preset="cpu")
ALGORITHMS: dict[str, dict[str, Any]] = {
    "SAC": {},
    "SACSVG-H0": dict(horizon=0),
    "SACSVG-H3": dict(horizon=3, **MODEL_BASED),
    "InvariantSACSVG-H3": dict(horizon=3, **MODEL_BASED),
}


def make_model(algorithm: str, env_id: str, seed: int, device: str = "cpu", **extra: Any):
    """The benchmark's model of ``algorithm``; ``extra`` arguments (e.g. ``compile_model=True``) go to the model-based ones."""
    from stable_baselines3 import SAC

    from sb3_invariant_mbrl import SACSVG, InvariantSACSVG

    kwargs = dict(COMMON, **ALGORITHMS[algorithm])
    if algorithm == "SAC":
        return SAC("MlpPolicy", env_id, seed=seed, device=device, **kwargs)
    if algorithm.startswith("SACSVG-H0"):
        return SACSVG(env_id, ent_coef="auto", seed=seed, device=device, **kwargs)
    cls = InvariantSACSVG if algorithm.startswith("Invariant") else SACSVG
    return cls(env_id, ent_coef="auto", seed=seed, device=device, **kwargs, **extra)


def run_one(algorithm: str, env_id: str, seed: int, checkpoints: list[int], eval_episodes: int, make=None) -> dict[str, Any]:
    """
    Train one run, evaluating at each checkpoint; returns the JSON record. ``make`` builds the model (default:
    ``make_model``).
    """
    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.evaluation import evaluate_policy

    th.set_num_threads(1)
    model = (make or make_model)(algorithm, env_id, seed)
    eval_env = gym.make(env_id)
    eval_env.reset(seed=10_000 + seed)
    returns, train_seconds, done = [], 0.0, 0
    for checkpoint in checkpoints:
        start = time.perf_counter()
        model.learn(checkpoint - done, reset_num_timesteps=done == 0)
        train_seconds += time.perf_counter() - start
        done = checkpoint
        mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=eval_episodes, deterministic=True)
        returns.append(float(mean_return))
    record: dict[str, Any] = dict(
        algorithm=algorithm,
        env=env_id,
        seed=seed,
        checkpoints=checkpoints,
        returns=returns,
        train_seconds=train_seconds,
        seconds_per_step=train_seconds / checkpoints[-1],
    )
    timer = getattr(model, "phase_timer", None)
    if timer is not None:
        record["phase_seconds"] = dict(timer.seconds)
        record["model_updates"] = (
            int(model._n_updates * getattr(model, "model_gradient_steps", 0)) if model.model_trainer else 0
        )
    return record


def run_path(algorithm: str, env_id: str, seed: int, runs_dir: Path = RESULTS / "runs") -> Path:
    return runs_dir / f"{algorithm}__{env_id}__{seed}.json"


def run_and_save(job: tuple) -> str:
    """Claim, train and record one run (skipped when another process holds it: the same command twice splits the runs)."""
    algorithm, env_id, seed, checkpoints, eval_episodes, runs_dir = job
    path = run_path(algorithm, env_id, seed, runs_dir)
    if not claim(path):
        return f"{algorithm} {env_id} seed {seed}: recorded or running in another process, skipped"
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        record = run_one(algorithm, env_id, seed, checkpoints, eval_episodes)
        path.write_text(json.dumps(record, indent=1))
    finally:
        release(path)
    returns = [round(r) for r in record["returns"]]
    return f"{algorithm} {env_id} seed {seed}: returns {returns}, {record['seconds_per_step'] * 1000:.2f} ms/step"


def mean_sem(values: list[float]) -> str:
    values_array = np.asarray(values, dtype=float)
    sem = values_array.std(ddof=1) / math.sqrt(len(values_array)) if len(values_array) > 1 else float("nan")
    return f"{values_array.mean():.1f} ± {sem:.1f}"


def tables(records: list[dict[str, Any]], algorithms: list[str], envs: list[str]) -> str:
    """The markdown tables, from whatever runs are recorded."""
    lines = []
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
            cells = [mean_sem([r["returns"][i] for r in rs]) for i in range(len(checkpoints))]
            step_ms = mean_sem([1000 * r["seconds_per_step"] for r in rs])
            minutes = mean_sem([r["train_seconds"] / 60 for r in rs])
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


def welch_difference(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """Mean of ``a`` minus mean of ``b``, and its 95% Welch interval (the runs are independent)."""
    from scipy import stats

    a_array, b_array = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    va, vb = a_array.var(ddof=1) / len(a_array), b_array.var(ddof=1) / len(b_array)
    dof = (
        (va + vb) ** 2 / (va**2 / (len(a_array) - 1) + vb**2 / (len(b_array) - 1))
        if va + vb > 0
        else len(a_array) + len(b_array) - 2
    )
    half = stats.t.ppf(0.975, dof) * math.sqrt(va + vb)
    diff = float(a_array.mean() - b_array.mean())
    return diff, diff - half, diff + half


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
        if not run_path(algorithm, env_id, seed, args.runs_dir).exists()
    ]
    if jobs and not args.tables_only:
        print(f"{len(jobs)} runs to do, {args.jobs} at a time")
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for line in pool.map(run_and_save, jobs):
                print(line, flush=True)
    records = [json.loads(p.read_text()) for p in sorted(args.runs_dir.glob("*.json"))]
    records = [r for r in records if r["algorithm"] in args.algorithms and r["env"] in args.envs and r["seed"] in args.seeds]
    text = tables(records, args.algorithms, args.envs)
    print(text)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text + "\n")


if __name__ == "__main__":
    main()
