"""
Why a rerun on another library build is a new seed: MuJoCo's locomotion envs are chaotic, so a difference of float
rounding grows until the trajectory is another one.

    python -m benchmarks.chaos                                    # this install: a 1e-12 nudge of the start state
    python -m benchmarks.chaos --python /path/to/other/venv/bin/python ...   # and the same actions under other installs

For each env of :data:`ENVS`, the same 1000 uniform random actions (NumPy's generator, seed 0, the same on every
install) are applied from the same reset (seed 0). ``--python`` interpreters (virtualenvs with another MuJoCo, e.g.
``python -m venv v && v/bin/pip install mujoco==3.3.7 'gymnasium[mujoco]==1.4.0'``; they need only Gymnasium,
MuJoCo and NumPy) run the same trajectories in a subprocess, and each is compared with this interpreter's: the largest
difference of the observation after one step, the first step where it passes 1e-8 and 0.1, the episode lengths
and returns. Without ``--python`` the comparison is with this install's own trajectory from a start state nudged by
1e-12 in one joint position. The table goes to ``benchmarks/results/chaos.md``.
"""

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/chaos.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OUTPUT = REPO / "benchmarks" / "results" / "chaos.md"
ENVS = ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Humanoid-v4"]
STEPS = 1000
NUDGE = 1e-12
THRESHOLDS = (1e-8, 0.1)


def trajectory(env_id: str, steps: int = STEPS, nudge: float = 0.0) -> dict[str, Any]:
    """
    The observations (``(steps + 1, dim)``; fewer when the episode ends) and rewards of ``env_id`` under the fixed
    random actions, from ``reset(seed=0)``, the first joint position moved by ``nudge``.
    """
    import gymnasium as gym
    import mujoco

    env = gym.make(env_id)
    observation, _ = env.reset(seed=0)
    if nudge:
        base = env.unwrapped
        qpos = base.data.qpos.copy()
        qpos[0] += nudge
        base.set_state(qpos, base.data.qvel.copy())
        observation = base._get_obs()
    low, high = env.action_space.low, env.action_space.high
    actions = np.random.default_rng(0).uniform(low, high, size=(steps, low.size))
    observations, rewards = [observation], []
    for action in actions:
        observation, reward, terminated, truncated, _ = env.step(action)
        observations.append(observation)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    return dict(mujoco=mujoco.__version__, observations=np.array(observations), rewards=np.array(rewards))


def divergence(first: dict[str, Any], second: dict[str, Any]) -> dict[str, Any]:
    """How two trajectories part: the difference after one step, the first step past each threshold, lengths, returns."""
    steps = min(len(first["observations"]), len(second["observations"]))
    gap = np.abs(first["observations"][:steps] - second["observations"][:steps]).max(axis=1)
    past = {
        f"first step above {threshold:g}": next((int(i) for i in np.flatnonzero(gap > threshold)), None)
        for threshold in THRESHOLDS
    }
    return {
        "after one step": float(gap[1]) if steps > 1 else None,
        **past,
        "lengths": (len(first["rewards"]), len(second["rewards"])),
        "returns": (float(first["rewards"].sum()), float(second["rewards"].sum())),
    }


def trajectories_from(python: str, envs: list[str]) -> dict[str, dict[str, Any]]:
    """The trajectories of ``envs`` run by another interpreter (in this repository, through ``--save``)."""
    with tempfile.TemporaryDirectory() as folder:
        output = Path(folder) / "trajectories.npz"
        command = [python, "-m", "benchmarks.chaos", "--save", str(output), "--envs", *envs]
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{python} could not run the trajectories: {done.stderr.strip().splitlines()[-1:]}")
        saved = np.load(output)
        version = str(saved["mujoco"])
        return {
            env_id: dict(mujoco=version, observations=saved[f"{env_id}/observations"], rewards=saved[f"{env_id}/rewards"])
            for env_id in envs
        }


def table(rows: list[tuple[str, str, dict[str, Any]]]) -> list[str]:
    lines = [
        "| env | compared | after one step | first step above 1e-08 | first step above 0.1 | lengths | returns |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id, compared, found in rows:
        after = "-" if found["after one step"] is None else f"{found['after one step']:.1e}"
        past = [str(found[f"first step above {t:g}"] or "never") for t in THRESHOLDS]
        lengths = " / ".join(str(n) for n in found["lengths"])
        returns = " / ".join(f"{r:.1f}" for r in found["returns"])
        lines.append(f"| {env_id} | {compared} | {after} | {' | '.join(past)} | {lengths} | {returns} |")
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--python", action="append", default=[], help="another interpreter to compare with")
    parser.add_argument("--envs", nargs="+", default=ENVS)
    parser.add_argument("--save", type=Path, help=argparse.SUPPRESS)  # what --python's subprocesses write
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    ours = {env_id: trajectory(env_id) for env_id in args.envs}
    if args.save is not None:
        arrays = {f"{e}/{k}": t[k] for e, t in ours.items() for k in ("observations", "rewards")}
        np.savez(args.save, mujoco=next(iter(ours.values()))["mujoco"], **arrays)
        return
    version = next(iter(ours.values()))["mujoco"]
    rows = [
        (e, f"mujoco {version}, start nudged by {NUDGE:g}", divergence(trajectory(e, nudge=NUDGE), ours[e])) for e in args.envs
    ]
    for python in args.python:
        theirs = trajectories_from(python, args.envs)
        rows += [(e, f"mujoco {theirs[e]['mujoco']} vs {version}", divergence(theirs[e], ours[e])) for e in args.envs]
    lines = [
        "# The same actions, two trajectories: why a rerun on another build is a new seed",
        "",
        "Rebuilt by `python -m benchmarks.chaos` (with `--python` for each other install compared; see its docstring). "
        f"The same {STEPS} uniform random actions from `reset(seed=0)`; the largest difference of any observation entry; "
        f"lengths and returns: the compared trajectory's, then this install's.",
        "",
        *table(rows),
    ]
    from sb3_invariant_mbrl.files import write_atomically  # not at the top: --save runs where only MuJoCo is installed

    write_atomically(args.output, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
