"""
The causal world model's MuJoCo evidence in the paper report: Figure 5 with the causal trainer (issue 40), and the
Humanoid left knee's learned parents.

The rules were fixed before the runs, by issue 40:

- **Figure 5 with the causal trainer.** Per env, slice, N and H, the causal fit's error over MLE's is taken per seed
  (same seed, size and data: MLE refit on the same buffer, in ``causal_fig5_<env>.csv``) and averaged over the seeds.
  Two targets: every such mean at most 1.0, on both envs and both slices; and on Hopper-v4's shifted slice every mean
  at N <= 10k at most 0.3 (the drop rule was 0.016x to 0.05x there on issue 23's buffer). Decided once every env has,
  for MLE and the causal trainer, every size, seed and H of the committed ``fig5_<env>.csv``'s MLE rows on both slices
  (the protocol's grid). Beside them, the count of cells where the new default beats the drop rule it replaced
  (``causal_drop``), and the dense control.
- **Which buffer**: ``offline collect`` is not bit-reproducible across machines, so a rebuilt buffer need not be the
  one ``fig5_<env>.csv`` was fit on. The MLE rows of both files are compared (the MLE fit is deterministic:
  ``benchmarks.mle_checksum``) and the report says whether the committed Figure 5 table describes the same data.
- **The Humanoid left knee's learned parents**: no target; per fit, the edges the mask keeps into the knee's position
  from the paper's spurious joints (``Mask``: left shoulder and elbow) and from its parents (``Mask_2``: left hip and
  knee), beside the Jacobian ratio of ``parents_lines``.

Issue 23's rows (its ``causal`` label was the drop rule, then the default, on an earlier rebuilt buffer) are kept in
``issue23_causal/`` and not read here.
"""

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.fig5_tables import fig5_lines, paired_ratios, plot_fig5_ratios
from sb3_invariant_mbrl.offline.report import read_csv
from sb3_invariant_mbrl.summary import t_interval

#: Issue 40's targets: the causal trainer's error over MLE's at most this everywhere (both envs, both slices) ...
AT_MOST_EVERYWHERE = 1.0
#: ... and at most this on this env's shifted slice at N <= SMALL_UP_TO.
AT_MOST_SMALL, SMALL_ENV, SMALL_UP_TO = 0.3, "Hopper-v4", 10000
#: A rebuilt buffer is the committed one when the MLE refit's errors agree with the committed ones to this relative
#: tolerance (the MLE path is bit-identical across the refactors: ``benchmarks.mle_checksum``).
SAME_BUFFER_TOLERANCE = 1e-6
CAUSAL_LABEL, BEFORE_LABEL = "causal", "causal_drop"
#: The calibration's fourth-round choice (a floor falling with the data), judged by the same targets before it may
#: become the default.
CANDIDATE_LABEL = "causal_decay"
#: The envs both targets need (Figure 5's buffers).
REQUIRED_ENVS = ("HalfCheetah-v4", "Hopper-v4")
TESTS = ("in_distribution", "shifted")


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


def protocol_grid(results: Path, env_id: str) -> dict[tuple[str, int, int], set[int]]:
    """The seeds of every (test slice, size, horizon) cell of the committed ``fig5_<env>.csv``'s MLE rows."""
    committed = results / f"fig5_{env_id}.csv"
    grid: dict[tuple[str, int, int], set[int]] = {}
    for seed, size, test, horizon in mle_errors(committed) if committed.exists() else {}:
        grid.setdefault((test, size, horizon), set()).add(seed)
    return grid


def ratio_means(rows: list[dict[str, Any]], trainer: str = CAUSAL_LABEL) -> dict[tuple[str, int, int], tuple[float, int]]:
    """
    Per (test slice, N, H): the mean over seeds of ``trainer``'s error over MLE's (same seed and size), and the seed
    count.
    """
    return {
        (test, *key): (float(np.mean(values)), len(values))
        for test in TESTS
        for key, values in paired_ratios(rows, trainer, test).items()
    }


def worst_cell(means: dict[tuple[str, str, int, int], float]) -> str:
    """The largest mean ratio of ``means`` (keyed by env, slice, N, H) and where it is."""
    (env_id, test, size, horizon), value = max(means.items(), key=lambda item: item[1])
    return f"{value:.3f}, {env_id} {test} N={size} H={horizon}"


def causal_fig5_verdict(
    results: Path,
    per_env: dict[str, list[dict[str, Any]]],
    required: tuple[str, ...] = REQUIRED_ENVS,
    label: str = CAUSAL_LABEL,
) -> str:
    """
    Issue 40's two targets (module docstring) for the rows of ``label`` over the envs in ``per_env``, each met or
    missed with its number; not decided while an env of ``required`` has no rows.
    """
    absent = [env_id for env_id in required if env_id not in per_env]
    if absent:
        return f"not decided: no causal rows for {', '.join(absent)} yet"
    means: dict[tuple[str, str, int, int], float] = {}
    before_beaten = cells = 0
    for env_id, rows in per_env.items():
        grid = protocol_grid(results, env_id)
        if not grid:
            return f"not decided: {env_id} has no committed Figure 5 grid to complete"
        ours, before = ratio_means(rows, label), ratio_means(rows, BEFORE_LABEL)
        missing = [key for key, seeds in grid.items() if ours.get(key, (0.0, 0))[1] < len(seeds)]
        if missing:
            return f"not decided: {env_id} lacks seeds at {len(missing)} of {len(grid)} (slice, N, H) cells"
        means.update({(env_id, *key): mean for key, (mean, _) in ours.items() if key in grid})
        compared = [key for key in grid if key in before]
        cells += len(compared)
        before_beaten += sum(ours[key][0] < before[key][0] for key in compared)
    small = {key: mean for key, mean in means.items() if key[:2] == (SMALL_ENV, "shifted") and key[2] <= SMALL_UP_TO}
    everywhere = max(means.values()) <= AT_MOST_EVERYWHERE
    first = f"at most {AT_MOST_EVERYWHERE}x MLE everywhere: {'met' if everywhere else 'missed'} (worst {worst_cell(means)})"
    if small:
        small_met = max(small.values()) <= AT_MOST_SMALL
        second = (
            f"at most {AT_MOST_SMALL}x on {SMALL_ENV}'s shifted slice at N <= {SMALL_UP_TO // 1000}k: "
            f"{'met' if small_met else 'missed'} (worst {worst_cell(small)})"
        )
    else:
        second = f"the {SMALL_ENV} target: not decided ({SMALL_ENV} is not among the envs)"
    against = f"; below the drop rule's ratio in {before_beaten} of {cells} cells" if cells else ""
    return f"{first}; {second}{against}"


def causal_fig5_lines(
    results: Path, envs: list[str], repository: Path, required: tuple[str, ...] = REQUIRED_ENVS
) -> list[str]:
    """
    The causal rows' Figure 5 tables per env (with their ratio figures), the buffer checks and the targets' verdicts.

    :param repository: The root the figures' paths are shown relative to.
    :param required: The envs the verdict needs (Figure 5's by default).
    """
    envs = [env_id for env_id in envs if causal_fig5_path(results, env_id).exists()]
    if not envs:
        return []
    lines, per_env = [], {}
    for env_id in envs:
        rows = per_env[env_id] = read_csv(causal_fig5_path(results, env_id))
        check_line = buffer_check(results, env_id)[1]
        lines += fig5_lines(rows, env_id, title="Figure 5 with the causal world model (issue 40)", with_verdict=False)
        lines += [check_line, ""]
        figure = plot_fig5_ratios(
            rows, env_id, results / f"causal_fig5_{env_id}_ratio_figure.png", trainers="the causal trainer's rules'"
        )
        lines += [f"Figure: `{figure.resolve().relative_to(repository)}`", ""] if figure else []
    verdict = causal_fig5_verdict(results, per_env, required)
    lines += [
        f"Targets (issue 40; `{CAUSAL_LABEL}` is the default rule, `{BEFORE_LABEL}` the rule it replaced, "
        f"`causal_dense` every edge): **{verdict}**.",
        "",
    ]
    if any(row["trainer"] == CANDIDATE_LABEL for rows in per_env.values() for row in rows):
        candidate = causal_fig5_verdict(results, per_env, required, CANDIDATE_LABEL)
        lines += [
            f"The same targets for `{CANDIDATE_LABEL}` (the calibration's fourth-round choice, a floor falling with "
            f"the data, not yet the default): **{candidate}**.",
            "",
        ]
    return lines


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
