"""
Issue 23: which parents the causal trainer's discovery rules (drop, the default then, and gated; ``--rules drop_test``
adds issue 40's default) keep on MuJoCo, and from which data.

In learning, SACSVG fixes the causal mask 500 model updates after the first (the CPU preset: ``learning_starts=1000``,
one model update per env step), so on about 1500 transitions, 1000 of them from random actions. Each run here fits
the trainer as the online run does (its defaults, windows of 3 transitions, batches of 256, the warm-up then the fix)
and records the mask: its edges, the edges per predicted variable, and the variables it predicts from themselves
alone. The data:

- ``random``: 1500 transitions of uniformly random actions (episodes truncated by the env's time limit);
- ``sac``: the first N transitions of the 100k SAC buffer of ``python -m benchmarks.paper_experiments collect``
  (N = 1500, 20000, 80000; its first 10k transitions are random actions too, SAC's ``learning_starts``).

    OMP_NUM_THREADS=1 python -m benchmarks.causal_edges            # the runs (one JSON record each), then the table
    python -m benchmarks.causal_edges --report                     # only the table

Records go to ``benchmarks/results/causal/edges/`` (a rerun skips what is recorded); the table to
``benchmarks/results/causal/mujoco_edges.md``.
"""

import sys
import time
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/causal_edges.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

from benchmarks.jobs import run_jobs
from benchmarks.paper_experiments import buffer_path
from benchmarks.records import rebuild_table, records_parser
from sb3_invariant_mbrl.buffers import chronological_rows
from sb3_invariant_mbrl.learned_world_model import WorldModel
from sb3_invariant_mbrl.offline.evaluate import window_sampler
from sb3_invariant_mbrl.offline.shift import rollout_buffer
from sb3_invariant_mbrl.trainers import make_trainer

RESULTS = Path(__file__).resolve().parent / "results" / "causal"
RUNS = RESULTS / "edges"
OUTPUT = RESULTS / "mujoco_edges.md"
ENVS = ["HalfCheetah-v4", "Hopper-v4"]
#: The discovery rules with a warm-up that the records hold (``"drop"`` was the default then), at their defaults;
#: ``RULE_CHOICES`` adds issue 40's default, ``"drop_test"``.
RULES = ["drop", "gated"]
RULE_CHOICES = [*RULES, "drop_test"]
#: About what an online run has when its mask is fixed: learning_starts (1000) + the warm-up's 500 model updates.
ONLINE_FIX_STEPS = 1500
SAC_SIZES = [ONLINE_FIX_STEPS, 20_000, 80_000]
SEEDS = [0, 1, 2]
#: The CPU preset's model batch and the value expansion's horizon (windows of 3 transitions).
BATCH_SIZE, WINDOW = 256, 3


def random_action_buffer(env_id: str, steps: int, seed: int) -> ReplayBuffer:
    """``steps`` transitions of uniformly random actions, stored as SB3 stores them (one env)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    buffer = rollout_buffer(env, lambda observation: env.action_space.sample(), steps, seed)
    env.close()
    return buffer


def observation_names(env_id: str, obs_dim: int) -> list[str]:
    """
    ``"<joint> position"`` / ``"<joint> velocity"`` for MuJoCo envs whose observation is ``qpos[1:]`` then ``qvel``
    with one degree of freedom per joint (HalfCheetah, Hopper, Walker2d); ``"x<i>"`` otherwise.
    """
    try:
        model = gym.make(env_id).unwrapped.model
        joints = [model.joint(i).name for i in range(model.njnt)]
    except (AttributeError, gym.error.Error):
        joints = []
    names = [f"{joint} position" for joint in joints[1:]] + [f"{joint} velocity" for joint in joints]
    return names if len(names) == obs_dim else [f"x{i}" for i in range(obs_dim)]


def learned_mask(buffer: ReplayBuffer, size: int, seed: int, **trainer_kwargs: Any) -> np.ndarray:
    """The causal trainer's mask, fit as in learning on the first ``size`` transitions of ``buffer``."""
    th.manual_seed(seed)
    obs_dim, action_dim = buffer.obs_shape[0], buffer.action_dim
    trainer = make_trainer("causal", batch_size=BATCH_SIZE, **trainer_kwargs)
    sampler = window_sampler(buffer, WINDOW, (0, size), np.random.default_rng(seed))
    world_model = WorldModel(trainer, obs_dim, action_dim, sampler=sampler, with_heads=False)
    world_model.observe(buffer.observations[chronological_rows(buffer, 0, size)].reshape(-1, obs_dim))
    world_model.update()  # the first update builds the trainer
    trainer.set_data_size(size)  # as SACSVG tells it (drop_test's test grows with it; the other rules ignore it)
    while not trainer.mask_fixed:
        world_model.update()
    return trainer.parent_mask()


def mask_record(env_id: str, rule: str, data: str, size: int, seed: int, mask: np.ndarray, seconds: float) -> dict[str, Any]:
    """What a table needs of one learned mask."""
    obs_dim = mask.shape[0]
    names = observation_names(env_id, obs_dim)
    alone = [names[i] for i in range(obs_dim) if mask[i].sum() == 1 and mask[i, i]]
    return {
        "env": env_id,
        "rule": rule,
        "data": data,
        "size": size,
        "seed": seed,
        "edges": int(mask.sum()),
        "possible": int(mask.size),
        "action_edges": int(mask[:, obs_dim:].sum()),
        "edges_per_variable": mask.sum(axis=1).astype(int).tolist(),
        "from_themselves_alone": alone,
        "mask": mask.astype(int).tolist(),
        "seconds": seconds,
    }


def run(env_id: str, rule: str, data: str, size: int, seed: int) -> dict[str, Any]:
    start = time.perf_counter()
    if data == "random":
        buffer = random_action_buffer(env_id, size, seed)
    else:
        from stable_baselines3.common.save_util import load_from_pkl

        buffer = load_from_pkl(buffer_path(env_id))
    mask = learned_mask(buffer, size, seed, discovery=rule)
    return mask_record(env_id, rule, data, size, seed, mask, time.perf_counter() - start)


def record_path(env_id: str, rule: str, data: str, size: int, seed: int) -> Path:
    return RUNS / f"{env_id}__{rule}__{data}__{size}__{seed}.json"


def table(records: list[dict[str, Any]]) -> str:
    """Mean edges per (env, rule, data, N) over seeds, and the variables every seed predicts from themselves alone."""
    groups: dict[tuple[str, str, str, int], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["env"], record["rule"], record["data"], record["size"]), []).append(record)
    lines = [
        "# The causal trainer's learned parents on MuJoCo (issues 23 and 40)",
        "",
        "Printed by `python -m benchmarks.causal_edges --report` from the records in `benchmarks/results/causal/edges/`:",
        "each rule at its defaults, fit as in learning (windows of 3, batches of 256, the mask fixed after the",
        "500-update warm-up), on random-action data or the first N transitions of the 100k SAC buffer (whose first 10k",
        "are random actions too). Self-edges are always kept.",
        "",
        "| env | rule | data | N | seeds | edges (mean) | of | action edges (mean) | from themselves alone, in every seed |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def order_key(item: Any) -> tuple:
        env_id, rule, data, size = item[0]
        return env_id, RULE_CHOICES.index(rule), data != "random", size

    order = sorted(groups.items(), key=order_key)
    for (env_id, rule, data, size), group in order:
        alone = set.intersection(*(set(record["from_themselves_alone"]) for record in group))
        lines.append(
            f"| {env_id} | {rule} | {data} | {size} | {len(group)} | {np.mean([r['edges'] for r in group]):.1f} | "
            f"{group[0]['possible']} | {np.mean([r['action_edges'] for r in group]):.1f} | "
            + (", ".join(sorted(alone)) or "none")
            + " |"
        )
    return "\n".join(lines) + "\n"


def write_table() -> str:
    return rebuild_table(table, RUNS, OUTPUT)


def main(argv: list[str] | None = None) -> None:
    parser = records_parser(__doc__, ENVS, SEEDS)
    parser.add_argument("--rules", nargs="+", default=RULES, choices=RULE_CHOICES)
    args = parser.parse_args(argv)
    if args.report:
        print(write_table())
        return
    th.set_num_threads(1)
    runs = [(env_id, rule, "random", ONLINE_FIX_STEPS) for env_id in args.envs for rule in args.rules]
    for env_id in args.envs:
        if not buffer_path(env_id).exists():
            print(
                f"{buffer_path(env_id)} is missing: its sac runs are skipped (python -m benchmarks.paper_experiments collect)"
            )
            continue
        runs += [(env_id, rule, "sac", size) for rule in args.rules for size in SAC_SIZES]
    jobs = [(record_path(*spec, seed), (run, *spec, seed)) for spec in runs for seed in args.seeds]
    run_jobs(jobs, "learned-mask", write_table)


if __name__ == "__main__":
    main()
