"""
Issue 23's MuJoCo evidence in the paper report: the causal world model on the Figure 5 buffers, and the Humanoid left
knee's learned parents.

The rules were fixed before the runs:

- **Figure 5 with the causal trainer** (issue 23's target: the shifted-slice error at most 1.0x MLE's at every N, and
  at most 0.9x at N <= 20k on at least one env). Per env, N and H, the causal fit's shifted error over MLE's is taken
  per seed (same seed, size and data: MLE refit on the same buffer, in ``causal_fig5_<env>.csv``) and averaged over
  the seeds. The first part holds when every such mean, on both envs, is at most 1.0; the second when on at least one
  env every mean at N <= 20k is at most 0.9. Decided once both envs have, for MLE and the causal trainer, every size,
  seed and H of the committed ``fig5_<env>.csv``'s MLE rows (the protocol's grid).
- **Which buffer**: ``offline collect`` is not bit-reproducible across machines, so a rebuilt buffer need not be the
  one ``fig5_<env>.csv`` was fit on. The MLE rows of both files are compared (the MLE fit is deterministic:
  ``benchmarks.mle_checksum``) and the report says whether the committed Figure 5 table describes the same data.
- **The Humanoid left knee's learned parents**: no target; per fit, the edges the mask keeps into the knee's position
  from the paper's spurious joints (``Mask``: left shoulder and elbow) and from its parents (``Mask_2``: left hip and
  knee), beside the Jacobian ratio of ``parents_lines``.
"""

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.fig5_tables import fig5_lines, paired_ratios, plot_fig5_ratios
from sb3_invariant_mbrl.offline.report import read_csv
from sb3_invariant_mbrl.summary import t_interval

#: The causal trainer's target ratios to MLE on the shifted slice (issue 23).
AT_MOST_EVERYWHERE, AT_MOST_SMALL, SMALL_UP_TO = 1.0, 0.9, 20000
#: A rebuilt buffer is the committed one when the MLE refit's errors agree with the committed ones to this relative
#: tolerance (the MLE path is bit-identical across the refactors: ``benchmarks.mle_checksum``).
SAME_BUFFER_TOLERANCE = 1e-6
CAUSAL_LABEL = "causal"


def causal_fig5_path(results: Path, env_id: str) -> Path:
    return results / f"causal_fig5_{env_id}.csv"


def mle_errors(path: Path) -> dict[tuple[int, int, str, int], float]:
    """MLE's errors in a Figure 5 CSV by (seed, size, test slice, horizon)."""
    return {(r["seed"], r["size"], r["test"], r["horizon"]): r["error"] for r in read_csv(path) if r["trainer"] == "mle"}


def buffer_check(results: Path, env_id: str) -> tuple[bool | None, str]:
    """
    Whether ``causal_fig5_<env>.csv`` was fit on the buffer of ``fig5_<env>.csv`` (None: no MLE row to compare yet),
    and a line saying so with the largest relative difference of the two files' MLE errors.
    """
    refit = mle_errors(causal_fig5_path(results, env_id))
    committed = results / f"fig5_{env_id}.csv"
    reference = mle_errors(committed) if committed.exists() else {}
    shared = [key for key in refit if key in reference]
    if not shared:
        return None, f"Buffer check for {env_id}: no MLE fit in both files yet."
    worst = max(abs(refit[key] - reference[key]) / abs(reference[key]) for key in shared)
    same = worst <= SAME_BUFFER_TOLERANCE
    return same, (
        f"Buffer check for {env_id}: the MLE rows here differ from `fig5_{env_id}.csv`'s by at most {worst:.1e} "
        f"(relative, {len(shared)} shared fits): "
        + (
            "the same buffer."
            if same
            else "**another buffer** (the rebuilt one): every row here is fit on it, so the ratios hold; the committed "
            "Figure 5 table describes other data."
        )
    )


def protocol_grid(results: Path, env_id: str) -> dict[tuple[int, int], set[int]]:
    """The seeds of every (size, horizon) cell of the committed ``fig5_<env>.csv``'s shifted MLE rows."""
    committed = results / f"fig5_{env_id}.csv"
    grid: dict[tuple[int, int], set[int]] = {}
    for seed, size, test, horizon in mle_errors(committed) if committed.exists() else {}:
        if test == "shifted":
            grid.setdefault((size, horizon), set()).add(seed)
    return grid


def shifted_means(rows: list[dict[str, Any]], trainer: str = CAUSAL_LABEL) -> dict[tuple[int, int], tuple[float, int]]:
    """Per (N, H): the mean over seeds of ``trainer``'s shifted error over MLE's (same seed and size), and the seed count."""
    return {key: (float(np.mean(values)), len(values)) for key, values in paired_ratios(rows, trainer, "shifted").items()}


def causal_fig5_verdict(results: Path, per_env: dict[str, list[dict[str, Any]]]) -> str:
    """The target's verdict (module docstring) over the envs in ``per_env``, with what decides it."""
    everywhere: list[bool] = []
    small_on: list[bool] = []
    for env_id, rows in per_env.items():
        grid = protocol_grid(results, env_id)
        if not grid:
            return f"not decided: {env_id} has no committed Figure 5 grid to complete"
        means = shifted_means(rows)
        missing = [key for key, seeds in grid.items() if means.get(key, (0.0, 0))[1] < len(seeds)]
        if missing:
            return f"not decided: {env_id} lacks seeds at {len(missing)} of {len(grid)} (N, H) cells"
        everywhere.append(all(mean <= AT_MOST_EVERYWHERE for mean, _ in means.values()))
        small_on.append(all(mean <= AT_MOST_SMALL for (size, _), (mean, _) in means.items() if size <= SMALL_UP_TO))
    worst = max(mean for rows in per_env.values() for mean, _ in shifted_means(rows).values())
    first = f"at most {AT_MOST_EVERYWHERE}x MLE everywhere: {'yes' if all(everywhere) else 'no'} (worst {worst:.3f})"
    second = f"at most {AT_MOST_SMALL}x at N <= {SMALL_UP_TO // 1000}k on one env: {'yes' if any(small_on) else 'no'}"
    return ("met" if all(everywhere) and any(small_on) else "missed") + f" ({first}; {second})"


def causal_fig5_lines(results: Path, envs: list[str], repository: Path) -> list[str]:
    """
    The causal rows' Figure 5 tables per env (with their ratio figures), the buffer checks and the target's verdict.

    :param repository: The root the figures' paths are shown relative to.
    """
    envs = [env_id for env_id in envs if causal_fig5_path(results, env_id).exists()]
    if not envs:
        return []
    lines, per_env = [], {}
    for env_id in envs:
        rows = per_env[env_id] = read_csv(causal_fig5_path(results, env_id))
        check_line = buffer_check(results, env_id)[1]
        lines += fig5_lines(rows, env_id, title="Figure 5 with the causal world model (issue 23)", with_verdict=False)
        lines += [check_line, ""]
        figure = plot_fig5_ratios(rows, env_id, results / f"causal_fig5_{env_id}_ratio_figure.png")
        lines += [f"Figure: `{figure.resolve().relative_to(repository)}`", ""] if figure else []
    verdict = causal_fig5_verdict(results, per_env)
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
