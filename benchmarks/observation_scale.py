"""
Issue 24, why value expansion hurts on Humanoid-v4: where the world model's one-step targets carry their variance, in
the units the model is fit and scored in (states divided by their running std, clipped to ``obs_std_bounds``, the
presets' ``(0.1, 10)``).

    python -m benchmarks.observation_scale                      # the Humanoid-v4 buffer of `paper_experiments collect`
    python -m benchmarks.observation_scale --report             # only rebuild the table from the record

For each block of Humanoid-v4's 376-d observation (joint positions and velocities: the 45 dimensions
``HumanoidTruncatedObs-v4`` keeps; the bodies' inertias, velocities, actuator forces and external contact forces) it
records the raw std range, how many dimensions the std clip touches, the block's share of the summed variance of the
normalised one-step change (the error of predicting "no change", the scale against which the model's normalised
error ``model_error/model/h1`` is read), and how many real states already lie "out of range". One JSON record,
``benchmarks/results/expansion/observation/Humanoid-v4.json`` (with the buffer's data digest), and the table
``benchmarks/results/expansion_observation.md`` rebuilt from it.
"""

import argparse
import sys
from pathlib import Path
from typing import Any

if not __package__:  # run by its path: the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.records import read_record, save_record
from sb3_invariant_mbrl.algorithms.expansion_trust import DEFAULT_OUT_OF_RANGE_BOUND
from sb3_invariant_mbrl.files import write_atomically

RESULTS = Path(__file__).resolve().parent / "results"
RECORD = RESULTS / "expansion" / "observation" / "Humanoid-v4.json"
OUTPUT = RESULTS / "expansion_observation.md"
BUFFER = Path(__file__).resolve().parent / "data" / "humanoid_sac_100k.pkl"
#: The presets' clip of the running observation std (``obs_std_bounds``).
STD_BOUNDS = (0.1, 10.0)


def humanoid_blocks() -> dict[str, tuple[int, int]]:
    """Humanoid-v4's observation blocks, ``name -> [start, stop)``, sized from the env's MuJoCo model."""
    import gymnasium as gym

    env = gym.make("Humanoid-v4")
    model = env.unwrapped.model
    sizes = {
        "joint positions and velocities (qpos[2:], qvel)": model.nq - 2 + model.nv,
        "body inertias (cinert)": model.nbody * 10,
        "body velocities (cvel)": model.nbody * 6,
        "actuator forces (qfrc_actuator)": model.nv,
        "external contact forces (cfrc_ext)": model.nbody * 6,
    }
    obs_dim = env.observation_space.shape[0]
    env.close()
    bounds, start = {}, 0
    for name, size in sizes.items():
        bounds[name], start = (start, start + size), start + size
    if start != obs_dim:
        raise RuntimeError(f"Humanoid-v4's blocks cover {start} dimensions, its observation has {obs_dim}")
    return bounds


def block_scales(
    observations: np.ndarray,
    next_observations: np.ndarray,
    blocks: dict[str, tuple[int, int]],
    std_bounds: tuple[float, float] = STD_BOUNDS,
    out_of_range_bound: float = DEFAULT_OUT_OF_RANGE_BOUND,
) -> list[dict[str, Any]]:
    """
    Per block, and last for all dimensions (``"all"``): the dimensions, raw std range, dimensions whose std the clip
    raises or lowers, the mean variance of the normalised one-step change per dimension (over all dimensions: the
    normalised MSE of predicting no change), the block's share of the summed variance, and the share of the real
    states with a coordinate of the block beyond ``out_of_range_bound`` std of the mean (what
    ``train/expansion_out_of_range`` and ``expansion_trust="in_range"`` count for imagined states).
    """
    std = observations.std(axis=0)
    clipped = np.clip(std, *std_bounds)
    change = ((next_observations - observations).std(axis=0) / clipped) ** 2
    beyond = np.abs(observations - observations.mean(axis=0)) / clipped > out_of_range_bound
    total = float(change.sum())
    rows = []
    for name, (start, stop) in [*blocks.items(), ("all", (0, observations.shape[1]))]:
        part = slice(start, stop)
        rows.append(
            {
                "block": name,
                "dims": stop - start,
                "std_min": float(std[part].min()),
                "std_max": float(std[part].max()),
                "below_min_std": int((std[part] < std_bounds[0]).sum()),
                "above_max_std": int((std[part] > std_bounds[1]).sum()),
                "change_variance_per_dim": float(change[part].mean()),
                "change_variance_share": float(change[part].sum()) / total,
                "real_states_out_of_range": float(beyond[:, part].any(axis=1).mean()),
            }
        )
    return rows


def measure(buffer_path: Path) -> dict[str, Any]:
    from sb3_invariant_mbrl.buffers import chronological_rows, chronological_size
    from sb3_invariant_mbrl.offline.replay import data_fingerprint, load_replay_buffer

    buffer = load_replay_buffer(buffer_path)
    rows = chronological_rows(buffer, 0, chronological_size(buffer))
    obs_dim = buffer.obs_shape[0]
    observations = buffer.observations[rows].reshape(-1, obs_dim).astype(np.float64)
    next_observations = buffer.next_observations[rows].reshape(-1, obs_dim).astype(np.float64)
    return {
        "env": "Humanoid-v4",
        "buffer": buffer_path.name,
        "data_digest": data_fingerprint(buffer),
        "transitions": int(observations.shape[0]),
        "std_bounds": list(STD_BOUNDS),
        "out_of_range_bound": DEFAULT_OUT_OF_RANGE_BOUND,
        "blocks": block_scales(observations, next_observations, humanoid_blocks()),
    }


def table(record: dict[str, Any]) -> str:
    low, high = record["std_bounds"]
    lines = [
        "# Where Humanoid-v4's one-step change lies, in the world model's units (issue 24): "
        "`python -m benchmarks.observation_scale`",
        "",
        f"{record['transitions']} transitions of `{record['buffer']}` (data digest `{record['data_digest']}`), states "
        f"divided by their std clipped to [{low:g}, {high:g}] as the presets' normaliser does. Share: of the summed "
        "variance of the normalised one-step change, which is the normalised MSE of predicting no change.",
        "",
        f"Out of range: the share of the buffer's real states with a coordinate of the block more than "
        f"{record['out_of_range_bound']:g} clipped std from its mean, the test `train/expansion_out_of_range` and "
        '`expansion_trust="in_range"` apply to imagined states.',
        "",
        f"| block | dims | raw std | std below {low:g} | std above {high:g} | change variance per dim | share "
        "| real states out of range |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in record["blocks"]:
        lines.append(
            f"| {row['block']} | {row['dims']} | {row['std_min']:.3g} to {row['std_max']:.3g} | {row['below_min_std']} "
            f"| {row['above_max_std']} | {row['change_variance_per_dim']:.3g} | {row['change_variance_share']:.1%} "
            f"| {row['real_states_out_of_range']:.1%} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--buffer", type=Path, default=BUFFER, help="a Humanoid-v4 replay buffer (default: %(default)s)")
    parser.add_argument("--report", action="store_true", help="measure nothing: rebuild the table from the record")
    args = parser.parse_args()
    if not args.report:
        if not args.buffer.exists():
            parser.error(
                f"no buffer at {args.buffer}: collect it with `python -m benchmarks.paper_experiments collect` "
                "(or pass --buffer)"
            )
        save_record(RECORD, measure(args.buffer))
    record = read_record(RECORD)
    if record is None:
        parser.error(f"no record at {RECORD}: run without --report first")
    text = table(record)
    print(text, end="")
    write_atomically(OUTPUT, text)


if __name__ == "__main__":
    main()
