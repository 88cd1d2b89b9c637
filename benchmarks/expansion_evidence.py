"""
Issue 24's evidence: the model-based agents with and without a trust rule against SAC, and the rules that decide
which rule becomes the presets' default and which Humanoid observation the docs use (fixed before the runs).

- ``evidence``: 50k steps, seeds 0-2, the learning curves' CPU-sized configuration, on :data:`ENVS`: SAC, SACSVG-H3,
  InvariantSACSVG-H3 (its default trainer at the time: ``"invariant"``), each model-based agent also with each rule
  of :data:`RULES`. The runs go seed by seed, so that a partial run covers every cell. The Walker2d-v4 runs without a
  rule are the learning curves' own (``benchmarks/results/paper/curves_runs/``, the same configuration and
  evaluation): those recorded are used, the missing ones are run into that folder the same way.
- ``rerun``: once the default is chosen and is a rule, each model-based agent with it on :data:`RERUN_ENVS`
  (HalfCheetah-v4, Hopper-v4), 3 seeds, the same way; their runs without a rule are the learning curves'.
- ``control``: the agents of :data:`CONTROL_AGENTS` without a rule on :data:`CONTROL_ENVS`, 3 seeds, the same way,
  on the reruns' code and machine (information beside the reruns; no rule reads it).
- ``cost``: seconds per env step of each model-based agent with each rule against the same agent without one
  (:func:`sb3_invariant_mbrl.timing.time_training_steps`: expansion on in every timed step), interleaved repeats.
"""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.agents import run_one
from sb3_invariant_mbrl.summary import format_mean_sem, welch_difference

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "expansion"
CURVES_RUNS = RESULTS / "paper" / "curves_runs"
ENVS = ["HumanoidTruncatedObs-v4", "Walker2d-v4"]
#: Envs whose runs without a rule are the learning curves' records.
CURVE_ENVS = {"Walker2d-v4"}
SEEDS = [0, 1, 2]
CHECKPOINTS = [5000 * k for k in range(1, 11)]
EVAL_EPISODES = 5
RULES = ["disagreement", "in_range"]
BASE_AGENTS = ["SACSVG-H3", "InvariantSACSVG-H3"]
#: Row label -> the :data:`benchmarks.agents.AGENTS` name it trains.
AGENT_OF = {
    "SAC": "SAC-small",
    **{agent: f"{agent}-small" for agent in BASE_AGENTS},
    **{f"{agent}-{rule}": f"{agent}-{rule}-small" for agent in BASE_AGENTS for rule in RULES},
}
LABELS = list(AGENT_OF)
COST_TARGET = 1.2
COST_REPEATS, COST_STEPS = 3, 200

DEFAULT_RULE = (
    "For each trust rule r and each cell (env of ENVS, model-based agent), take the mean return at 50k over seeds 0-2 "
    "with r minus without r, with its 95% Welch interval. r is eligible when in no cell that interval lies wholly below "
    "0 and its cost per env step is at most 1.2x the same agent's without it on every env. The presets' default becomes "
    "the eligible rule with the highest mean over the cells of (difference / SAC's mean return on that env); if that "
    "mean is not above 0, the default stays None (no trust rule)."
)
HUMANOID_RULE = (
    "Humanoid's evidence runs on HumanoidTruncatedObs-v4 (MBPO's 45-d observation, which SAC-SVG and the paper report "
    "Humanoid on), SAC included. The zoo yml entries and the docs' Humanoid examples switch to it when, at 50k over "
    "seeds 0-2 with the defaults then, SACSVG-H3's mean return there is at or above SAC's."
)


def run_path(label: str, env_id: str, seed: int) -> Path:
    """A run's record: the learning curves' for the runs without a rule on :data:`CURVE_ENVS`, else ``evidence/``."""
    if env_id in CURVE_ENVS and label in ("SAC", *BASE_AGENTS):
        return CURVES_RUNS / f"{label}__{env_id}__{seed}.json"
    return RUNS / "evidence" / f"{label}__{env_id}__{seed}.json"


def evidence_record(label: str, env_id: str, seed: int) -> dict[str, Any]:
    return run_one(label, env_id, seed, CHECKPOINTS, EVAL_EPISODES, agent=AGENT_OF[label])


def planned_runs() -> list[tuple[str, str, int]]:
    """Every (label, env, seed), seed by seed."""
    return [(label, env_id, seed) for seed in SEEDS for env_id in ENVS for label in LABELS]


def returns_at_end(records: list[dict[str, Any]], label: str, env_id: str) -> list[float]:
    return [
        r["returns"][-1]
        for r in records
        if r["algorithm"] == label and r["env"] == env_id and r["checkpoints"][-1] == CHECKPOINTS[-1]
    ]


#: The checkpoints of the late-curve column: the last five (30k to 50k). Shown beside the return at 50k, which the
#: rules use, because one evaluation of 5 episodes swings by hundreds between checkpoints (Walker2d-v4's curves).
LATE_CHECKPOINTS = CHECKPOINTS[-5:]


def late_means(records: list[dict[str, Any]], label: str, env_id: str) -> list[float]:
    """Per seed run to 50k, the mean return over :data:`LATE_CHECKPOINTS` (information only: no rule reads it)."""
    return [
        float(np.mean([value for c, value in zip(r["checkpoints"], r["returns"]) if c in LATE_CHECKPOINTS]))
        for r in records
        if r["algorithm"] == label and r["env"] == env_id and r["checkpoints"][-1] == CHECKPOINTS[-1]
    ]


def first_reaching(record: dict[str, Any], target: float) -> int | None:
    """Index of the record's first checkpoint whose return reaches ``target`` (None: never)."""
    return next((i for i, value in enumerate(record["returns"]) if value >= target), None)


def minutes_to_reach(record: dict[str, Any], target: float) -> float | None:
    """
    Training minutes until the first checkpoint whose return reaches ``target`` (None: never), from the record's
    cumulative ``checkpoint_seconds`` (older records: its mean seconds per step times the steps).
    """
    seconds = record.get("checkpoint_seconds") or [record["seconds_per_step"] * c for c in record["checkpoints"]]
    index = first_reaching(record, target)
    return None if index is None else seconds[index] / 60


def steps_to_reach(record: dict[str, Any], target: float) -> int | None:
    """Env steps until the first checkpoint whose return reaches ``target`` (None: never): the minutes' twin that
    does not depend on the machine a run drew."""
    index = first_reaching(record, target)
    return None if index is None else int(record["checkpoints"][index])


def per_seed(
    found: list[dict[str, Any]],
    measure: Callable[[dict[str, Any], float], float | None],
    target: float | None,
    fmt: str,
    scale: float = 1.0,
) -> str:
    """One table cell: ``measure(record, target) * scale`` per record in ``fmt`` ("never": None; "-": no target)."""
    if target is None:
        return "-"
    return ", ".join("never" if (value := measure(r, target)) is None else fmt.format(value * scale) for r in found)


def rule_differences(
    records: list[dict[str, Any]], rule: str, envs: list[str] = ENVS, min_seeds: int = 2
) -> dict[tuple[str, str], tuple[float, float, float] | None]:
    """
    Per (env of ``envs``, agent): with ``rule`` minus without, at 50k (difference, Welch 95% low, high); None below
    ``min_seeds`` seeds each.
    """
    cells: dict[tuple[str, str], tuple[float, float, float] | None] = {}
    for env_id in envs:
        for agent in BASE_AGENTS:
            ours, base = returns_at_end(records, f"{agent}-{rule}", env_id), returns_at_end(records, agent, env_id)
            cells[(env_id, agent)] = welch_difference(ours, base) if min(len(ours), len(base)) >= min_seeds else None
    return cells


def choose_default(records: list[dict[str, Any]], cost_ratios: dict[str, float | None]) -> tuple[str | None, list[str]]:
    """
    :data:`DEFAULT_RULE` applied; decided (first value not ``"not decided"``) only with every cell at 3 seeds and
    every rule's cost measured. Returns the default (None: no rule) and one line per rule.
    """
    complete = all(len(returns_at_end(records, label, env_id)) >= len(SEEDS) for label in LABELS for env_id in ENVS) and all(
        cost_ratios.get(rule) is not None for rule in RULES
    )
    lines, scores = [], {}
    for rule in RULES:
        cells = rule_differences(records, rule)
        harmful = [cell for cell, diff in cells.items() if diff is not None and diff[2] < 0]
        cost = cost_ratios.get(rule)
        eligible = not harmful and cost is not None and cost <= COST_TARGET
        sac = {env_id: np.mean(returns_at_end(records, "SAC", env_id) or [np.nan]) for env_id in ENVS}
        gains = [diff[0] / abs(sac[env_id]) for (env_id, _), diff in cells.items() if diff is not None]
        score = float(np.mean(gains)) if gains else float("nan")
        if eligible:
            scores[rule] = score
        lines.append(
            f"- `{rule}`: mean gain over SAC's return {'-' if np.isnan(score) else f'{score:+.3f}'}; cells wholly below 0: "
            + (", ".join(f"{a} on {e}" for e, a in harmful) or "none")
            + f"; cost {'-' if cost is None else f'{cost:.2f}x'}; {'eligible' if eligible else 'not eligible'}"
        )
    if not complete:
        return "not decided", lines
    best = max(scores, key=scores.get) if scores else None
    return (best if best is not None and scores[best] > 0 else None), lines


def evidence_lines(
    records: list[dict[str, Any]], cost_ratios: dict[str, float | None], controls: list[dict[str, Any]] | None = None
) -> list[str]:
    """
    Per env, each agent's return at 50k and its minutes and steps to reach SAC's 50k return; the rule's verdicts; the
    ``control`` stage's records (``controls``, kept apart from ``records``) beside the reruns.
    """
    lines = ["## Evidence (50k steps, seeds 0-2)", "", f"Rule for the default, fixed before the runs: {DEFAULT_RULE}", ""]
    lines += [f"Rule for Humanoid's observation: {HUMANOID_RULE}", ""]
    reran = [e for e in RERUN_ENVS if any(r["env"] == e and r["algorithm"].endswith(tuple(RULES)) for r in records)]
    for env_id in [*ENVS, *reran]:
        sac = returns_at_end(records, "SAC", env_id)
        target = float(np.mean(sac)) if sac else None
        lines += [
            f"### {env_id}",
            "",
            "| agent | seeds | return at 50k | mean over 30k-50k (not used by the rules) "
            "| minutes to reach SAC's 50k return (per seed) | thousand steps to reach it (per seed) |",
        ]
        if any("checkpoint_seconds" not in r for r in records if r["env"] == env_id):
            lines[-1:-1] = [
                "Records without per-checkpoint times (the learning curves') give minutes from their mean rate.",
                "",
            ]
        lines.append("|---|---|---|---|---|---|")
        for label in LABELS:
            found = [r for r in records if r["algorithm"] == label and r["env"] == env_id]
            values = returns_at_end(records, label, env_id)
            if not found:
                continue
            reach = per_seed(found, minutes_to_reach, target, "{:.0f}")
            steps = per_seed(found, steps_to_reach, target, "{:g}", scale=1e-3)
            late = format_mean_sem(late_means(records, label, env_id), lone_value=True)
            lines.append(
                f"| {label} | {len(values)} | {format_mean_sem(values, lone_value=True)} | {late} | {reach} | {steps} |"
            )
        lines.append("")
    default, rule_lines = choose_default(records, cost_ratios)
    lines += ["### The default trust rule", "", *rule_lines, "", f"Default: **{default}**.", ""]
    lines += ["### Humanoid's observation", "", humanoid_verdict(records, default), ""]
    lines += target_lines(records, None if default == "not decided" else default) + no_harm_lines(records, default)
    controls = controls or []
    lines += control_lines(controls, records, default) + control_verdict_lines(controls, records, cost_ratios)
    return lines + control_target_lines(controls, records, default)


def humanoid_verdict(records: list[dict[str, Any]], default: str | None) -> str:
    """:data:`HUMANOID_RULE` applied, in one line: switch, keep, or not decided (the default or a seed missing)."""
    env_id = "HumanoidTruncatedObs-v4"
    if default == "not decided":
        return f"Not decided: the default trust rule is not decided yet, and the rule reads SACSVG-H3 with it on {env_id}."
    label = "SACSVG-H3" if default is None else f"SACSVG-H3-{default}"
    ours, sac = returns_at_end(records, label, env_id), returns_at_end(records, "SAC", env_id)
    if min(len(ours), len(sac)) < len(SEEDS):
        return f"Not decided: {len(ours)} seeds of {label} and {len(sac)} of SAC at 50k on {env_id}, {len(SEEDS)} needed."
    ahead = float(np.mean(ours)) >= float(np.mean(sac))
    return f"{label} {format_mean_sem(ours)} against SAC {format_mean_sem(sac)} on {env_id}: " + (
        "**switch** the zoo yml entries and the docs' Humanoid examples to it." if ahead else "**keep** Humanoid-v4."
    )


#: Envs whose model-based agents are rerun with the default rule once one is chosen (their runs without a rule, and
#: SAC's, are the learning curves' records; the issue asks for these reruns only if the default changes).
RERUN_ENVS = ["HalfCheetah-v4", "Hopper-v4"]


def planned_reruns(default: str | None) -> list[tuple[str, str, int]]:
    """
    Every (label, env, seed) of the ``rerun`` stage, seed by seed: each model-based agent with ``default`` on
    :data:`RERUN_ENVS`; none while the default is ``None`` (nothing changed) or ``"not decided"``.
    """
    if default is None or default == "not decided":
        return []
    return [(f"{agent}-{default}", env_id, seed) for seed in SEEDS for env_id in RERUN_ENVS for agent in BASE_AGENTS]


#: The ``control`` stage's agents: run again without a rule on :data:`CONTROL_ENVS`, beside the reruns. Added after the
#: first reruns fell far below the curves' runs without a rule, made in an earlier session on another machine (runs
#: repeat only on one machine and software); it tells that change from the rule's effect. No rule reads it. SAC came
#: later (its runs there are the curves' too, and the first target divides by them); it runs after SACSVG-H3.
CONTROL_AGENTS = ["SACSVG-H3", "SAC"]
#: The reruns' envs, and Walker2d-v4, whose runs without a rule (read by the rule that chose the default) are also the
#: learning curves'.
CONTROL_ENVS = [*RERUN_ENVS, "Walker2d-v4"]
#: The order the ``control`` stage runs each agent's envs in: Walker2d-v4 first for SAC, whose ratio there (0.99x)
#: is the first target's closest cell. SACSVG-H3 keeps the order it started with.
CONTROL_ORDER = {"SACSVG-H3": CONTROL_ENVS, "SAC": ["Walker2d-v4", *RERUN_ENVS]}


def control_path(label: str, env_id: str, seed: int) -> Path:
    return RUNS / "control" / f"{label}__{env_id}__{seed}.json"


def planned_controls() -> list[tuple[str, str, int]]:
    """
    Every (label, env, seed) of the ``control`` stage, agent by agent of :data:`CONTROL_AGENTS`: SACSVG-H3 seed by
    seed, as it started; SAC env by env (:data:`CONTROL_ORDER`), so that its cells complete one at a time.
    """
    first, *later = CONTROL_AGENTS
    runs = [(first, env_id, seed) for seed in SEEDS for env_id in CONTROL_ORDER[first]]
    return runs + [(agent, env_id, seed) for agent in later for env_id in CONTROL_ORDER[agent] for seed in SEEDS]


def control_lines(controls: list[dict[str, Any]], records: list[dict[str, Any]], default: str | None) -> list[str]:
    """
    Per env of :data:`CONTROL_ENVS` and agent of :data:`CONTROL_AGENTS` with a control record: the curves' runs without
    the rule, the ``control`` runs without it (``controls``), the runs with ``default``, and with it minus the control
    (Welch 95%, from 2 seeds each). Information only: the targets above compare with the curves' runs, as fixed.
    """
    if not controls or default is None or default == "not decided":
        return []
    lines = [
        "### Control: the agents without the rule, run again beside the reruns",
        "",
        "The curves' runs without the rule on these envs were made in an earlier session on another machine, and runs "
        "repeat only on one machine and software (the curves' own commit, run on the reruns' machine, does not give its "
        "record). The control runs the same agents without the rule again, and SAC, with the reruns' code and machine. "
        "No rule or target reads it.",
        "",
        f"| env | agent | curves' runs, no rule (per seed) | control, no rule (per seed) | with `{default}` (per seed) "
        "| with it minus the control (95% Welch) |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in CONTROL_ENVS:
        for agent in CONTROL_AGENTS:
            control = returns_at_end(controls, agent, env_id)
            if not control:
                continue
            ours = returns_at_end(records, f"{agent}-{default}", env_id) if agent in BASE_AGENTS else []  # SAC: no rule
            diff = welch_difference(ours, control) if min(len(ours), len(control)) >= 2 else None
            curves = returns_at_end(records, agent, env_id)
            shown = format_difference(diff)
            cells = " | ".join(with_seeds(values) for values in (curves, control, ours))
            lines.append(f"| {env_id} | {agent} | {cells} | {shown} |")
    return lines + [""]


def with_controls(
    records: list[dict[str, Any]], controls: list[dict[str, Any]], envs: list[str] = ENVS
) -> tuple[list[dict[str, Any]], list[str]]:
    """
    ``records`` with each (agent, env of ``envs``) whose control has every seed of :data:`SEEDS` run by the control
    instead of the curves; and those cells, ``"agent on env"``.
    """
    swapped = [
        (agent, env_id)
        for env_id in envs
        for agent in CONTROL_AGENTS
        if len(returns_at_end(controls, agent, env_id)) >= len(SEEDS)
    ]
    kept = [r for r in records if (r["algorithm"], r["env"]) not in swapped]
    added = [r for r in controls if (r["algorithm"], r["env"]) in swapped]
    return kept + added, [f"{agent} on {env_id}" for agent, env_id in swapped]


def control_verdict_lines(
    controls: list[dict[str, Any]], records: list[dict[str, Any]], cost_ratios: dict[str, float | None]
) -> list[str]:
    """
    :data:`DEFAULT_RULE` applied again with the control's runs in place of the curves' (:func:`with_controls`), once a
    control cell of :data:`ENVS` is complete. Information only: the default is the one the rule chose on the records.
    """
    swapped_records, swapped = with_controls(records, controls)
    if not swapped:
        return []
    default, rule_lines = choose_default(swapped_records, cost_ratios)
    return [
        "### The default's rule on the control",
        "",
        f"The same rule, with the control's runs without a rule in place of the curves' for {', '.join(swapped)} "
        "(every other cell keeps its records). Information only: it does not change the default.",
        "",
        *rule_lines,
        "",
        f"It would give: **{default}**.",
        "",
    ]


def control_target_lines(controls: list[dict[str, Any]], records: list[dict[str, Any]], default: str | None) -> list[str]:
    """
    Issue 24's two targets (:func:`target_lines`, :func:`no_harm_lines`) again with each complete control cell of
    :data:`CONTROL_ENVS` (:func:`with_controls`) in place of the curves' runs. Information only: the targets' verdicts
    are the ones above, as fixed before the runs.
    """
    swapped_records, swapped = with_controls(records, controls, CONTROL_ENVS)
    if not swapped or default is None or default == "not decided":
        return []
    again = target_lines(swapped_records, default) + no_harm_lines(swapped_records, default)
    again = [line.replace("### Target:", "#### Target on the control:") for line in again]
    return [
        "### The targets on the control",
        "",
        f"Both targets again, with the control's runs in place of the curves' for {', '.join(swapped)}, so that every "
        "cell compares runs of one machine and code where the control is complete (every other cell keeps its records). "
        "Information only: the verdicts above stand as fixed.",
        "",
        *[line.replace("Target: **", "On the control: **") for line in again],
    ]


def format_difference(diff: tuple[float, float, float] | None) -> str:
    """``"+12.3 (-4.5 to +29.1)"``: a difference and its Welch 95% interval (:func:`welch_difference`); "-" for None."""
    return "-" if diff is None else f"{diff[0]:+.1f} ({diff[1]:+.1f} to {diff[2]:+.1f})"


def with_seeds(values: list[float]) -> str:
    """``"mean ± sem (each value)"``, one decimal for the mean; "-" for none."""
    if not values:
        return "-"
    return f"{format_mean_sem(values, lone_value=True)} ({', '.join(f'{value:.0f}' for value in values)})"


def cost_path(label: str, env_id: str, repeat: int) -> Path:
    return RUNS / "cost" / f"{label}__{env_id}__r{repeat}.json"


def planned_costs() -> list[tuple[str, str, int]]:
    """Every (model-based label, env, repeat), interleaved: each repeat times every agent once."""
    return [(label, env_id, r) for r in range(COST_REPEATS) for env_id in ENVS for label in LABELS if label != "SAC"]


def cost_record(label: str, env_id: str, repeat: int) -> dict[str, Any]:
    """Seconds per env step of one agent, value expansion on in every timed step (the first training steps untimed)."""
    import torch as th

    from benchmarks.agents import make_agent
    from sb3_invariant_mbrl.timing import time_training_steps

    th.set_num_threads(1)
    timing = time_training_steps(make_agent(AGENT_OF[label], env_id, seed=repeat), COST_STEPS)
    return dict(algorithm=label, env=env_id, repeat=repeat, seconds_per_step=timing.seconds_per_step)


def cost_ratios(records: list[dict[str, Any]]) -> dict[str, float | None]:
    """
    Per rule: the largest, over envs and agents, of the median seconds per step with it over the median without it
    (None until every repeat of every pair is recorded).
    """
    median: dict[tuple[str, str], float] = {}
    for label in LABELS[1:]:
        for env_id in ENVS:
            found = [r["seconds_per_step"] for r in records if r["algorithm"] == label and r["env"] == env_id]
            if len(found) >= COST_REPEATS:
                median[(label, env_id)] = float(np.median(found))
    ratios: dict[str, float | None] = {}
    for rule in RULES:
        pairs = [(f"{agent}-{rule}", agent, env_id) for agent in BASE_AGENTS for env_id in ENVS]
        if all((ours, env_id) in median and (base, env_id) in median for ours, base, env_id in pairs):
            ratios[rule] = max(median[(ours, env_id)] / median[(base, env_id)] for ours, base, env_id in pairs)
        else:
            ratios[rule] = None
    return ratios


def cost_lines(records: list[dict[str, Any]]) -> list[str]:
    lines = [
        f"## Cost per env step (expansion on; {COST_STEPS} timed steps, median of {COST_REPEATS} interleaved repeats)",
        "",
        "| agent | " + " | ".join(ENVS) + " |",
        "|---" * (len(ENVS) + 1) + "|",
    ]
    for label in LABELS[1:]:
        cells = []
        for env_id in ENVS:
            found = [r["seconds_per_step"] for r in records if r["algorithm"] == label and r["env"] == env_id]
            cells.append(f"{1000 * float(np.median(found)):.1f} ms ({len(found)})" if found else "-")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    ratios = cost_ratios(records)
    lines += [
        "",
        "Largest ratio to the same agent without the rule (target at most 1.2x): "
        + ", ".join(f"{rule} {'-' if value is None else f'{value:.2f}x'}" for rule, value in ratios.items()),
        "",
    ]
    return lines


#: Every env of issue 24's first target, and the multiple of SAC's return each model-based agent must reach there.
TARGET_ENVS = {"HalfCheetah-v4": 1.0, "Hopper-v4": 1.0, "Walker2d-v4": 1.0, "HumanoidTruncatedObs-v4": 1.5}


def target_lines(records: list[dict[str, Any]], default: str | None) -> list[str]:
    """
    Issue 24's first target with the defaults (``default``: the trust rule chosen, None for none): per env and
    model-based agent, its mean return at 50k over SAC's (3 seeds each, else not decided).
    """
    rule = "no trust rule" if default is None else f"expansion_trust={default!r}"
    lines = [
        f"### Target: with the defaults ({rule}), each model-based agent at or above SAC at 50k on every env (Humanoid: 1.5x)",
        "",
        "| env | agent | return | SAC | ratio | met |",
        "|---|---|---|---|---|---|",
    ]
    verdicts = []
    for env_id, multiple in TARGET_ENVS.items():
        sac = returns_at_end(records, "SAC", env_id)
        for agent in BASE_AGENTS:
            label = agent if default is None else f"{agent}-{default}"
            ours = returns_at_end(records, label, env_id)
            if min(len(ours), len(sac)) < len(SEEDS):
                verdicts.append(None)
                lines.append(f"| {env_id} | {label} | - | - | - | not decided ({len(ours)} and {len(sac)} seeds) |")
                continue
            ratio = float(np.mean(ours) / np.mean(sac))
            verdicts.append(ratio >= multiple)
            lines.append(
                f"| {env_id} | {label} | {format_mean_sem(ours)} | {format_mean_sem(sac)} | {ratio:.2f} "
                f"| {'yes' if verdicts[-1] else 'no'} (needs {multiple}x) |"
            )
    return lines + ["", f"Target: **{overall_verdict(verdicts)}**.", ""]


def overall_verdict(verdicts: list[bool | None]) -> str:
    """A target's verdict from its cells' (None: not decided): missed once one cell misses, met once all meet."""
    return "missed" if False in verdicts else ("met" if all(verdicts) else "not decided")


def no_harm_lines(records: list[dict[str, Any]], default: str | None) -> list[str]:
    """
    Issue 24's second target for the default rule (none while there is none): on every env of :data:`TARGET_ENVS`,
    each model-based agent's mean at 50k with it minus without it, not wholly below 0 by the Welch 95% interval
    (3 seeds each, else not decided).
    """
    if default is None or default == "not decided":
        return []
    lines = [
        f"### Target: on no env is `{default}` below the same agent without it by more than the Welch 95% interval",
        "",
        "| env | agent | with it minus without, at 50k (95% Welch) | met |",
        "|---|---|---|---|",
    ]
    verdicts: list[bool | None] = []
    for (env_id, agent), diff in rule_differences(records, default, list(TARGET_ENVS), min_seeds=len(SEEDS)).items():
        verdicts.append(None if diff is None else diff[2] >= 0)
        shown = format_difference(diff)
        met = {None: "not decided", True: "yes", False: "no"}[verdicts[-1]]
        lines.append(f"| {env_id} | {agent} | {shown} | {met} |")
    return lines + ["", f"Target: **{overall_verdict(verdicts)}**.", ""]
