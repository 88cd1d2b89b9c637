"""
The Figure 5 tables and verdict (the paper: invariant over MLE H-step error well below 1 at small data, converging
at large data), shared by the paper's report (:mod:`benchmarks.paper_report`) and the causal model's rows
(:mod:`benchmarks.paper_causal`). The rule, fixed before the runs: per env, test slice and trainer, the ratio to MLE
is taken per seed (same seed, size and data) and summarized by its mean and a 95% t-interval over seeds.
*Small-data gain* holds when at N = 5k and 10k, at every H, the mean ratio is at most 0.9 and the interval's upper
end is below 1. *Convergence* holds when at the largest N the mean ratio is within [0.9, 1.1] at every H. The claim
is reproduced when both hold.
"""

from collections import defaultdict
from pathlib import Path
from typing import Any

from sb3_invariant_mbrl.offline.report import plot_error_curves
from sb3_invariant_mbrl.summary import t_interval

#: The repository's root: the reports show their figures' paths relative to it.
REPOSITORY = Path(__file__).resolve().parent.parent
SMALL_SIZES = (5000, 10000)
#: The verdict waits for the planned largest size and this many seeds (the issue asks for at least 5).
LARGEST_SIZE, MIN_SEEDS = 80000, 5
GAIN_RATIO, CONVERGED = 0.9, (0.9, 1.1)


def paired_ratios(rows: list[dict[str, Any]], trainer: str, test: str) -> dict[tuple[int, int], list[float]]:
    """Per (size, horizon): the trainer's error over MLE's, one value per seed both have."""
    errors = {(r["trainer"], r["seed"], r["size"], r["horizon"]): r["error"] for r in rows if r["test"] == test}
    ratios: dict[tuple[int, int], list[float]] = defaultdict(list)
    for (name, seed, size, horizon), error in sorted(errors.items()):
        mle = errors.get(("mle", seed, size, horizon))
        if name == trainer and mle:
            ratios[(size, horizon)].append(error / mle)
    return ratios


def ratio_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (trainer, test slice, seed, size, horizon): the trainer's error over MLE's on the same fit data."""
    mle = {(r["test"], r["seed"], r["size"], r["horizon"]): r["error"] for r in rows if r["trainer"] == "mle"}
    return [
        {
            "horizon": f"{r['test']}, H={r['horizon']}",
            "trainer": r["trainer"],
            "seed": r["seed"],
            "size": r["size"],
            "error": r["error"] / mle[key],
        }
        for r in rows
        if r["trainer"] != "mle" and (key := (r["test"], r["seed"], r["size"], r["horizon"])) in mle and mle[key]
    ]


def plot_fig5_ratios(
    rows: list[dict[str, Any]], env_id: str, path: Path, trainers: str = "invariant trainers'"
) -> Path | None:
    """
    Figure 5 as the paper's claim reads: each trainer's error over MLE's against N, paired by seed (each fit
    normalizes by its own training slice, so raw curves are not comparable across N; ratios are).

    :param trainers: Who the figure's title says the lines are.
    """
    ratios = ratio_rows(rows)
    if not ratios:
        return None
    return plot_error_curves(
        ratios,
        path,
        x="size",
        line="trainer",
        xlabel="training transitions N",
        log_x=True,
        ylabel="error / MLE's error",
        panel_title="{}",
        columns=len({r["horizon"] for r in rows}),
        reference=1.0,
        title=f"{env_id}: {trainers} H-step error over MLE's (mean, std. err. over seeds; below 1 = better)",
    )


def fig5_verdict(
    ratios: dict[tuple[int, int], list[float]], horizons: list[int], largest: int = LARGEST_SIZE, min_seeds: int = MIN_SEEDS
) -> str:
    """
    The Figure 5 verdict (module docstring); decided only once the small sizes and ``largest`` have ``min_seeds`` seeds at
    every H.
    """
    missing = [size for size in (*SMALL_SIZES, largest) if any(len(ratios.get((size, h), [])) < min_seeds for h in horizons)]
    if missing:
        return f"not decided yet: N={', '.join(map(str, missing))} without {min_seeds} seeds"
    gain = all(
        t_interval(ratios[(size, h)])[0] <= GAIN_RATIO and t_interval(ratios[(size, h)])[3] < 1.0
        for size in SMALL_SIZES
        for h in horizons
    )
    converge = all(CONVERGED[0] <= t_interval(ratios[(largest, h)])[0] <= CONVERGED[1] for h in horizons)
    if gain and converge:
        return "reproduced (small-data gain and convergence)"
    gain_word, converge_word = ("yes" if gain else "no"), ("yes" if converge else "no")
    return f"not reproduced (small-data gain: {gain_word}; convergence at N={largest}: {converge_word})"


def fig5_lines(rows: list[dict[str, Any]], env_id: str, title: str = "Figure 5", with_verdict: bool = True) -> list[str]:
    sizes = sorted({r["size"] for r in rows})
    horizons = sorted({r["horizon"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    trainers = [t for t in dict.fromkeys(r["trainer"] for r in rows) if t != "mle"]
    lines = [
        f"### {title}, {env_id}: error over MLE's (mean ± s.e. over seeds, paired by seed; {len(seeds)} seeds so far)",
        "",
    ]
    for test in ("in_distribution", "shifted"):
        lines += [
            f"**{test}** ("
            + (
                "the 10k transitions right after the training slice"
                if test == "in_distribution"
                else "the buffer's last 10k transitions"
            )
            + ")",
            "",
        ]
        lines.append("| trainer | H | " + " | ".join(f"N={s}" for s in sizes) + " | verdict |")
        lines.append("|---" * (len(sizes) + 3) + "|")
        for trainer in trainers:
            ratios = paired_ratios(rows, trainer, test)
            verdict = fig5_verdict(ratios, horizons) if with_verdict else "-"
            for h in horizons:
                cells = []
                for size in sizes:
                    values = ratios.get((size, h), [])
                    mean, sem = t_interval(values)[:2] if values else (None, None)
                    cells.append(f"{mean:.3f} ± {sem:.3f} ({len(values)})" if values else "")
                lines.append(f"| {trainer} | {h} | " + " | ".join(cells) + f" | {verdict if h == horizons[0] else ''} |")
        lines.append("")
        mle = [r for r in rows if r["trainer"] == "mle" and r["test"] == test]
        if mle:
            lines.append(
                "MLE's own normalized error, for scale: "
                + "; ".join(
                    f"H={h}: "
                    + ", ".join(
                        f"{t_interval([r['error'] for r in mle if r['size'] == s and r['horizon'] == h])[0]:.3g}"
                        for s in sizes
                        if any(r["size"] == s and r["horizon"] == h for r in mle)
                    )
                    for h in horizons
                )
                + " (N ascending)."
            )
            lines.append("")
    return lines
