"""The Figure 3 experiment: MLE vs invariant estimate of one transition probability, and Algorithm 1."""

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from tqdm import tqdm

from sb3_invariant_mbrl.tabular import estimators, planning
from sb3_invariant_mbrl.tabular.icp import MDP_ALPHA, find_parents
from sb3_invariant_mbrl.tabular.mdp import InterventionPolicy, LinearMDP, Transitions, collect_environments, make_environments

if TYPE_CHECKING:
    from matplotlib.figure import Figure

ESTIMATORS = ("MLE", "invariant")
COLORS = {"MLE": "tab:blue", "invariant": "tab:orange"}


@dataclass
class ExperimentConfig:
    """
    Settings of the Figure 3 experiment.

    :param seeds: Number of random seeds (seed ``k`` seeds ``numpy.random.default_rng(k)``).
    :param max_samples: Largest number of transitions per environment.
    :param min_samples: Smallest number of transitions per environment on the curves.
    :param n_points: Number of log-spaced sample sizes on the curves.
    :param icp_samples: Transitions per environment given to ICP (the paper: about 1000). ICP runs
        once per seed on the start of the buffer; the curves then vary only what the estimators count.
    :param alpha: Level of ICP's tests.
    :param parents: ``"icp"`` (Algorithm 1) or ``"true"`` (the known parents, as an oracle).
    :param unseen: Estimators' prediction for unseen inputs (``"stay"`` or ``"uniform"``).
    :param query: The plotted transition. With the default noise,
        ``P(x' = (1, 0, -1) | x = (0, 0, 0), a = 0) = 0.2 * 0.6 * 0.2 = 0.024``, the paper's
        "about 0.02"; ``(0, 0, 0)`` is visited by every policy, at different rates.
    :param gamma: Discount factor of the planning problem.
    :param goal: Centre of the rewarded region.
    :param goal_radius: Half-width (max-norm) of the rewarded region.
    :param gap_weights: States the value gap averages over: ``"initial"`` (the start states of the
        data-collecting policies) or ``"uniform"`` (all states, most of them never visited).
    :param table_sizes: Sample sizes of the summary table, each in ``[1, max_samples]`` (default: powers of
        ten from 100, and ``max_samples``).
    :param plan: Whether to run the planning part (Algorithm 1 and the MLE baseline).
    :param mdp: The MDP.
    :param policies: The data-collecting policies (default: :func:`make_environments`).
    """

    seeds: int = 10
    max_samples: int = 300_000
    min_samples: int = 10
    n_points: int = 30
    icp_samples: int = 1000
    alpha: float = MDP_ALPHA
    parents: str = "icp"
    unseen: str = "stay"
    query: estimators.TransitionQuery = estimators.TransitionQuery((0, 0, 0), 0, (1, 0, -1))
    gamma: float = 0.9
    goal: tuple[int, ...] = (3, 3, 3)
    goal_radius: int = 1
    gap_weights: str = "initial"
    table_sizes: tuple[int, ...] | None = None
    plan: bool = True
    mdp: LinearMDP = field(default_factory=LinearMDP)
    policies: tuple[InterventionPolicy, ...] | None = None

    def __post_init__(self) -> None:
        if self.parents not in ("icp", "true"):
            raise ValueError(f"parents must be 'icp' or 'true', not {self.parents!r}")
        if self.gap_weights not in ("initial", "uniform"):
            raise ValueError(f"gap_weights must be 'initial' or 'uniform', not {self.gap_weights!r}")
        if self.unseen not in estimators.UNSEEN_RULES:
            raise ValueError(f"unseen must be one of {estimators.UNSEEN_RULES}, not {self.unseen!r}")
        if self.seeds < 1 or self.n_points < 1:
            raise ValueError(f"need seeds >= 1 and n_points >= 1, got {self.seeds} and {self.n_points}")
        if not 1 <= self.min_samples <= self.max_samples:
            raise ValueError(f"need 1 <= min_samples <= max_samples, got {self.min_samples} and {self.max_samples}")
        if self.icp_samples < 2:
            raise ValueError(
                f"icp_samples must be at least 2 (ICP's tests need 2 samples per environment), got {self.icp_samples}"
            )
        # alpha is ICP's level, gamma the discount: both strictly inside (0, 1); NaN fails too.
        for name, value in (("alpha", self.alpha), ("gamma", self.gamma)):
            if not 0 < value < 1:
                raise ValueError(f"{name} must lie strictly between 0 and 1, got {value}")
        if self.table_sizes is not None:
            outside = [n for n in self.table_sizes if not 1 <= n <= self.max_samples]
            if outside or not self.table_sizes:
                raise ValueError(
                    f"table sizes must be one or more sizes in [1, max_samples={self.max_samples}], got "
                    f"{list(self.table_sizes)}"
                )
        if self.policies is None:
            self.policies = tuple(make_environments(self.mdp))

    def summary_sizes(self) -> list[int]:
        """Sample sizes (per environment) of the summary table."""
        if self.table_sizes is not None:
            return sorted({int(n) for n in self.table_sizes})
        powers = [10**k for k in range(2, 12) if 10**k < self.max_samples]
        return powers + [self.max_samples]

    def curve_sizes(self) -> list[int]:
        """Sample sizes (per environment) of the curves, including the summary table's."""
        grid = np.geomspace(self.min_samples, self.max_samples, self.n_points).round().astype(int)
        return sorted(set(grid.tolist()) | set(self.summary_sizes()))


@dataclass
class ExperimentResult:
    """
    Everything :func:`run_experiment` measured.

    :param config: The settings.
    :param truth: True probability of the plotted transition.
    :param curves: One row per seed, environment, sample size and estimator: the estimate.
    :param gaps: One row per seed, sample size and estimator: the value gap of the planned policy.
    :param parents: Parent sets found by ICP in each seed.
    :param icp_recovered: Whether ICP found exactly the true parents of every variable, per seed.
    :param optimal_return: Expected optimal value over the states the gap averages over.
    """

    config: ExperimentConfig
    truth: float
    curves: pd.DataFrame
    gaps: pd.DataFrame
    parents: list[list[set[int] | None]]
    icp_recovered: list[bool]
    optimal_return: float

    def summary(self) -> pd.DataFrame:
        """
        Mean and standard error over seeds of each curve point.

        :return: Columns ``env, n_samples, estimator, mean, sem, truth``.
        """
        grouped = self.curves.groupby(["env", "n_samples", "estimator"])["estimate"]
        table = grouped.agg(mean="mean", sem="sem").reset_index()
        table["sem"] = table["sem"].fillna(0.0)
        table["truth"] = self.truth
        return table

    def table(self) -> pd.DataFrame:
        """
        Per summary size: mean absolute error of each estimator (over seeds and environments) and
        mean value gap of the policy planned on each estimate (over seeds).

        :return: One row per summary size.
        """
        sizes = self.config.summary_sizes()
        curves = self.curves[self.curves["n_samples"].isin(sizes)].assign(error=lambda df: (df["estimate"] - self.truth).abs())
        mae = curves.pivot_table(index="n_samples", columns="estimator", values="error", aggfunc="mean")
        out = pd.DataFrame({"samples per env": sizes})
        for name in ESTIMATORS:
            out[f"MAE {name}"] = mae.loc[sizes, name].to_numpy()
        if len(self.gaps):
            gaps = self.gaps.pivot_table(index="n_samples", columns="estimator", values="gap", aggfunc="mean")
            for name in ESTIMATORS:
                out[f"value gap {name}"] = gaps.loc[sizes, name].to_numpy()
        return out


def _curve_rows(
    config: ExperimentConfig, seed: int, batches: Sequence[Transitions], parents: Sequence[set[int]]
) -> list[dict]:
    # Both estimates of the query transition, on growing prefixes of each environment's data.
    kwargs = dict(sizes=config.curve_sizes(), unseen=config.unseen)
    rows = []
    for env, batch in enumerate(batches):
        curves = {
            "MLE": estimators.mle_estimates(config.mdp, batch, config.query, **kwargs),
            "invariant": estimators.invariant_estimates(config.mdp, batch, config.query, parents, **kwargs),
        }
        for name, values in curves.items():
            rows += [
                {"seed": seed, "env": env, "n_samples": n, "estimator": name, "estimate": v}
                for n, v in zip(kwargs["sizes"], values)
            ]
    return rows


def _gap_rows(
    config: ExperimentConfig,
    seed: int,
    batches: Sequence[Transitions],
    parents: Sequence[set[int]],
    setup: tuple[estimators.ProductModel, np.ndarray, np.ndarray, np.ndarray | None],
) -> list[dict]:
    # Value gap of the policies planned on the MLE and on the invariant estimate of the pooled buffer.
    true_model, reward, optimal_values, weights = setup
    rows = []
    for n in config.summary_sizes():
        buffer = [b.head(n) for b in batches]
        mle_model = estimators.MLEModel(config.mdp, Transitions.concatenate(buffer), config.unseen)
        policies = {
            "MLE": planning.value_iteration(mle_model, reward, config.gamma)[1],
            "invariant": planning.linear_model_invariant_mbrl(
                config.mdp, buffer, reward, gamma=config.gamma, unseen=config.unseen, parents=parents
            ).policy,
        }
        for name, policy in policies.items():
            gap = planning.value_gap(true_model, reward, policy, optimal_values, config.gamma, weights)
            rows.append({"seed": seed, "n_samples": n, "estimator": name, "gap": gap})
    return rows


def run_experiment(config: ExperimentConfig, progress: bool = False) -> ExperimentResult:
    """
    Run the Figure 3 experiment (and, if ``config.plan``, Algorithm 1) for every seed.

    :param config: The settings.
    :param progress: Show a progress bar over the seeds.
    :return: The measurements.
    """
    mdp = config.mdp
    true_model = estimators.ProductModel.from_mdp(mdp)
    reward = planning.goal_reward(mdp, config.goal, config.goal_radius)
    optimal_values, _ = planning.value_iteration(true_model, reward, config.gamma)
    weights = planning.initial_state_distribution(mdp, config.policies) if config.gap_weights == "initial" else None
    optimal_return = float(np.mean(optimal_values) if weights is None else np.sum(weights * optimal_values))
    curve_rows: list[dict] = []
    gap_rows: list[dict] = []
    found, recovered = [], []
    for seed in tqdm(range(config.seeds), desc="seeds", disable=not progress):
        rng = np.random.default_rng(seed)
        batches = collect_environments(mdp, config.policies, max(config.max_samples, config.icp_samples), rng)
        estimates = [r.estimate for r in find_parents([b.head(config.icp_samples) for b in batches], config.alpha)]
        found.append(estimates)
        recovered.append(estimates == mdp.true_parents())
        parents = mdp.true_parents() if config.parents == "true" else estimators.resolve_parents(mdp, estimates)
        curve_rows += _curve_rows(config, seed, batches, parents)
        if config.plan:
            gap_rows += _gap_rows(config, seed, batches, parents, (true_model, reward, optimal_values, weights))
    truth = mdp.transition_prob(*config.query)
    gaps = pd.DataFrame(gap_rows, columns=["seed", "n_samples", "estimator", "gap"])
    return ExperimentResult(config, truth, pd.DataFrame(curve_rows), gaps, found, recovered, optimal_return)


def markdown_table(result: ExperimentResult) -> str:
    """
    The summary table in Markdown, with a caption line of what it measures.

    :param result: The measurements.
    :return: The table.
    """
    table = result.table()
    header = "| " + " | ".join(table.columns) + " |"
    rule = "|" + "|".join(["---:"] * len(table.columns)) + "|"
    lines = [header, rule]
    for _, row in table.iterrows():
        cells = [f"{int(row.iloc[0])}"] + [f"{v:.4f}" for v in row.iloc[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    cfg = result.config
    caption = (
        f"\nMAE: |estimate - truth| of P(x'={cfg.query.next_state} | x={cfg.query.state}, "
        f"a={cfg.query.action}) = {result.truth:.3f}, from one environment's data, mean over "
        f"{cfg.seeds} seeds x {len(cfg.policies)} environments. ICP ({cfg.icp_samples} samples/env, "
        f"alpha={cfg.alpha}) found the true parents in {sum(result.icp_recovered)}/{cfg.seeds} seeds."
    )
    if len(result.gaps):
        caption += (
            f" Value gap: V* - V(planned policy) under the true model, {cfg.gap_weights} start states, "
            f"buffer pooled over the environments, mean over seeds (optimal value {result.optimal_return:.3f})."
        )
    return "\n".join(lines) + "\n" + caption


def make_figure(result: ExperimentResult) -> "Figure":
    """
    Figure 3: the estimate against the number of samples, one panel per environment, mean and
    standard error over seeds, truth dashed.

    Built without ``pyplot``, so it neither needs nor changes a plotting backend.

    :param result: The measurements.
    :return: The figure.
    """
    from matplotlib.figure import Figure

    summary = result.summary()
    n_envs = summary["env"].nunique()
    fig = Figure(figsize=(4.2 * n_envs, 3.6))
    axes = fig.subplots(1, n_envs, sharey=True, squeeze=False)[0]
    for env, ax in enumerate(axes):
        for name in ESTIMATORS:
            part = summary[(summary["env"] == env) & (summary["estimator"] == name)]
            x, mean, sem = part["n_samples"], part["mean"], part["sem"]
            ax.plot(x, mean, color=COLORS[name], label=name)
            ax.fill_between(x, mean - sem, mean + sem, color=COLORS[name], alpha=0.25, linewidth=0)
        ax.axhline(result.truth, color="black", linestyle="--", label="true")
        ax.set_xscale("log")
        ax.set_xlabel("number of samples")
        ax.set_title(f"environment {env + 1} (intervenes on $x^{env + 1}$)")
    axes[0].set_ylabel("estimated transition probability")
    # Early MLE means can spike far above the truth (one hit in a few visits): clip the view.
    axes[0].set_ylim(0, 3 * result.truth)
    axes[0].legend(loc="upper right")
    fig.tight_layout()
    return fig


def save_results(result: ExperimentResult, output_dir: str) -> dict[str, str]:
    """
    Write the figure (PNG), its data (CSV), the value gaps (CSV) and the table (Markdown).

    :param result: The measurements.
    :param output_dir: Folder to write into (created if needed).
    :return: The written paths, by kind.
    """
    os.makedirs(output_dir, exist_ok=True)
    paths = {
        # The repository ignores benchmarks/results/**/*.png except *_figure.png, hence the suffix.
        "figure": os.path.join(output_dir, "estimates_figure.png"),
        "curves": os.path.join(output_dir, "estimates.csv"),
        "gaps": os.path.join(output_dir, "value_gaps.csv"),
        "table": os.path.join(output_dir, "table.md"),
    }
    make_figure(result).savefig(paths["figure"], dpi=120)
    result.summary().to_csv(paths["curves"], index=False)
    result.gaps.to_csv(paths["gaps"], index=False)
    with open(paths["table"], "w") as f:
        f.write(markdown_table(result) + "\n")
    return paths
