"""
The CPU preset against SB3's SAC with its defaults, and what the paper preset costs on a CPU.

    OMP_NUM_THREADS=1 python -m benchmarks.presets_vs_sac timing    # per-step cost of every algorithm, one run
    OMP_NUM_THREADS=1 python -m benchmarks.presets_vs_sac headline  # both presets on Humanoid-v4, a few steps each
    OMP_NUM_THREADS=1 python -m benchmarks.presets_vs_sac warning   # the headline call's cost warning, as printed
    OMP_NUM_THREADS=1 python -m benchmarks.presets_vs_sac learning  # 30k steps x 3 seeds, evaluation returns
    python -m benchmarks.presets_vs_sac tables                      # only rebuild the tables

(``python benchmarks/presets.py ...``, the old path, runs the same.)

Algorithms: ``SAC`` is ``stable_baselines3.SAC("MlpPolicy", env)`` with every default; ``SACSVG-cpu`` and
``InvariantSACSVG-cpu`` are ``SACSVG(env, preset="cpu")`` and ``InvariantSACSVG(env, preset="cpu")``;
``-paper`` the same with the paper preset. Everything runs on one thread, one process at a time.

- ``timing``: each algorithm in turn, in interleaved repeats; after its random warm-up steps and 20 untimed
  training steps, ``--steps`` training steps are timed. The model-based runs start value expansion with
  training (``value_expansion_starts=learning_starts``) so that the timed steps are the steady state.
- ``headline``: ``learning_starts`` and ``value_expansion_starts`` reduced to 100 so that the paper preset
  reaches its training steps quickly; 2 untimed training steps, then ``--headline-steps`` timed ones.
- ``warning``: ``InvariantSACSVG(env).learn()`` with every default, stopped right after its cost estimate.
- ``learning``: runs to the last checkpoint, the deterministic policy evaluated at each checkpoint.

Each measurement writes one small JSON record under ``benchmarks/results/presets/runs/<part>/``
(committed, so that a later session resumes); recorded ones are skipped, so an interrupted benchmark resumes with the
same command. The records and tables keep the folder and file names ``presets`` of the benchmark's old name.
The tables, from whatever is recorded, go to ``benchmarks/results/presets.md`` after every record.
Each run is claimed just before it starts, so the same command in a second process runs the other runs
alongside (on two cores, two learning processes finish the list in about half the time).
"""

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/presets_vs_sac.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.agents import make_agent, run_one
from benchmarks.jobs import Job, run_jobs
from benchmarks.machine import record_sets_note
from benchmarks.records import load_records
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.summary import format_mean_sem

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "presets" / "runs"
#: Row labels, which are the agents' names (:data:`benchmarks.agents.AGENTS`).
ALGORITHMS = ["SAC", "SACSVG-cpu", "InvariantSACSVG-cpu", "SACSVG-paper", "InvariantSACSVG-paper"]
COMPARED = ALGORITHMS[:3]
ENVS = ["HalfCheetah-v4", "Humanoid-v4"]
#: The per-step cost target of the CPU preset, as a multiple of SB3 SAC's.
COST_TARGET = 3.0


def timed_steps(model, warmup_steps: int, steps: int) -> float:
    """Seconds per environment step over ``steps`` training steps, after the random steps and ``warmup_steps``."""
    model.learn(model.learning_starts + warmup_steps)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return (time.perf_counter() - start) / steps


def timing_record(algorithm: str, env_id: str, repeat: int, steps: int) -> dict[str, Any]:
    model = make_agent(algorithm, env_id, seed=repeat)
    if algorithm != "SAC":
        model.value_expansion_starts = model.learning_starts
    seconds = timed_steps(model, warmup_steps=20, steps=steps)
    return dict(algorithm=algorithm, env=env_id, repeat=repeat, steps=steps, seconds_per_step=seconds)


def headline_record(algorithm: str, env_id: str, steps: int) -> dict[str, Any]:
    model = make_agent(algorithm, env_id, seed=0, learning_starts=100, value_expansion_starts=100)
    seconds = timed_steps(model, warmup_steps=2, steps=steps)
    return dict(algorithm=algorithm, env=env_id, steps=steps, learning_starts=100, seconds_per_step=seconds)


def warning_record(env_id: str) -> dict[str, Any]:
    """The headline call with every default, learn() stopped right after the cost estimate: its warning."""
    import warnings

    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_invariant_mbrl import InvariantSACSVG
    from sb3_invariant_mbrl.algorithms.cost_estimate import RunCostEstimator, RunCostWarning

    estimator = RunCostEstimator()  # the defaults learn() uses: how many training steps the estimate takes

    class StopAfterEstimate(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps <= self.model.learning_starts + estimator.skip_steps + estimator.measure_steps

    model = InvariantSACSVG(env_id, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(callback=StopAfterEstimate())
    messages = [str(w.message) for w in caught if issubclass(w.category, RunCostWarning)]
    print("\n".join(messages) or "no RunCostWarning", flush=True)
    return dict(env=env_id, steps=model.num_timesteps, messages=messages)


def learning_record(algorithm: str, env_id: str, seed: int, checkpoints: list[int], eval_episodes: int) -> dict[str, Any]:
    return run_one(algorithm, env_id, seed, checkpoints, eval_episodes)


def load_note(records: list[dict[str, Any]]) -> list[str]:
    """How busy the shared machine was when the records were written (1-minute load average, 2 cores)."""
    loads = [r["load_average_1min"] for r in records if "load_average_1min" in r]
    return (
        [f"- 1-minute load average when the records were written: {min(loads):.2f} to {max(loads):.2f}.", ""] if loads else []
    )


def load(part: str) -> list[dict[str, Any]]:
    return load_records(RUNS / part)


# ------------------------------------------------------------------ tables


def timing_lines(records: list[dict[str, Any]], envs: list[str]) -> list[str]:
    """Per env: ms per step, best of the repeats (contention on a shared machine only adds time) and mean."""
    lines = []
    for env_id in envs:
        per_algorithm = {
            a: [r["seconds_per_step"] for r in records if r["algorithm"] == a and r["env"] == env_id] for a in COMPARED
        }
        if not per_algorithm["SAC"]:
            continue
        steps = next(r["steps"] for r in records if r["env"] == env_id)
        sac_best, sac_mean = min(per_algorithm["SAC"]), float(np.mean(per_algorithm["SAC"]))
        lines += [
            f"#### {env_id}: time per environment step ({steps} timed training steps per repeat, one thread)",
            "",
            "| algorithm | repeats | ms / env step, best | x SAC, best | ms / env step, mean ± std | x SAC, mean | target "
            "(<= 3x, best) |",
            "|---|---|---|---|---|---|---|",
        ]
        for algorithm, values in per_algorithm.items():
            if not values:
                continue
            ratio = min(values) / sac_best
            target = "-" if algorithm == "SAC" else ("met" if ratio <= COST_TARGET else "missed")
            lines.append(
                f"| {algorithm} | {len(values)} | {1000 * min(values):.1f} | {ratio:.2f}x | "
                f"{1000 * np.mean(values):.1f} ± {1000 * np.std(values):.1f} | {np.mean(values) / sac_mean:.2f}x | {target} |"
            )
        lines.append("")
    return lines


def headline_lines(records: list[dict[str, Any]], total: int = 200_000) -> list[str]:
    if not records:
        return []
    lines = [
        f"#### The headline call on {records[0]['env']}: time per training step (learning_starts=100, "
        f"{records[0]['steps']} timed steps, one thread)",
        "",
        f"| call | ms / env step | {total // 1000}k steps at that rate |",
        "|---|---|---|",
    ]
    for r in sorted(records, key=lambda r: ALGORITHMS.index(r["algorithm"])):
        name, preset = r["algorithm"].split("-")
        call = f'{name}("{r["env"]}")' if preset == "paper" else f'{name}("{r["env"]}", preset="cpu")'
        lines.append(f"| `{call}` | {1000 * r['seconds_per_step']:.0f} | {r['seconds_per_step'] * total / 3600:.1f} h |")
    return [*lines, ""]


def seed_count(runs: list[dict[str, Any]]) -> str:
    return f"{len(runs)} seed" + ("s" if len(runs) != 1 else "")


def return_table(
    runs: dict[str, list[dict[str, Any]]], checkpoints: list[int], labels: dict[str, str] | None = None
) -> list[str]:
    """
    A markdown table: per algorithm with records, the seeds done, the evaluation return at each checkpoint
    and the time per env step (mean ± std. error over the seeds). ``labels`` renames rows.
    """
    lines = ["| algorithm | seeds done | " + " | ".join(f"{c // 1000}k" for c in checkpoints) + " | ms / env step |"]
    lines.append("|---" * (len(checkpoints) + 3) + "|")
    for algorithm, rs in runs.items():
        if rs:
            cells = [format_mean_sem([r["returns"][i] for r in rs], lone_value=True) for i in range(len(checkpoints))]
            done = ", ".join(str(r["seed"]) for r in sorted(rs, key=lambda r: r["seed"]))
            name = (labels or {}).get(algorithm, algorithm)
            step_ms = format_mean_sem([1000 * r["seconds_per_step"] for r in rs], lone_value=True)
            lines.append(f"| {name} | {done} | " + " | ".join(cells) + f" | {step_ms} |")
    return lines


def warning_lines(records: list[dict[str, Any]]) -> list[str]:
    lines = []
    for r in records:
        lines += [f'#### What `InvariantSACSVG("{r["env"]}").learn()` says on this CPU (stopped after {r["steps"]} steps)', ""]
        lines += [f"    {message}" for message in r["messages"]] or ["    (no RunCostWarning)"]
        lines.append("")
    return lines


def learning_lines(records: list[dict[str, Any]], envs: list[str], seeds: list[int]) -> list[str]:
    lines = []
    for env_id in envs:
        runs = {a: [r for r in records if r["algorithm"] == a and r["env"] == env_id] for a in COMPARED}
        checkpoints = next((r["checkpoints"] for rs in runs.values() for r in rs), None)
        if checkpoints is None:
            lines += [f"- {env_id}: no learning run done yet (all {len(COMPARED) * len(seeds)} to do).", ""]
            continue
        lines += [
            f"#### {env_id}: evaluation return (mean ± std. error over the seeds done)",
            "",
            *return_table(runs, checkpoints),
            "",
        ]
        for algorithm in COMPARED[1:]:
            if runs[algorithm] and runs["SAC"]:
                ours, sac = (float(np.mean([r["returns"][-1] for r in runs[a]])) for a in (algorithm, "SAC"))
                verdict = "at least" if ours >= sac else "below"
                complete = min(len(runs[algorithm]), len(runs["SAC"])) >= len(seeds)
                target = (
                    ("target met" if ours >= sac else "target missed")
                    if complete
                    else f"not decided: the target asks for {len(seeds)} seeds each"
                )
                lines.append(
                    f"- {algorithm}: mean return {ours:.0f} at {checkpoints[-1] // 1000}k ({seed_count(runs[algorithm])}), "
                    f"{verdict} "
                    f"SAC's {sac:.0f} ({seed_count(runs['SAC'])}); {target}."
                )
        missing = [f"{a} seed {s}" for a in COMPARED for s in seeds if not any(r["seed"] == s for r in runs[a])]
        lines += [
            f"- Not run yet on {env_id}: {', '.join(missing)}."
            if missing
            else f"- All {len(COMPARED) * len(seeds)} runs done on {env_id}.",
            "",
        ]
    return lines


def write_tables(envs: list[str], seeds: list[int], output: Path) -> str:
    parts = {part: load(part) for part in ("timing", "headline", "warning", "learning")}
    text = "\n".join(
        [
            *timing_lines(parts["timing"], list(dict.fromkeys([*ENVS, *envs]))),
            *load_note(parts["timing"]),  # every env timed
            *headline_lines(parts["headline"]),
            *load_note(parts["headline"]),
            *warning_lines(parts["warning"]),
            *load_note(parts["warning"]),
            *record_sets_note(parts["learning"]),
            *learning_lines(parts["learning"], envs, seeds),
            *load_note(parts["learning"]),
        ]
    )
    output.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(output, text + "\n")
    return text


# ------------------------------------------------------------------ main


def add_learning_arguments(parser: argparse.ArgumentParser) -> None:
    """The learning runs' seeds, checkpoints and evaluation episodes (30k steps x 3 seeds by default)."""
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--checkpoints", nargs="+", type=int, default=[10_000, 20_000, 30_000])
    parser.add_argument("--eval-episodes", type=int, default=5)


def one_thread() -> None:
    """Every benchmark run uses one thread (the machine is shared)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch as th

    th.set_num_threads(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=["timing", "headline", "warning", "learning", "tables"])
    parser.add_argument("--envs", nargs="+", default=ENVS)
    parser.add_argument("--algorithms", nargs="+", default=COMPARED, choices=ALGORITHMS, help="timing and learning")
    parser.add_argument("--steps", type=int, default=300, help="timed training steps per timing repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--headline-env", default="Humanoid-v4")
    parser.add_argument("--headline-steps", type=int, default=10)
    add_learning_arguments(parser)
    parser.add_argument("--output", type=Path, default=RESULTS / "presets.md")
    args = parser.parse_args()
    one_thread()
    RUNS.mkdir(parents=True, exist_ok=True)  # fail now, not after an hour of training
    jobs: list[Job] = []
    if args.part == "timing":
        for repeat in range(args.repeats):
            for env_id in args.envs:
                for algorithm in args.algorithms:
                    jobs.append(
                        (
                            RUNS / "timing" / f"{algorithm}__{env_id}__r{repeat}.json",
                            (timing_record, algorithm, env_id, repeat, args.steps),
                        )
                    )
    elif args.part == "headline":
        for algorithm in ALGORITHMS[1:]:
            jobs.append(
                (
                    RUNS / "headline" / f"{algorithm}__{args.headline_env}.json",
                    (headline_record, algorithm, args.headline_env, args.headline_steps),
                )
            )
    elif args.part == "warning":
        jobs.append(
            (RUNS / "warning" / f"InvariantSACSVG-paper__{args.headline_env}.json", (warning_record, args.headline_env))
        )
    elif args.part == "learning":
        for env_id in args.envs:
            for seed in args.seeds:
                for algorithm in args.algorithms:
                    jobs.append(
                        (
                            RUNS / "learning" / f"{algorithm}__{env_id}__{seed}.json",
                            (learning_record, algorithm, env_id, seed, args.checkpoints, args.eval_episodes),
                        )
                    )
    run_jobs(jobs, args.part, lambda: write_tables(args.envs, args.seeds, args.output))


if __name__ == "__main__":
    main()
