"""
The report of issue 39's evidence (``python -m benchmarks.evidence report``): from the stamped records of one library
set, per env and over envs, each agent's IQM with its 95% interval on both metrics, the probabilities of improvement
that the decisions read, the decisions themselves, and three figures (learning curves, intervals, performance
profiles). Written to ``benchmarks/results/evidence.md``; the bootstrap estimates are cached beside it
(:mod:`benchmarks.interval_estimates`).
"""

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import evidence_plan as plan
from benchmarks.interval_estimates import BOOTSTRAP_SEED, Estimate, IntervalCache, seeded_bootstrap
from benchmarks.records import load_records
from sb3_invariant_mbrl.files import write_atomically

CACHE = plan.RESULTS / "evidence" / "intervals.json"
#: The figures' file names, in the results folder.
CURVES_FIGURE, INTERVALS_FIGURE, PROFILE_FIGURE = (
    "evidence_curves_figure.png",
    "evidence_figure.png",
    "evidence_profile_figure.png",
)
LOCK_FILE = plan.RESULTS.parents[1] / "requirements" / "lock.txt"
METRICS = {"auc": "area under the curve (mean return at 25k..50k)", "final": "return at 50k"}
#: The comparisons the report shows: (X, Y) for P(X > Y); the decisions read the marked ones.
COMPARISONS = [
    ("SACSVG-H3", "SAC"),
    ("InvariantSACSVG-H3", "SAC"),
    ("InvariantSACSVG-H3", "SACSVG-H3"),
    ("InvariantSACSVG-H3", "InvariantSACSVG-H3-w0"),
    ("InvariantSACSVG-H3-w0", "SACSVG-H3"),
    ("SACSVG-H3", "SACSVG-H3-no-trust"),
]
#: Resamples of the figures' intervals (per checkpoint of the curves, per threshold of the profiles).
CURVE_REPS = 2000
#: Fewer runs than this in a cell: its interval is not shown.
MIN_RUNS = 3


def score(record: dict[str, Any], metric: str) -> float:
    """A run's score: its ``"auc"`` or its ``"final"`` return."""
    return float(record["auc"] if metric == "auc" else record["returns"][-1])


def library_set_of(record: dict[str, Any]) -> str:
    return record.get("machine", {}).get("library_set", "unstamped")


def chosen_set(records: list[dict[str, Any]]) -> str | None:
    """The library set with the most learning records (the report reads that set alone); None without records."""
    counts = Counter(library_set_of(record) for record in records)
    return counts.most_common(1)[0][0] if counts else None


class Evidence:
    """
    The records of one library set, by (agent, env): seed -> record.

    :param records: The learning records (any sets); those of ``library_set`` are kept.
    :param random_records: The random-policy records, by env.
    """

    def __init__(
        self, records: list[dict[str, Any]], random_records: dict[str, dict[str, Any]], library_set: str | None
    ) -> None:
        self.library_set = library_set
        self.excluded = Counter(library_set_of(r) for r in records if library_set_of(r) != library_set)
        kept = [r for r in records if library_set_of(r) == library_set]
        self.records = kept
        self.runs: dict[tuple[str, str], dict[int, dict[str, Any]]] = {}
        for record in kept:
            self.runs.setdefault((record["algorithm"], record["env"]), {})[int(record["seed"])] = record
        self.random = {env: float(r["mean_return"]) for env, r in random_records.items()}

    def seeds(self, agent: str, env_id: str) -> set[int]:
        return set(self.runs.get((agent, env_id), {}))

    def common_seeds(self, agents: list[str], envs: list[str]) -> list[int]:
        """The seeds recorded for every one of ``agents`` on every one of ``envs``."""
        sets = [self.seeds(agent, env_id) for agent in agents for env_id in envs]
        return sorted(set.intersection(*sets)) if sets else []

    def scores(self, agent: str, env_id: str, metric: str, seeds: list[int] | None = None) -> np.ndarray:
        runs = self.runs.get((agent, env_id), {})
        return np.array([score(runs[seed], metric) for seed in (sorted(runs) if seeds is None else seeds)])

    def reference(self, env_id: str, metric: str) -> float | None:
        """SAC's mean ``metric`` on ``env_id`` in this set: the normalised score's 1 (None before SAC has a run)."""
        sac = self.scores("SAC", env_id, metric)
        return float(sac.mean()) if sac.size else None

    def normalised(self, agent: str, envs: list[str], metric: str, seeds: list[int]) -> np.ndarray | None:
        """``(runs, envs)``: (score - random) / (SAC - random) per env; None while an env lacks its references."""
        columns = []
        for env_id in envs:
            reference, zero = self.reference(env_id, metric), self.random.get(env_id)
            if reference is None or zero is None or reference == zero:
                return None
            columns.append((self.scores(agent, env_id, metric, seeds) - zero) / (reference - zero))
        return np.stack(columns, axis=1)


def load_evidence(runs: Path = plan.RUNS, random_runs: Path = plan.RANDOM_RUNS) -> Evidence:
    records = load_records(runs)
    random_records = {r["env"]: r for r in load_records(random_runs)}
    return Evidence(records, random_records, chosen_set(records))


def interval_text(estimate: Estimate | None, digits: int = 1) -> str:
    if estimate is None:
        return "-"
    return f"{estimate.value:.{digits}f} [{estimate.low:.{digits}f}, {estimate.high:.{digits}f}]"


def env_estimate(data: Evidence, cache: IntervalCache, agent: str, env_id: str, metric: str) -> Estimate | None:
    scores = data.scores(agent, env_id, metric)
    return cache.iqm(scores[:, None]) if scores.size >= MIN_RUNS else None


def env_cell(data: Evidence, cache: IntervalCache, agent: str, env_id: str, metric: str) -> str:
    """``IQM [low, high] (runs)``; below :data:`MIN_RUNS` runs, their mean without an interval."""
    scores = data.scores(agent, env_id, metric)
    if 0 < scores.size < MIN_RUNS:
        return f"{scores.mean():.1f} ({scores.size}, no interval)"
    return f"{interval_text(env_estimate(data, cache, agent, env_id, metric))} ({scores.size})"


def aggregate_estimate(data: Evidence, cache: IntervalCache, agent: str, envs: list[str], metric: str) -> Estimate | None:
    seeds = data.common_seeds([agent, "SAC"], envs)
    scores = data.normalised(agent, envs, metric, seeds) if len(seeds) >= MIN_RUNS else None
    return cache.iqm(scores) if scores is not None else None


def improvement(
    data: Evidence, cache: IntervalCache, x: str, y: str, envs: list[str], metric: str = "auc"
) -> tuple[Estimate | None, int]:
    """P(X > Y) on ``envs`` (rliable's, averaged over envs) over the seeds both have on all of them, and that count."""
    seeds = data.common_seeds([x, y], envs)
    if len(seeds) < MIN_RUNS:
        return None, len(seeds)
    columns = [np.stack([data.scores(agent, env_id, metric, seeds) for env_id in envs], axis=1) for agent in (x, y)]
    return cache.improvement(*columns), len(seeds)


def score_table(data: Evidence, cache: IntervalCache, metric: str, envs: list[str], agents: list[str]) -> list[str]:
    lines = [
        f"| agent | {' | '.join(envs)} | all envs, normalised |",
        "|---|" + "---|" * (len(envs) + 1),
    ]
    for agent in agents:
        cells = [env_cell(data, cache, agent, env_id, metric) for env_id in envs]
        overall = interval_text(aggregate_estimate(data, cache, agent, envs, metric), 2)
        lines.append(f"| {agent} | {' | '.join(cells)} | {overall} |")
    return lines


def verdict(estimate: Estimate | None, x: str, y: str, runs: int) -> str:
    if estimate is None:
        return "too few runs"
    if estimate.above(0.5):
        return f"{x} better"
    if estimate.below(0.5):
        return f"{y} better"
    return f"{runs} seeds cannot tell"


def improvement_table(data: Evidence, cache: IntervalCache, envs: list[str], metric: str = "auc") -> list[str]:
    lines = [
        f"| P(X > Y), {metric} | {' | '.join(envs)} | all envs | verdict (all envs) |",
        "|---|" + "---|" * (len(envs) + 2),
    ]
    for x, y in COMPARISONS:
        cells = []
        for env_id in envs:
            estimate, runs = improvement(data, cache, x, y, [env_id], metric)
            cells.append(f"{interval_text(estimate, 2)} ({runs})")
        overall, runs = improvement(data, cache, x, y, envs, metric)
        lines.append(
            f"| {x} > {y} | {' | '.join(cells)} | {interval_text(overall, 2)} ({runs}) | {verdict(overall, x, y, runs)} |"
        )
    return lines


def thinnest(data: Evidence, agents: list[str], envs: list[str]) -> int:
    return min(len(data.seeds(agent, env_id)) for agent in agents for env_id in envs)


def lead_verdict(lead: Estimate, term: Estimate, second: Estimate) -> str:
    """:data:`benchmarks.plan.LEAD_RULE` on P(Inv > SACSVG-H3), P(Inv > Inv-w0) and P(Inv-w0 > SACSVG-H3)."""
    if not lead.above(0.5):
        return "No lead at 10 seeds"
    if term.above(0.5):
        return "The lead is real and comes from the invariance term"
    if second.above(0.5):
        return "The lead is real and comes from the second model and the trainer's other parts"
    return "The lead is real; 10 seeds cannot say where it comes from"


def lead_answer(data: Evidence, cache: IntervalCache, envs: list[str]) -> str:
    """The answer :data:`benchmarks.plan.LEAD_RULE` gives on the records, with its numbers."""
    agents = ["SACSVG-H3", "InvariantSACSVG-H3", "InvariantSACSVG-H3-w0"]
    runs = thinnest(data, agents, envs)
    lead, _ = improvement(data, cache, "InvariantSACSVG-H3", "SACSVG-H3", envs)
    term, _ = improvement(data, cache, "InvariantSACSVG-H3", "InvariantSACSVG-H3-w0", envs)
    second, _ = improvement(data, cache, "InvariantSACSVG-H3-w0", "SACSVG-H3", envs)
    numbers = (
        f"P(Inv > SACSVG-H3) {interval_text(lead, 2)}, P(Inv > Inv-w0) {interval_text(term, 2)}, "
        f"P(Inv-w0 > SACSVG-H3) {interval_text(second, 2)}"
    )
    if runs < len(plan.SEEDS) or lead is None or term is None or second is None:
        return f"**Not decided yet**: {runs} of {len(plan.SEEDS)} seeds in the thinnest cell ({numbers})."
    return f"**{lead_verdict(lead, term, second)}**: {numbers}."


def trust_answer(data: Evidence, cache: IntervalCache, envs: list[str]) -> str:
    """The answer :data:`benchmarks.plan.TRUST_RULE` gives on the records."""
    runs = thinnest(data, ["SACSVG-H3", "SACSVG-H3-no-trust"], envs)
    estimate, _ = improvement(data, cache, "SACSVG-H3", "SACSVG-H3-no-trust", envs)
    numbers = f"P(SACSVG-H3 with in_range > without) {interval_text(estimate, 2)}"
    if runs < len(plan.SEEDS) or estimate is None:
        return f"**Not decided yet**: {runs} of {len(plan.SEEDS)} seeds in the thinnest cell ({numbers})."
    if estimate.above(0.5):
        return f"**in_range stays the default**: {numbers}."
    return f"**The default becomes None** (SAC-SVG's literal expansion): {numbers}."


def causal_answer(data: Evidence, cache: IntervalCache) -> str:
    """The answer :data:`benchmarks.plan.CAUSAL_RULE` gives on the records, with its numbers."""
    envs, seeds = plan.CAUSAL_ENVS, len(plan.SEEDS)
    runs = thinnest(data, ["SACSVG-H3", "SACSVG-H3-causal"], envs)
    iqm = {
        (agent, env_id): env_estimate(data, cache, agent, env_id, "auc")
        for agent in ("SACSVG-H3", "SACSVG-H3-causal")
        for env_id in envs
    }
    numbers = ", ".join(
        f"{env_id} IQM {interval_text(iqm[('SACSVG-H3-causal', env_id)])} against {interval_text(iqm[('SACSVG-H3', env_id)])}"
        for env_id in envs
    )
    if runs < seeds or any(estimate is None for estimate in iqm.values()):
        return f"**Not decided yet**: {runs} of {seeds} seeds in the thinnest cell ({numbers})."
    missed = [env_id for env_id in envs if iqm[("SACSVG-H3-causal", env_id)].value < iqm[("SACSVG-H3", env_id)].value]
    if missed:
        return f"**Target missed** on {', '.join(missed)}: {numbers}; InvariantSACSVG keeps the invariant trainer."
    lead, _ = improvement(data, cache, "SACSVG-H3-causal", "InvariantSACSVG-H3", envs)
    over = f"P(SACSVG-H3-causal > InvariantSACSVG-H3) {interval_text(lead, 2)}"
    if lead is not None and lead.above(0.5):
        return f"**Target met; the causal model becomes InvariantSACSVG's default trainer**: {numbers}; {over}."
    return f"**Target met; InvariantSACSVG keeps the invariant trainer**: {numbers}; {over}."


def causal_lines(data: Evidence, cache: IntervalCache) -> list[str]:
    """Issue 40's section: the factored world models against SACSVG-H3 (MLE), and the rule's answer."""
    envs, agents = plan.CAUSAL_ENVS, ["SACSVG-H3", *plan.CAUSAL_AGENTS]
    recorded = sum(len(data.seeds(agent, env_id)) for agent in plan.CAUSAL_AGENTS for env_id in envs)
    lines = [
        "## The causal world model in learning (issue 40)",
        "",
        f"{recorded} of {len(plan.CAUSAL_AGENTS) * len(envs) * len(plan.SEEDS)} planned runs are recorded "
        f"(`run --agents {' '.join(plan.CAUSAL_AGENTS)} --envs {' '.join(envs)}`). Area under the curve:",
        "",
        *score_table(data, cache, "auc", envs, agents),
        "",
        f"| P(X > Y), auc | {' | '.join(envs)} | both envs |",
        "|---|" + "---|" * (len(envs) + 1),
    ]
    for x, y in [(agent, "SACSVG-H3") for agent in plan.CAUSAL_AGENTS] + [("SACSVG-H3-causal", "InvariantSACSVG-H3")]:
        cells = [
            f"{interval_text(estimate, 2)} ({runs})" for estimate, runs in (improvement(data, cache, x, y, [e]) for e in envs)
        ]
        overall, runs = improvement(data, cache, x, y, envs)
        lines.append(f"| {x} > {y} | {' | '.join(cells)} | {interval_text(overall, 2)} ({runs}) |")
    return lines + ["", f"- Rule (causal): {plan.CAUSAL_RULE}", f"- Answer: {causal_answer(data, cache)}"]


def locked_versions(lock: Path = LOCK_FILE) -> dict[str, str]:
    """``requirements/lock.txt``'s pins, by normalised distribution name."""
    pins = {}
    for line in lock.read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            name, version = line.split("==", 1)
            pins[name.strip().lower().replace("-", "_")] = version.strip()
    return pins


def set_lines(data: Evidence) -> list[str]:
    if not data.records:
        return ["No learning record yet."]
    stamp = data.records[0]["machine"]
    versions = ", ".join(f"{name} {version}" for name, version in stamp["versions"].items())
    pins = locked_versions()
    matches = all(pins.get(name.lower()) == version for name, version in stamp["versions"].items() if version)
    commits = sorted({record["machine"]["commit"] for record in data.records})
    cpus = sorted({record["machine"]["cpu"] for record in data.records})
    lines = [
        f"Library set **{data.library_set}**: Python {stamp['python']}, {versions}"
        + (" (`requirements/lock.txt`; `LOCKED=1 bash scripts/install.sh` installs it)." if matches else "."),
        f"{len(data.records)} learning records; code commit {', '.join(commits)}; CPU {', '.join(cpus)}.",
    ]
    if data.excluded:
        others = ", ".join(f"{count} of {name}" for name, count in sorted(data.excluded.items()))
        lines.append(f"Left out, from other library sets: {others} (a ratio or difference compares one set only).")
    return lines


def plot_figures(
    data: Evidence, cache: IntervalCache, envs: list[str], agents: list[str], folder: Path, reps: int = CURVE_REPS
) -> None:
    """
    The learning curves (IQM per checkpoint, 95% interval), the intervals and the profiles, into ``folder``.

    :param reps: Resamples of the curves' and the profiles' intervals.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from rliable import library, plot_utils

    colors = dict(zip(agents, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    figure, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.8), squeeze=False)
    for axis, env_id in zip(axes[0], envs):
        for agent in agents:
            runs = data.runs.get((agent, env_id), {})
            if len(runs) < MIN_RUNS:
                continue
            curves = np.array([runs[seed]["returns"] for seed in sorted(runs)])
            steps = np.array(next(iter(runs.values()))["checkpoints"]) / 1000
            estimates = [cache.iqm(curves[:, [index]], reps=reps) for index in range(curves.shape[1])]
            axis.plot(steps, [e.value for e in estimates], label=f"{agent} ({len(runs)})", color=colors[agent])
            axis.fill_between(steps, [e.low for e in estimates], [e.high for e in estimates], alpha=0.2, color=colors[agent])
        axis.set(title=env_id, xlabel="env steps (thousands)", ylabel="IQM return (10 episodes)")
        axis.legend(fontsize=7)
    figure.suptitle(f"Evaluation return, IQM over seeds with 95% bootstrap interval ({data.library_set})")
    figure.tight_layout()
    figure.savefig(folder / CURVES_FIGURE, dpi=110)
    plt.close(figure)

    figure, axes = plt.subplots(1, len(envs) + 1, figsize=(4 * (len(envs) + 1), 3.2), squeeze=False)
    panels = [(env_id, lambda agent, env_id=env_id: env_estimate(data, cache, agent, env_id, "auc")) for env_id in envs]
    panels.append(("all envs, normalised", lambda agent: aggregate_estimate(data, cache, agent, envs, "auc")))
    for axis, (title, estimate_of) in zip(axes[0], panels):
        for row, agent in enumerate(agents):
            estimate = estimate_of(agent)
            if estimate is not None:
                axis.errorbar(
                    estimate.value,
                    row,
                    xerr=[[estimate.value - estimate.low], [estimate.high - estimate.value]],
                    fmt="o",
                    color=colors[agent],
                    capsize=4,
                )
        axis.set(title=title, yticks=range(len(agents)), ylim=(-0.5, len(agents) - 0.5), xlabel="IQM of the AUC")
        axis.set_yticklabels(agents if axis is axes[0][0] else [])
        axis.invert_yaxis()
    figure.tight_layout()
    figure.savefig(folder / INTERVALS_FIGURE, dpi=110)
    plt.close(figure)

    seeds = data.common_seeds(agents, envs)
    if len(seeds) >= MIN_RUNS:
        scores = {agent: data.normalised(agent, envs, "auc", seeds) for agent in agents}
        if all(value is not None for value in scores.values()):
            taus = np.linspace(-0.5, 3.0, 141)
            with seeded_bootstrap(BOOTSTRAP_SEED):
                profiles, profile_intervals = library.create_performance_profile(scores, taus, reps=reps)
            figure, axis = plt.subplots(figsize=(6.5, 4))
            plot_utils.plot_performance_profiles(
                profiles,
                taus,
                performance_profile_cis=profile_intervals,
                colors=colors,
                ax=axis,
                xlabel=r"normalised AUC score $\tau$ (SAC = 1)",
            )
            # one line per agent: plot_performance_profiles draws a line and a band each, so label the lines alone
            handles = [Line2D([0], [0], color=colors[agent]) for agent in agents]
            axis.legend(handles, agents, fontsize=8, loc="upper right")
            axis.set_title(f"Performance profiles over {len(envs)} envs x {len(seeds)} seeds")
            figure.tight_layout()
            figure.savefig(folder / PROFILE_FIGURE, dpi=110)
            plt.close(figure)


def write_report(
    data: Evidence | None = None,
    output: Path = plan.OUTPUT,
    cache: IntervalCache | None = None,
    figures: Path | None = plan.RESULTS,
    figure_reps: int = CURVE_REPS,
) -> str:
    """
    Build the report from the records (``data``; default: the committed ones), write it and return it.

    :param cache: The bootstrap estimates (default: those cached in :data:`CACHE`, saved back with what this used).
    :param figures: The folder of the figures; None draws none.
    :param figure_reps: Resamples of the figures' intervals.
    """
    data = load_evidence() if data is None else data
    cache = IntervalCache(CACHE) if cache is None else cache
    envs, agents = plan.ENVS, list(plan.AGENTS)
    planned = len(agents) * len(envs) * len(plan.SEEDS)
    lines = [
        "# Learning evidence: 10 seeds, rliable's statistics (issue 39)",
        "",
        "Rebuilt by `python -m benchmarks.evidence report` from the records in `benchmarks/results/evidence/`; the runs "
        "by `OMP_NUM_THREADS=1 python -m benchmarks.evidence run` (resumable; two processes split the runs).",
        f"{sum(record['algorithm'] in plan.AGENTS for record in data.records)} of {planned} planned runs are recorded.",
        "",
        *set_lines(data),
        "",
        "## Protocol",
        "",
        "50k steps, the CPU-sized configuration (SAC 2 x 128 with SB3's learning rate and batch 256; the model-based "
        'agents `preset="cpu"` with today\'s defaults, the `in_range` trust rule). Every 5k steps, 10 deterministic '
        "episodes on a separate evaluation env seeded `10000 + seed`. " + plan.METRIC_RULE,
        "",
        "Each cell is IQM [95% interval] (runs); the last column aggregates the envs on normalised scores (SAC = 1, the "
        f"random policy = 0; random returns: {', '.join(f'{e} {v:.1f}' for e, v in sorted(data.random.items()))}).",
    ]
    for metric, title in METRICS.items():
        lines += ["", f"## {title.capitalize()}", "", *score_table(data, cache, metric, envs, agents)]
    lines += [
        "",
        "## Probability of improvement (area under the curve)",
        "",
        "P(X > Y): the chance that a run of X scores above a run of Y on the same env, averaged over envs, with its "
        "95% interval (runs are the seeds both agents have on every env in question). Above 0.5 with the whole "
        "interval: X is better; an interval across 0.5: these seeds cannot tell.",
        "",
        *improvement_table(data, cache, envs),
        "",
        "## The two questions, by the rules written before the runs",
        "",
        f"- Rule (lead): {plan.LEAD_RULE}",
        f"- Answer: {lead_answer(data, cache, envs)}",
        f"- Rule (trust): {plan.TRUST_RULE}",
        f"- Answer: {trust_answer(data, cache, envs)}",
        "",
        "Figures: `evidence_curves_figure.png` (learning curves), `evidence_figure.png` (the AUC intervals), "
        "`evidence_profile_figure.png` (performance profiles of the normalised AUC).",
        "",
        *causal_lines(data, cache),
    ]
    if figures is not None:
        plot_figures(data, cache, envs, agents, figures, figure_reps)
    cache.save()
    text = "\n".join(lines) + "\n"
    write_atomically(output, text)
    return text
