"""
Issue 23's MuJoCo evidence in the paper report: the causal world model on the Figure 5 buffers, and the Humanoid left
knee's learned parents.

The rules were fixed before the runs:

- **Figure 5 with the causal trainer** (issue 23's target: the shifted-slice error at most 1.0x MLE's at every N, and
  at most 0.9x at N <= 20k on at least one env). Per env, N and H, the causal fit's shifted error over MLE's is taken
  per seed (same seed, size and data; MLE from the committed ``fig5_<env>.csv``) and averaged over the seeds. The
  first part holds when every such mean, on both envs, is at most 1.0; the second when on at least one env every mean
  at N <= 20k is at most 0.9. Decided once both envs have every size with every seed of the MLE rows at every H, and
  only where the one MLE refit on the rebuilt buffer (``causal_fig5_<env>_buffer_check.csv``) gives the committed MLE
  errors: otherwise the two files were fit on different data and the ratios mean nothing.
- **The Humanoid left knee's learned parents**: no target; per fit, the edges the mask keeps into the knee's position
  from the paper's spurious joints (``Mask``: left shoulder and elbow) and from its parents (``Mask_2``: left hip and
  knee), beside the Jacobian ratio of ``parents_lines``.
"""

from pathlib import Path
from typing import Any

import numpy as np

from sb3_invariant_mbrl.offline.report import read_csv
from sb3_invariant_mbrl.summary import t_interval

#: The causal trainer's target ratios to MLE on the shifted slice (issue 23).
AT_MOST_EVERYWHERE, AT_MOST_SMALL, SMALL_UP_TO = 1.0, 0.9, 20000
#: A rebuilt buffer is the committed one when the MLE refit's errors agree with the committed ones to this relative
#: tolerance (the MLE path is bit-identical across the refactors: ``benchmarks.mle_checksum``).
SAME_BUFFER_TOLERANCE = 1e-6
#: The committed Figure 5 rows read beside the causal ones.
REFERENCE_TRAINERS = ("mle", "invariant_living")
CAUSAL_LABEL = "causal"


def causal_fig5_path(results: Path, env_id: str, suffix: str = "") -> Path:
    return results / f"causal_fig5_{env_id}{suffix}.csv"


def mle_errors(path: Path) -> dict[tuple[int, int, str, int], float]:
    """MLE's errors in a Figure 5 CSV by (seed, size, test slice, horizon)."""
    return {(r["seed"], r["size"], r["test"], r["horizon"]): r["error"] for r in read_csv(path) if r["trainer"] == "mle"}


def buffer_check(results: Path, env_id: str) -> tuple[bool | None, str]:
    """
    Whether the buffer the causal rows were fit on is the one of ``fig5_<env>.csv`` (None: not checked yet), and a line
    saying so with the largest relative difference of the MLE refit's errors.
    """
    check, committed = causal_fig5_path(results, env_id, "_buffer_check"), results / f"fig5_{env_id}.csv"
    if not check.exists() or not committed.exists():
        return None, f"Buffer check for {env_id}: not run yet."
    refit, reference = mle_errors(check), mle_errors(committed)
    if not refit or any(key not in reference for key in refit):
        return None, f"Buffer check for {env_id}: the MLE refit has no committed row to compare with."
    worst = max(abs(error - reference[key]) / abs(reference[key]) for key, error in refit.items())
    seed, size = next(iter(refit))[:2]
    same = worst <= SAME_BUFFER_TOLERANCE
    return same, (
        f"Buffer check for {env_id}: the MLE refit (N={size}, seed {seed}) differs from the "
        f"committed MLE errors by at most {worst:.1e} (relative): "
        + ("the same buffer." if same else "**another buffer**: the causal ratios below compare fits on different data.")
    )


def combined_rows(results: Path, env_id: str) -> list[dict[str, Any]]:
    """The committed MLE and ``invariant_living`` Figure 5 rows, then the causal trainer's and its dense control's."""
    committed = [r for r in read_csv(results / f"fig5_{env_id}.csv") if r["trainer"] in REFERENCE_TRAINERS]
    return committed + read_csv(causal_fig5_path(results, env_id))


def shifted_means(rows: list[dict[str, Any]], trainer: str = CAUSAL_LABEL) -> dict[tuple[int, int], tuple[float, int]]:
    """Per (N, H): the mean over seeds of ``trainer``'s shifted error over MLE's (same seed and size), and the seed count."""
    from benchmarks.paper_report import paired_ratios

    return {key: (float(np.mean(values)), len(values)) for key, values in paired_ratios(rows, trainer, "shifted").items()}


def causal_fig5_verdict(per_env: dict[str, list[dict[str, Any]]], same_buffer: dict[str, bool | None]) -> str:
    """The target's verdict (module docstring) over the envs in ``per_env``, with what decides it."""
    if any(same is False for same in same_buffer.values()):
        return "not decided: a rebuilt buffer is not the committed one"
    if any(same is None for same in same_buffer.values()):
        return "not decided: the buffer check has not run on every env"
    everywhere: list[bool] = []
    small_on: list[bool] = []
    for env_id, rows in per_env.items():
        mle_seeds: dict[tuple[int, int], set[int]] = {}
        for r in rows:
            if r["trainer"] == "mle" and r["test"] == "shifted":
                mle_seeds.setdefault((r["size"], r["horizon"]), set()).add(r["seed"])
        means = shifted_means(rows)
        missing = [key for key, seeds in mle_seeds.items() if means.get(key, (0.0, 0))[1] < len(seeds)]
        if missing:
            return f"not decided: {env_id} lacks seeds at {len(missing)} of {len(mle_seeds)} (N, H) cells"
        everywhere.append(all(mean <= AT_MOST_EVERYWHERE for mean, _ in means.values()))
        small_on.append(all(mean <= AT_MOST_SMALL for (size, _), (mean, _) in means.items() if size <= SMALL_UP_TO))
    worst = max(mean for rows in per_env.values() for mean, _ in shifted_means(rows).values())
    first = f"at most {AT_MOST_EVERYWHERE}x MLE everywhere: {'yes' if all(everywhere) else 'no'} (worst {worst:.3f})"
    second = f"at most {AT_MOST_SMALL}x at N <= {SMALL_UP_TO // 1000}k on one env: {'yes' if any(small_on) else 'no'}"
    return ("met" if all(everywhere) and any(small_on) else "missed") + f" ({first}; {second})"


def causal_fig5_lines(results: Path, envs: list[str]) -> list[str]:
    """The causal rows' Figure 5 tables per env (with their ratio figures), the buffer checks and the target's verdict."""
    from benchmarks.paper_report import REPOSITORY, fig5_lines, plot_fig5_ratios

    envs = [env_id for env_id in envs if causal_fig5_path(results, env_id).exists()]
    if not envs:
        return []
    lines, per_env, same_buffer = [], {}, {}
    for env_id in envs:
        rows = per_env[env_id] = combined_rows(results, env_id)
        same_buffer[env_id], check_line = buffer_check(results, env_id)
        lines += fig5_lines(rows, env_id, title="Figure 5 with the causal world model (issue 23)", with_verdict=False)
        lines += [check_line, ""]
        figure = plot_fig5_ratios(rows, env_id, results / f"causal_fig5_{env_id}_ratio_figure.png")
        lines += [f"Figure: `{figure.resolve().relative_to(REPOSITORY)}`", ""] if figure else []
    verdict = causal_fig5_verdict(per_env, same_buffer)
    return lines + [
        f"Target (issue 23, shifted slice: causal at most {AT_MOST_EVERYWHERE}x MLE at every N and H, at most "
        f"{AT_MOST_SMALL}x at N <= {SMALL_UP_TO // 1000}k on at least one env): **{verdict}**.",
        "",
    ]


KNEE_MASK_FIELDS = ["trainer", "seed", "mask_edges", "mask_2_edges", "other_joint_edges", "action_edges", "parent_joints"]


def knee_mask_rows(masks_file: Path) -> list[dict[str, Any]]:
    """
    Per causal fit in an ``offline parents`` masks file: the edges its mask keeps into the Humanoid left knee's
    position from the ``Mask`` joints, from the ``Mask_2`` joints, from the other joints and from the actions, and the
    joints with any kept edge. Small enough to commit, unlike the ``.npz``.
    """
    import gymnasium as gym

    from sb3_invariant_mbrl.offline.learned_masks import REFERENCE_SUFFIX, load_runs
    from sb3_invariant_mbrl.offline.mask import HUMANOID_SCHEMES
    from sb3_invariant_mbrl.offline.parents import joint_sensitivity, run_label, run_seed

    env = gym.make("Humanoid-v4")
    rows = []
    for key, mask in load_runs(masks_file).items():
        if key.endswith(REFERENCE_SUFFIX):
            continue
        edges = joint_sensitivity(mask.astype(float), env, "left_knee")
        joints = {name: count for name, count in edges.items() if name not in ("actions", "other")}
        rows.append(
            {
                "trainer": run_label(key),
                "seed": run_seed(key),
                "mask_edges": int(sum(joints[j] for j in HUMANOID_SCHEMES["Mask"])),
                "mask_2_edges": int(sum(joints[j] for j in HUMANOID_SCHEMES["Mask_2"])),
                "other_joint_edges": int(
                    sum(c for j, c in joints.items() if j not in {*HUMANOID_SCHEMES["Mask"], *HUMANOID_SCHEMES["Mask_2"]})
                ),
                "action_edges": int(edges["actions"]),
                "parent_joints": ";".join(name for name, count in joints.items() if count > 0),
            }
        )
    env.close()
    return rows


def knee_mask_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The learned parents of the left knee's position per causal fit, against the paper's two joint groups."""
    from sb3_invariant_mbrl.offline.mask import HUMANOID_SCHEMES

    lines = [
        "### Learned parents, Humanoid-v4 left knee position: edges the causal trainer's mask keeps",
        "",
        f"`Mask` joints (the paper's spurious ones): {', '.join(HUMANOID_SCHEMES['Mask'])}; `Mask_2` (its parents): "
        f"{', '.join(HUMANOID_SCHEMES['Mask_2'])}. Each joint has a position and a velocity input.",
        "",
        "| trainer | seed | from Mask | from Mask_2 | from other joints | from actions | joints kept |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["trainer"], r["seed"])):
        lines.append(
            f"| {r['trainer']} | {r['seed']} | {r['mask_edges']} | {r['mask_2_edges']} | {r['other_joint_edges']} "
            f"| {r['action_edges']} | {str(r['parent_joints']).replace(';', ', ') or '-'} |"
        )
    if rows:
        spurious = t_interval([float(r["mask_edges"]) for r in rows])[0]
        parents = t_interval([float(r["mask_2_edges"]) for r in rows])[0]
        lines += ["", f"Mean over fits: {spurious:.1f} edges from Mask joints, {parents:.1f} from Mask_2 joints."]
    return lines + [""]
