"""
Wall seconds per environment step of SAC, SACSVG (horizon 0 and 3) and InvariantSACSVG, measured alone.

    python benchmarks/timing.py --env HalfCheetah-v4 --steps 3000 --repeats 3

The learning-curve benchmark (``compare_algorithms.py``) runs two trainings at a time, so its timings share
the machine; this one times each algorithm in turn on one thread, in interleaved repeats, after the random
warm-up steps (only steps that train are timed). It uses the same CPU-sized configuration as
``compare_algorithms.py``. It also times one ``update()`` of the MLE and the invariant trainer alone, at the
CPU-sized and at the reference's model size. Writes ``benchmarks/results/timing.md``.
"""

import argparse
import time
from pathlib import Path

import numpy as np
import torch as th

from compare_algorithms import ALGORITHMS, MODEL_BASED, make_model

from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.trainers import make_trainer

#: Trainer sizes whose update cost is compared directly: the benchmark's CPU-sized model and the reference's.
UPDATE_SIZES = {
    "CPU-sized (width 64, 1 GRU layer, batch 256)": dict(dynamics_kwargs=MODEL_BASED["dynamics_kwargs"], batch_size=256),
    "reference (width 512, 2 GRU layers, batch 512)": dict(dynamics_kwargs={}, batch_size=512),
}

RESULTS = Path(__file__).parent / "results"


def seconds_per_step(algorithm: str, env_id: str, steps: int, seed: int) -> tuple[float, float | None]:
    """Seconds per training env step, and seconds per model update (None without a world model)."""
    model = make_model(algorithm, env_id, seed)
    model.learn(model.learning_starts)  # random warm-up, not timed
    timer = getattr(model, "phase_timer", None)
    if timer is not None:
        timer.reset()
    updates_before = model._n_updates
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    per_step = (time.perf_counter() - start) / steps
    trainer = getattr(model, "model_trainer", None)
    if trainer is None:
        return per_step, None
    model_updates = (model._n_updates - updates_before) * model.model_gradient_steps
    return per_step, timer.seconds["model"] / model_updates


def seconds_per_update(trainer_name: str, obs_dim: int, action_dim: int, sizes: dict, updates: int, horizon: int = 3) -> float:
    """Seconds per ``update()`` of a trainer on fixed windows (the cost does not depend on the data)."""
    th.manual_seed(0)
    trainer = make_trainer(trainer_name, **sizes)
    trainer.setup(obs_dim, action_dim)
    batch = sizes["batch_size"]
    windows = TransitionWindows(th.randn(horizon + 1, batch, obs_dim), th.rand(horizon, batch, action_dim) * 2 - 1, th.zeros(horizon, batch), th.zeros(horizon, batch))
    for _ in range(3):
        trainer.update(lambda n: windows)
    start = time.perf_counter()
    for _ in range(updates):
        trainer.update(lambda n: windows)
    return (time.perf_counter() - start) / updates


def update_cost_lines(env_id: str, updates: int, repeats: int) -> list[str]:
    """Invariant vs MLE trainer, per model update, measured alone for each size in UPDATE_SIZES."""
    import gymnasium as gym

    env = gym.make(env_id)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    lines = [
        "",
        f"#### Cost of one model update on {env_id}'s sizes (windows of 3 transitions, best of {repeats} x {updates} updates)",
        "",
        "| model size | MLE ms / update | invariant ms / update | ratio |",
        "|---|---|---|---|",
    ]
    for label, sizes in UPDATE_SIZES.items():
        mle = min(seconds_per_update("mle", obs_dim, action_dim, sizes, updates) for _ in range(repeats))
        invariant = min(seconds_per_update("invariant", obs_dim, action_dim, sizes, updates) for _ in range(repeats))
        lines.append(f"| {label} | {1000 * mle:.1f} | {1000 * invariant:.1f} | {invariant / mle:.2f}x |")
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v4")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--updates", type=int, default=20, help="model updates timed per trainer and size")
    parser.add_argument("--output", type=Path, default=RESULTS / "timing.md")
    args = parser.parse_args()
    th.set_num_threads(1)

    per_step: dict[str, list[float]] = {name: [] for name in ALGORITHMS}
    per_update: dict[str, list[float]] = {name: [] for name in ALGORITHMS}
    for repeat in range(args.repeats):
        for name in ALGORITHMS:
            step_seconds, update_seconds = seconds_per_step(name, args.env, args.steps, seed=repeat)
            per_step[name].append(step_seconds)
            if update_seconds is not None:
                per_update[name].append(update_seconds)
            print(f"repeat {repeat} {name}: {1000 * step_seconds:.2f} ms/step", flush=True)

    lines = [
        f"#### Time per environment step on {args.env} ({args.steps} training steps after warm-up, {args.repeats} repeats, one thread)",
        "",
        "| algorithm | ms / env step | ms / model update |",
        "|---|---|---|",
    ]
    for name in ALGORITHMS:
        update_cell = f"{1000 * np.mean(per_update[name]):.2f}" if per_update[name] else "-"
        lines.append(f"| {name} | {1000 * np.mean(per_step[name]):.2f} ± {1000 * np.std(per_step[name]):.2f} | {update_cell} |")
    ratio_h0 = np.mean(per_step["SACSVG-H0"]) / np.mean(per_step["SAC"])
    ratio_inv = np.mean(per_update["InvariantSACSVG-H3"]) / np.mean(per_update["SACSVG-H3"])
    lines += [
        "",
        f"- SACSVG with horizon 0: {ratio_h0:.2f}x SAC's time per environment step (target: at most 1.15x).",
        f"- Invariant trainer: {ratio_inv:.2f}x the MLE trainer's time per model update inside training (target: at most 2.2x).",
        *update_cost_lines(args.env, args.updates, args.repeats),
    ]
    text = "\n".join(lines)
    print(text)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text + "\n")


if __name__ == "__main__":
    main()
