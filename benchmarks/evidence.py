"""
Issue 39: learning evidence that can decide. Ten seeds per cell, 10 evaluation episodes at every checkpoint, two
metrics per run, rliable's statistics, stamped records, and runs that resume after a kill.

    OMP_NUM_THREADS=1 python -m benchmarks.evidence run [--commit]   # every run not yet recorded (two processes split them)
    OMP_NUM_THREADS=1 python -m benchmarks.evidence run --agents SACSVG-H3-causal SACSVG-H3-factored \
        --envs HalfCheetah-v4 Hopper-v4 --commit                     # issue 40's cells, after issue 39's
    python -m benchmarks.evidence report                            # only rebuild the table and the figures

``run`` first measures each env's random-policy return (the normalisation's zero; seconds), then trains, seed by
seed so that a partial run covers every cell evenly, each :data:`AGENTS` label on each of :data:`ENVS` for 50k steps,
evaluating the deterministic policy on its own evaluation env (seed ``10000 + seed``) for 10 episodes every 5k
steps (:func:`benchmarks.agents.run_one`). Each run checkpoints at every evaluation point, so a killed run resumes
where it was (``--checkpoint-dir``, or ``SB3IM_CHECKPOINT_DIR``; ``runs/checkpoints`` by default); ``--commit``
commits each record as it lands, then deletes its checkpoint.

Records go to ``benchmarks/results/evidence/runs/`` and ``.../random/`` (committed); the report, built by
:mod:`benchmarks.evidence_report` from the records of one library set only, to ``benchmarks/results/evidence.md``.
The decision rules (``benchmarks/evidence_plan.py``) were written down before the first run.
"""

import argparse
import sys
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/evidence.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from benchmarks.agents import EVAL_SEED_OFFSET, run_one
from benchmarks.evidence_plan import (
    AGENTS,
    ALL_AGENTS,
    CHECKPOINTS,
    ENVS,
    EVAL_EPISODES,
    RANDOM_EPISODES,
    SEEDS,
    random_path,
    run_path,
)
from benchmarks.evidence_report import write_report
from benchmarks.jobs import Job, run_jobs


def evidence_record(label: str, env_id: str, seed: int, checkpoint: Any = None) -> dict[str, Any]:
    """One learning run of the evidence (:func:`benchmarks.agents.run_one` under this module's protocol)."""
    return run_one(label, env_id, seed, CHECKPOINTS, EVAL_EPISODES, agent=ALL_AGENTS[label], checkpoint=checkpoint)


def random_record(env_id: str, episodes: int = RANDOM_EPISODES) -> dict[str, Any]:
    """The uniform random policy's episode returns on ``env_id`` (the env and its action space seeded)."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.action_space.seed(EVAL_SEED_OFFSET)
    returns = []
    for episode in range(episodes):
        env.reset(seed=EVAL_SEED_OFFSET + episode)
        total, finished = 0.0, False
        while not finished:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            finished = terminated or truncated
        returns.append(total)
    return dict(env=env_id, episodes=episodes, episode_returns=returns, mean_return=sum(returns) / len(returns))


def planned_jobs(labels: list[str], envs: list[str], seeds: list[int]) -> list[Job]:
    """The random-policy records first, then every learning run, seed by seed."""
    jobs: list[Job] = [(random_path(env_id), (random_record, env_id)) for env_id in envs]
    jobs += [
        (run_path(label, env_id, seed), (evidence_record, label, env_id, seed))
        for seed in seeds
        for env_id in envs
        for label in labels
    ]
    return jobs


def progress_line(labels: list[str], envs: list[str], seeds: list[int]) -> str:
    """How many of the planned runs are recorded, per env (what ``run`` prints after each run; the report is apart)."""
    from benchmarks.records import is_recorded

    counts = [
        f"{env_id} {sum(is_recorded(run_path(label, env_id, seed)) for label in labels for seed in seeds)}"
        f"/{len(labels) * len(seeds)}"
        for env_id in envs
    ]
    return "recorded: " + ", ".join(counts)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("stage", choices=["run", "report"])
    parser.add_argument(
        "--agents", nargs="+", default=list(AGENTS), choices=list(ALL_AGENTS), metavar="LABEL", help="default: issue 39's"
    )
    parser.add_argument("--envs", nargs="+", default=ENVS, choices=ENVS, metavar="ENV")
    parser.add_argument("--seeds", nargs="+", type=int, default=SEEDS)
    parser.add_argument("--commit", action="store_true", help="git commit each record as it lands")
    parser.add_argument("--checkpoint-dir", type=Path, default=None, help="where the runs' checkpoints go")
    args = parser.parse_args(argv)
    if args.stage == "report":
        print(write_report())
        return
    if args.checkpoint_dir is not None:
        try:
            args.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            parser.error(f"--checkpoint-dir {args.checkpoint_dir}: {error.strerror}; give a folder you can write to")
    run_jobs(
        planned_jobs(args.agents, args.envs, args.seeds),
        "evidence",
        lambda: progress_line(args.agents, args.envs, args.seeds),
        commit=args.commit,
        checkpoints=args.checkpoint_dir,
    )


if __name__ == "__main__":
    main()
