"""
Tables and verdicts of ``benchmarks.paper_experiments``, from whatever it has recorded (so a partial run reports what it has).

The verdict rules were fixed before the runs:

- **Figure 5** (the paper: invariant over MLE H-step error well below 1 at small data, converging at large data).
  Per env, test slice and trainer, the ratio to MLE is taken per seed (same seed, size and data) and summarized
  by its mean and a 95% t-interval over seeds. *Small-data gain* holds when at N = 5k and 10k, at every H, the
  mean ratio is at most 0.9 and the interval's upper end is below 1. *Convergence* holds when at the largest N
  the mean ratio is within [0.9, 1.1] at every H. The claim is reproduced when both hold.
- **Figure 4** (the paper: masking the spurious shoulder/elbow inputs, ``Mask``, lowers the knee's error; masking
  its parents, ``Mask_2``, raises it). Per seed, each scheme's final error minus No_Mask's; reproduced when at
  every H ``Mask``'s difference has its interval's upper end below 0 and ``Mask_2``'s its lower end above 0.
- **Learning curves** (issue 11's target: at 50k steps both model-based agents beat SB3 SAC's mean return on
  both envs). Per env and agent, met when its mean return at 50k over at least 3 seeds is above SAC's; the
  difference is given with its 95% Welch interval, which the target does not ask for.
- **Figure 5 with the causal trainer and the Humanoid knee's learned parents** (issue 40): the rules are in
  ``benchmarks.paper_causal``.
"""

import math
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import fig5_tables
from benchmarks.compare_algorithms import tables
from benchmarks.fig5_tables import fig5_lines, plot_fig5_ratios
from benchmarks.paper_causal import KNEE_MASK_FIELDS, causal_fig5_lines, knee_mask_lines, knee_mask_rows
from benchmarks.records import load_records, read_record
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.offline.report import plot_error_curves, read_csv, write_csv
from sb3_invariant_mbrl.summary import format_mean_sem, t_interval, welch_difference

REPOSITORY = fig5_tables.REPOSITORY  # a module attribute of its own: the tests point it elsewhere
#: The learning curves' target checkpoint and seeds, and the agents held against SAC there.
CURVE_STEPS, CURVE_SEEDS, CURVE_AGENTS = 50000, 3, ("SACSVG-H3", "InvariantSACSVG-H3")
#: Issue 23's learning target: SACSVG-H3 with the causal world model at or above SACSVG-H3 (MLE) on these envs.
CAUSAL_AGENT, CAUSAL_ENVS = "SACSVG-H3-causal", ("HalfCheetah-v4", "Hopper-v4")


def ablation_lines(rows: list[dict[str, Any]]) -> list[str]:
    """per_dim over per_state, paired by seed; the paper enforces per-variable invariance as the better one."""
    lines = []
    for test in ("in_distribution", "shifted"):
        errors = {(r["trainer"], r["seed"], r["horizon"]): r["error"] for r in rows if r["test"] == test}
        horizons = sorted({r["horizon"] for r in rows})
        cells, better = [], True
        for h in horizons:
            ratios = [
                errors[("per_dim", s, h)] / errors[("per_state", s, h)]
                for (t, s, hh) in errors
                if t == "per_dim" and hh == h and ("per_state", s, h) in errors
            ]
            mean, _, low, high = t_interval(ratios) if ratios else (math.nan,) * 4
            better = better and high < 1.0
            cells.append(f"H={h}: {mean:.3f} (95% CI {low:.3f} to {high:.3f}, {len(ratios)} seeds)")
        lines.append(
            f"- {test}: per_dim over per_state error "
            + "; ".join(cells)
            + f". Per-variable better at every H: **{'yes' if better else 'no'}**."
        )
    return lines + [""]


def fig4_lines(rows: list[dict[str, Any]]) -> list[str]:
    final_updates = max(r["updates"] for r in rows)
    final = [r for r in rows if r["updates"] == final_updates]
    errors = {(r["scheme"], r["seed"], r["horizon"]): r["error"] for r in final}
    horizons = sorted({r["horizon"] for r in final})
    seeds = sorted({r["seed"] for r in final})
    lines = [f"### Figure 4, Humanoid-v4: left knee position error after {final_updates} updates ({len(seeds)} seeds)", ""]
    lines.append(
        "| scheme | "
        + " | ".join(f"H={h} error" for h in horizons)
        + " | "
        + " | ".join(f"H={h} minus No_Mask (95% CI)" for h in horizons)
        + " |"
    )
    lines.append("|---" * (1 + 2 * len(horizons)) + "|")
    differences = {}
    for scheme in ("No_Mask", "Mask", "Mask_2"):
        cells, diffs = [], []
        for h in horizons:
            values = [errors[(scheme, s, h)] for s in seeds if (scheme, s, h) in errors]
            mean, sem, _, _ = t_interval(values) if values else (math.nan,) * 4
            cells.append(f"{mean:.4g} ± {sem:.2g}")
            paired = [
                errors[(scheme, s, h)] - errors[("No_Mask", s, h)]
                for s in seeds
                if (scheme, s, h) in errors and ("No_Mask", s, h) in errors
            ]
            differences[(scheme, h)] = t_interval(paired) if paired else (math.nan,) * 4
            d = differences[(scheme, h)]
            diffs.append("-" if scheme == "No_Mask" else f"{d[0]:+.3g} ({d[2]:+.3g} to {d[3]:+.3g})")
        lines.append(f"| {scheme} | " + " | ".join(cells) + " | " + " | ".join(diffs) + " |")
    mask_lower = all(differences[("Mask", h)][3] < 0 for h in horizons)
    parents_higher = all(differences[("Mask_2", h)][2] > 0 for h in horizons)
    verdict = "reproduced" if mask_lower and parents_higher else "not reproduced"
    lines += [
        "",
        f"Verdict: **{verdict}** (Mask below No_Mask at every H: {'yes' if mask_lower else 'no'}; Mask_2 above: "
        f"{'yes' if parents_higher else 'no'}).",
        "",
    ]
    return lines


def knee_rows(path: Path) -> list[dict[str, Any]]:
    """
    Per fit in a ``parents`` ``.npz``: the Humanoid left knee's summed sensitivity to the paper's spurious joints
    (``Mask``) and to its parents (``Mask_2``), and their ratio. Small enough to commit, unlike the ``.npz``.
    """
    import gymnasium as gym

    from sb3_invariant_mbrl.offline.mask import HUMANOID_SCHEMES
    from sb3_invariant_mbrl.offline.parents import joint_sensitivity, load_runs, run_label, run_seed

    env = gym.make("Humanoid-v4")
    rows = []
    for key, matrix in load_runs(path).items():
        sums = joint_sensitivity(matrix, env, "left_knee")
        spurious = float(sum(sums[j] for j in HUMANOID_SCHEMES["Mask"]))
        parents = float(sum(sums[j] for j in HUMANOID_SCHEMES["Mask_2"]))
        rows.append(
            {
                "trainer": run_label(key),
                "seed": run_seed(key),
                "spurious": spurious,
                "parents": parents,
                "ratio": spurious / parents,
            }
        )
    env.close()
    return rows


def parents_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The Humanoid knee's sensitivity to the Mask joints over the Mask_2 joints, per trainer (rows of :func:`knee_rows`)."""
    lines = [
        "### Learned parents, Humanoid-v4 left knee: sensitivity to Mask joints over Mask_2 joints (lower = less spurious)",
        "",
    ]
    lines += ["| trainer | seeds | ratio (mean ± s.e.) |", "|---|---|---|"]
    for trainer in dict.fromkeys(r["trainer"] for r in rows):
        ratios = [r["ratio"] for r in rows if r["trainer"] == trainer]
        lines.append(f"| {trainer} | {len(ratios)} | {format_mean_sem(ratios, digits=3, lone_value=True)} |")
    return lines + [""]


def plot_curves(records: list[dict[str, Any]], path: Path) -> Path | None:
    """
    Evaluation return against environment steps, one panel per env (mean, one std. error shaded), from compare_algorithms
    records.
    """
    if not records:
        return None
    rows = [
        {"horizon": r["env"], "algorithm": r["algorithm"], "seed": r["seed"], "steps": c, "error": value}
        for r in records
        for c, value in zip(r["checkpoints"], r["returns"])
    ]  # plot_error_curves draws one panel per "horizon": here, per env
    return plot_error_curves(
        rows,
        path,
        x="steps",
        line="algorithm",
        value="error",
        xlabel="environment steps",
        ylabel="evaluation return",
        panel_title="{}",
        title="evaluation return (mean, std. err. over seeds)",
    )


def returns_at(records: list[dict[str, Any]], env_id: str, algorithm: str, steps: int = CURVE_STEPS) -> list[float]:
    """Each recorded seed's evaluation return at ``steps`` (runs without that checkpoint left out)."""
    runs = [r for r in records if r["env"] == env_id and r["algorithm"] == algorithm and steps in r["checkpoints"]]
    return [r["returns"][r["checkpoints"].index(steps)] for r in runs]


def curves_lines(records: list[dict[str, Any]]) -> list[str]:
    """Per env, each model-based agent's mean return at :data:`CURVE_STEPS` against SAC's, and the target's verdict."""
    lines = [
        f"#### Target: both model-based agents above SB3 SAC's mean return at {CURVE_STEPS // 1000}k steps, on each env",
        "",
    ]
    lines += [
        "| env | agent | seeds | return | SAC | agent - SAC (95% Welch CI) | above SAC |",
        "|---|---|---|---|---|---|---|",
    ]
    met, decided = [], True
    for env_id in dict.fromkeys(r["env"] for r in records):
        sac = returns_at(records, env_id, "SAC")
        for agent in CURVE_AGENTS:
            ours = returns_at(records, env_id, agent)
            if min(len(ours), len(sac)) < CURVE_SEEDS:
                decided = False
                lines.append(
                    f"| {env_id} | {agent} | {len(ours)} | - | - | - | not decided ({len(ours)} and {len(sac)} seeds) |"
                )
                continue
            diff, low, high = welch_difference(ours, sac)
            met.append(np.mean(ours) > np.mean(sac))
            lines.append(
                f"| {env_id} | {agent} | {len(ours)} | {format_mean_sem(ours)} | {format_mean_sem(sac)} "
                f"| {diff:+.1f} ({low:+.1f} to {high:+.1f}) | {'yes' if met[-1] else 'no'} |"
            )
    if not all(met):
        verdict = (
            f"missed ({len(met) - sum(met)} of {len(met)} below SAC" + ("" if decided else "; the rest not decided yet") + ")"
        )
    else:
        verdict = "met" if decided and met else "not decided"
    return lines + ["", f"Target: **{verdict}**.", ""]


def causal_curves_lines(records: list[dict[str, Any]]) -> list[str]:
    """
    Per env of :data:`CAUSAL_ENVS`, the causal agent's mean return at :data:`CURVE_STEPS` against SACSVG-H3's, and the
    verdict (none of it while no causal run is recorded).
    """
    if not any(r["algorithm"] == CAUSAL_AGENT for r in records):
        return []
    lines = [
        f"#### Target: {CAUSAL_AGENT} at or above SACSVG-H3's mean return at {CURVE_STEPS // 1000}k steps, on each env",
        "",
        "| env | seeds | return | SACSVG-H3 | difference (95% Welch CI) | at or above |",
        "|---|---|---|---|---|---|",
    ]
    verdicts = []
    for env_id in CAUSAL_ENVS:
        ours, mle = returns_at(records, env_id, CAUSAL_AGENT), returns_at(records, env_id, "SACSVG-H3")
        if min(len(ours), len(mle)) < CURVE_SEEDS:
            verdicts.append(None)
            lines.append(f"| {env_id} | {len(ours)} | - | - | - | not decided ({len(ours)} and {len(mle)} seeds) |")
            continue
        diff, low, high = welch_difference(ours, mle)
        verdicts.append(bool(np.mean(ours) >= np.mean(mle)))
        lines.append(
            f"| {env_id} | {len(ours)} | {format_mean_sem(ours)} | {format_mean_sem(mle)} "
            f"| {diff:+.1f} ({low:+.1f} to {high:+.1f}) | {'yes' if verdicts[-1] else 'no'} |"
        )
    if False in verdicts:
        verdict = "missed"
    else:
        verdict = "met" if all(verdicts) else "not decided"
    return lines + ["", f"Target: **{verdict}**.", ""]


def write_curve_tables(records: list[dict[str, Any]], path: Path) -> str:
    """Rebuild ``curves.md`` (``compare_algorithms.py``'s tables) from the records, so the report never shows stale tables."""
    algorithms = [a for a in ("SAC", *CURVE_AGENTS, CAUSAL_AGENT) if any(r["algorithm"] == a for r in records)]
    text = tables(records, algorithms, list(dict.fromkeys(r["env"] for r in records)))
    write_atomically(path, text + "\n")
    return text


def write_report(results: Path, output: Path) -> Path:
    lines = ["# The paper's model-learning experiments (issue 11): what `benchmarks/paper_experiments.py` has recorded", ""]
    lines += [__doc__.strip().split("\n\n", 1)[1], ""]
    timings = read_record(results / "stage_seconds.json") or {}
    if timings:
        lines += [
            "Stage wall times on a 2-core CPU machine, one thread per process: "
            + ", ".join(f"{k} {v / 60:.0f} min" for k, v in timings.items()),
            "",
        ]
    for csv_path in sorted(results.glob("fig5_*.csv")):
        env_id = csv_path.stem.removeprefix("fig5_")
        lines += fig5_lines(read_csv(csv_path), env_id)
        figure = plot_fig5_ratios(read_csv(csv_path), env_id, results / f"fig5_{env_id}_ratio_figure.png")
        lines += [f"Figure: `{figure.resolve().relative_to(REPOSITORY)}`", ""] if figure else []
    causal_envs = [p.stem.removeprefix("causal_fig5_") for p in sorted(results.glob("causal_fig5_*.csv"))]
    lines += causal_fig5_lines(results, causal_envs, REPOSITORY)
    ablation = results / "ablation_Humanoid-v4.csv"
    if ablation.exists():
        rows = read_csv(ablation)
        lines += fig5_lines(
            rows, "Humanoid-v4", title="Per-state vs per-variable invariance (appendix ablation)", with_verdict=False
        )
        lines += ablation_lines(rows)
    fig4_rows = [row for path in sorted((results / "fig4_runs").glob("seed*.csv")) for row in read_csv(path)]
    if fig4_rows:
        lines += fig4_lines(fig4_rows)
        final = max(r["updates"] for r in fig4_rows)
        plot_error_curves(
            fig4_rows,
            results / "fig4_figure.png",
            x="updates",
            line="scheme",
            spread="sem",
            xlabel="model updates",
            title=f"Humanoid-v4 left knee position error (mean, std. err. over seeds; final at {final})",
        )
    knee = results / "parents_humanoid_knee.csv"
    if (results / "parents_humanoid.npz").exists():  # the .npz is git-ignored (MBs); its summary CSV is committed
        write_csv(knee_rows(results / "parents_humanoid.npz"), knee, ["trainer", "seed", "spurious", "parents", "ratio"])
    if knee.exists():
        lines += parents_lines(read_csv(knee))
    knee_mask = results / "knee_humanoid_mask.csv"  # issue 40's knee stage (issue 23's count: issue23_causal/)
    if (results / "knee_humanoid_masks.npz").exists():  # the causal trainer's masks (git-ignored like the .npz)
        write_csv(knee_mask_rows(results / "knee_humanoid_masks.npz"), knee_mask, KNEE_MASK_FIELDS)
    if knee_mask.exists():
        lines += knee_mask_lines(read_csv(knee_mask))
    records = load_records(results / "curves_runs")
    if records:
        figure = plot_curves(records, results / "curves_figure.png")
        lines += (
            [
                "### Learning curves (CPU-sized configuration)",
                "",
                write_curve_tables(records, results / "curves.md"),
                "",
            ]
            + curves_lines(records)
            + causal_curves_lines(records)
        )
        lines += [f"Figure: `{figure.resolve().relative_to(REPOSITORY)}`", ""] if figure else []
    write_atomically(output, "\n".join(lines))
    return output
