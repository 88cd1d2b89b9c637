"""
Where ``train()`` spends its time: ``torch.profiler`` on SACSVG-H3 and InvariantSACSVG-H3 in the CPU-sized
configuration of ``compare_algorithms.py`` (value expansion on in every profiled step), and on one
reference-size model update of each trainer.

    OMP_NUM_THREADS=1 python -m benchmarks.profile_train --steps 200 --output benchmarks/results/profile.md

Prints, per case, the top operators by self CPU time as markdown tables (the ``before``/``after`` tables of
``research/speed.md``), and writes them to ``--output``.
"""

import argparse
import sys
from pathlib import Path

if not __package__:  # run by its path (python benchmarks/profile_train.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import torch as th
from torch.profiler import ProfilerActivity, profile

from benchmarks.compare_algorithms import make_model
from benchmarks.step_timing import UPDATE_SIZES, fixed_windows_trainer
from sb3_invariant_mbrl.files import write_atomically

RESULTS = Path(__file__).resolve().parent / "results"


def top_operators(prof: profile, rows: int) -> str:
    """The ``rows`` operators with the most self CPU time, as a markdown table."""
    events = sorted(prof.key_averages(), key=lambda event: -event.self_cpu_time_total)
    total = sum(event.self_cpu_time_total for event in events)
    lines = ["| operator | self CPU % | self CPU | calls |", "|---|---|---|---|"]
    lines += [
        f"| `{e.key}` | {100 * e.self_cpu_time_total / total:.2f}% | {e.self_cpu_time_total / 1000:.1f} ms | {e.count} |"
        for e in events[:rows]
    ]
    return "\n".join([*lines, "", f"(self CPU time total: {total / 1e6:.3f} s)"])


def profile_training(algorithm: str, env_id: str, steps: int, rows: int) -> str:
    """The top ``rows`` operators of ``steps`` training env steps, value expansion on in each."""
    model = make_model(algorithm, env_id, seed=0)
    model.learn(model.learning_starts)  # random warm-up
    model.value_expansion_starts = model.learning_starts  # every profiled step uses value expansion
    model.learn(20, reset_num_timesteps=False)  # first calls (allocations, lazy init) out of the profile
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        model.learn(steps, reset_num_timesteps=False)
    return top_operators(prof, rows)


def profile_update(trainer_name: str, env_id: str, updates: int, rows: int) -> str:
    """The top ``rows`` operators of ``updates`` reference-size updates of one trainer on fixed windows."""
    import gymnasium as gym

    env = gym.make(env_id)
    sizes = UPDATE_SIZES["reference"]
    trainer, sample = fixed_windows_trainer(trainer_name, env.observation_space.shape[0], env.action_space.shape[0], sizes)
    trainer.update(sample)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(updates):
            trainer.update(sample)
    return top_operators(prof, rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v4")
    parser.add_argument("--steps", type=int, default=200, help="training env steps profiled per algorithm")
    parser.add_argument("--updates", type=int, default=3, help="reference-size model updates profiled per trainer")
    parser.add_argument("--rows", type=int, default=12)
    parser.add_argument("--output", type=Path, default=RESULTS / "profile.md")
    args = parser.parse_args()
    if not args.output.parent.is_dir():
        parser.error(f"the output folder {args.output.parent} does not exist")
    th.set_num_threads(1)
    sections = []
    for algorithm in ("SACSVG-H3", "InvariantSACSVG-H3"):
        sections.append(
            (
                f"{algorithm}, CPU-sized, {args.steps} env steps of train()",
                profile_training(algorithm, args.env, args.steps, args.rows),
            )
        )
        print(sections[-1][0], sections[-1][1], sep="\n", flush=True)
    for trainer in ("mle", "invariant"):
        sections.append(
            (
                f"{trainer} trainer, reference size, {args.updates} updates",
                profile_update(trainer, args.env, args.updates, args.rows),
            )
        )
        print(sections[-1][0], sections[-1][1], sep="\n", flush=True)
    text = "\n\n".join(f"##### {title}\n\n{table}" for title, table in sections)
    write_atomically(args.output, text + "\n")


if __name__ == "__main__":
    main()
