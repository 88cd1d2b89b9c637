"""CSV files (:func:`write_csv` lives in :mod:`~sb3_invariant_mbrl.offline.records`), seed statistics and figures."""

import csv
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_invariant_mbrl.offline.records import write_csv as write_csv  # re-exported (atomic writes)
from sb3_invariant_mbrl.summary import mean_std_sem


def read_csv(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a CSV written by :func:`write_csv`, with numeric columns converted back to numbers."""

    def convert(value: str) -> Any:
        for kind in (int, float):
            try:
                return kind(value)
            except ValueError:
                pass
        return value

    with Path(path).open(newline="") as file:
        return [{key: convert(value) for key, value in row.items()} for row in csv.DictReader(file)]


def _order(value: Any) -> tuple:
    """Numbers before strings, each in its natural order (so 5000 sorts before 10000)."""
    return (0, value, "") if isinstance(value, (int, float)) else (1, 0, str(value))


def seed_statistics(
    rows: Sequence[dict[str, Any]], keys: Sequence[str], value: str
) -> dict[tuple, tuple[float, float, float, int]]:
    """
    ``value`` grouped by ``keys`` over the remaining columns (the seeds).

    :return: ``{group: (mean, standard deviation, standard error, number of seeds)}`` in sorted group order.
    """
    groups: dict[tuple, list[float]] = defaultdict(list)
    for row in rows:
        groups[tuple(row[key] for key in keys)].append(float(row[value]))
    stats = {}
    for group in sorted(groups, key=lambda key: tuple(_order(part) for part in key)):
        mean, std, sem = mean_std_sem(groups[group], lone=0.0)
        stats[group] = (mean, std, sem, len(groups[group]))
    return stats


def _panels(n: int, columns: int | None = None) -> tuple[Any, np.ndarray]:
    """``n`` panels in rows of ``columns`` (default: one row); the flat array of the first ``n`` axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(columns or n, n)
    rows = -(-n // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.4 * rows), squeeze=False)
    for axis in axes.flat[n:]:
        axis.set_visible(False)
    return figure, axes.flat[:n]


def _save(figure: Any, path: str | Path) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
    return path


def plot_error_curves(
    rows: Sequence[dict[str, Any]],
    path: str | Path,
    x: str,
    line: str,
    value: str = "error",
    spread: str = "sem",
    xlabel: str = "",
    title: str = "",
    log_x: bool = False,
    ylabel: str = "",
    panel_title: str = "H={}",
    columns: int | None = None,
    reference: float | None = None,
) -> Path:
    """
    One panel per horizon: ``value`` against ``x`` with one line per ``line`` value, mean over seeds and a
    shaded band of one standard error (``spread="sem"``) or one standard deviation (``"std"``).
    ``panel_title`` formats each panel's ``horizon`` key, ``columns`` wraps the panels into rows, and
    ``reference`` draws a dashed horizontal line (e.g. 1.0 under ratios).
    """
    horizons = sorted({row["horizon"] for row in rows})
    stats = seed_statistics(rows, ("horizon", line, x), value)
    figure, axes = _panels(len(horizons), columns)
    names = sorted({row[line] for row in rows}, key=_order)
    colors = {name: f"C{index % 10}" for index, name in enumerate(names)}  # one color per line in every panel
    legend: dict[str, Any] = {}
    for axis, horizon in zip(axes, horizons):
        for name in names:
            points = [(key[2], *stat) for key, stat in stats.items() if key[0] == horizon and key[1] == name]
            if not points:  # this line has no rows in this panel (e.g. a run not recorded yet)
                continue
            xs, means, stds, sems = (np.asarray(column, dtype=float) for column in list(zip(*points))[:4])
            band = sems if spread == "sem" else stds
            (legend[str(name)],) = axis.plot(xs, means, marker="o", label=str(name), color=colors[name])
            axis.fill_between(xs, means - band, means + band, alpha=0.25, color=colors[name])
        if reference is not None:
            axis.axhline(reference, color="black", linestyle="--", linewidth=0.8)
        axis.set_title(panel_title.format(horizon))
        axis.set_xlabel(xlabel or x)
        axis.set_ylabel(ylabel or "test error" + (" (raw units)" if value.startswith("raw") else " (normalized)"))
        if log_x:
            axis.set_xscale("log")
            ticks = sorted({row[x] for row in rows})
            axis.set_xticks(ticks, [f"{tick:g}" for tick in ticks])
            axis.minorticks_off()
        axis.grid(alpha=0.3)
    labels = [str(name) for name in names if str(name) in legend]
    figure.legend(
        [legend[label] for label in labels], labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="small"
    )  # one legend, beside the panels
    if title:
        figure.suptitle(title)
    return _save(figure, path)


def plot_bars(
    rows: Sequence[dict[str, Any]], path: str | Path, x: str, group: str, value: str, ylabel: str = "", title: str = ""
) -> Path:
    """One group of bars per ``x`` value, one bar per ``group`` value: mean over seeds, one standard error as error bar."""
    stats = seed_statistics(rows, (x, group), value)
    xs = sorted({key[0] for key in stats}, key=_order)
    names = sorted({key[1] for key in stats}, key=_order)
    figure, axes = _panels(1)
    width = 0.8 / max(len(names), 1)
    for offset, name in enumerate(names):
        cells = [stats.get((x_value, name), (np.nan, 0.0, 0.0, 0)) for x_value in xs]
        positions = np.arange(len(xs)) + (offset - (len(names) - 1) / 2) * width
        axes[0].bar(
            positions, [cell[0] for cell in cells], width, yerr=[cell[2] for cell in cells], capsize=3, label=str(name)
        )
    axes[0].set_xticks(np.arange(len(xs)), [f"{x}={x_value}" for x_value in xs])
    axes[0].set_ylabel(ylabel or value)
    axes[0].grid(alpha=0.3, axis="y")
    axes[0].legend()
    if title:
        axes[0].set_title(title)
    return _save(figure, path)


def markdown_table(
    rows: Sequence[dict[str, Any]], row_keys: Sequence[str], column: str, value: str = "error", digits: int = 4
) -> str:
    """
    A Markdown table of ``mean ± standard error`` over seeds: one line per ``row_keys`` group, one column per
    value of ``column``.
    """
    stats = seed_statistics(rows, (*row_keys, column), value)
    columns = sorted({key[-1] for key in stats}, key=_order)
    groups = sorted({key[:-1] for key in stats}, key=lambda key: tuple(_order(part) for part in key))
    lines = [
        "| " + " | ".join([*row_keys, *(f"{column}={c}" for c in columns)]) + " |",
        "|" + "---|" * (len(row_keys) + len(columns)),
    ]
    for group in groups:
        cells = [
            f"{stats[(*group, c)][0]:.{digits}g} ± {stats[(*group, c)][2]:.1g}" if (*group, c) in stats else ""
            for c in columns
        ]
        lines.append("| " + " | ".join([*(str(part) for part in group), *cells]) + " |")
    return "\n".join(lines)


def plot_sensitivity_maps(matrices: dict[str, np.ndarray], path: str | Path, obs_dim: int, title: str = "") -> Path:
    """
    One heat map per trainer, side by side, on one shared log colour scale (see
    :func:`sb3_invariant_mbrl.sensitivity.draw_sensitivity`).
    """
    from sb3_invariant_mbrl.sensitivity import color_limits, draw_sensitivity

    figure, axes = _panels(len(matrices))
    limits = color_limits(*matrices.values())
    image = None
    for axis, (label, matrix) in zip(axes, matrices.items()):
        image = draw_sensitivity(axis, matrix, obs_dim, title=label, limits=limits)
    figure.colorbar(image, ax=axes[-1], label="mean |d y_i / d u_j|")
    if title:
        figure.suptitle(title)
    return _save(figure, path)


def plot_joint_bars(
    sums: dict[str, dict[str, float]], path: str | Path, groups: dict[str, Sequence[str]] | None = None, title: str = ""
) -> Path:
    """
    Horizontal bars of one predicted variable's summed sensitivity to each joint (rows) for each trainer (bars
    side by side); joint names in ``groups`` (e.g. the paper's masking schemes) are marked after their name.
    """
    labels = list(sums)
    names = list(next(iter(sums.values())))
    marks = {name: f" [{group}]" for group, members in (groups or {}).items() for name in members}
    figure, axes = _panels(1)
    figure.set_size_inches(6.5, 0.28 * len(names) + 1.5)
    height = 0.8 / max(len(labels), 1)
    for offset, label in enumerate(labels):
        positions = np.arange(len(names)) + (offset - (len(labels) - 1) / 2) * height
        axes[0].barh(positions, [sums[label][name] for name in names], height, label=label)
    axes[0].set_yticks(np.arange(len(names)), [name + marks.get(name, "") for name in names], fontsize="small")
    axes[0].invert_yaxis()
    axes[0].set_xscale("log")
    axes[0].set_xlabel("summed mean |d prediction / d input| over the joint's inputs")
    axes[0].grid(alpha=0.3, axis="x")
    axes[0].legend()
    if title:
        axes[0].set_title(title)
    return _save(figure, path)
