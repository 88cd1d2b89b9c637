"""
Issue 24: why value expansion hurts on Humanoid and Walker2d, measured before anything changes.

    OMP_NUM_THREADS=1 python -m benchmarks.expansion diagnose   # the runs below, one JSON record each
    OMP_NUM_THREADS=1 python -m benchmarks.expansion causal     # issue 23's causal agent on HalfCheetah, the same way
    OMP_NUM_THREADS=1 python -m benchmarks.expansion evidence   # 50k x 3 seeds, with and without each trust rule
    OMP_NUM_THREADS=1 python -m benchmarks.expansion cost       # seconds per env step with and without each rule
    OMP_NUM_THREADS=1 python -m benchmarks.expansion rerun      # HalfCheetah and Hopper with the default, once chosen
    OMP_NUM_THREADS=1 python -m benchmarks.expansion control    # SACSVG-H3 without a rule and SAC, on the reruns' code
    python -m benchmarks.expansion report                       # only rebuild the tables

``diagnose`` trains each run of :data:`DIAGNOSIS` (seed 0, 30k steps, the CPU-sized configuration of the learning
curves: ``benchmarks.agents.SMALL``, the model-based agents with ``preset="cpu"``), evaluates the deterministic policy
(5 episodes) at every 5k, and keeps per 5k interval, through ``benchmarks.agents.Diagnostics``:

- the world model's held-out error (``model_error/model/h1..h3``: the model frozen at the interval's middle, on the
  transitions collected after it; normalised MSE);
- the value expansion's terms as the agent logs them (``train/expansion_*``: the model terms' share, the imagined
  states out of range, the trust weight; see ``docs/expansion_trust.md``), the actor and critic losses.

It compares the full 376-d ``Humanoid-v4`` with MBPO's 45-d ``HumanoidTruncatedObs-v4`` (the observation SAC-SVG
and the paper used), the horizon (1: the model is fit but the actor is SAC's; 2; 3), and a late start of the expansion
(``value_expansion_starts=10000`` against the preset's), with SAC on each Humanoid observation for scale. One seed
decides nothing: these runs say where to look, the evidence stage decides.

``causal`` runs the same diagnosis for issue 23's causal agent on HalfCheetah-v4, where it does not learn, beside
the MLE agent and the causal model with every edge (the architecture without the mask).

``evidence`` and ``cost``, and the rules that decide the default, are described in ``benchmarks/expansion_evidence.py``.
``rerun`` trains the model-based agents with the default rule on HalfCheetah-v4 and Hopper-v4 (3 seeds, as
``evidence``) once the evidence and cost records have chosen one; while none is chosen (or the choice is None) it
says so and trains nothing. ``control`` trains SACSVG-H3 without a rule there and on Walker2d-v4 again, the same way,
then SAC, so that the rule's effect, and each agent's ratio to SAC, can be told from a change of code or machine
since the learning curves' runs.

Records go to ``benchmarks/results/expansion/<stage>/`` (committed; a rerun skips what is recorded, and the same
command in a second process runs the other runs alongside); the tables to ``benchmarks/results/expansion.md``.
"""

import argparse
import sys
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/expansion.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from benchmarks import expansion_evidence as evidence
from benchmarks.agents import Diagnostics, run_one
from benchmarks.jobs import Job, run_jobs
from benchmarks.machine import record_sets_note
from benchmarks.records import load_records
from sb3_invariant_mbrl.files import write_atomically

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "expansion"
OUTPUT = RESULTS / "expansion.md"
CHECKPOINTS = [5000 * k for k in range(1, 7)]
EVAL_EPISODES = 5
#: Row label -> the :data:`benchmarks.agents.AGENTS` name it trains.
AGENT_OF = {
    "SAC": "SAC-small",
    "SACSVG-H1": "SACSVG-H1-small",
    "SACSVG-H2": "SACSVG-H2-small",
    "SACSVG-H3": "SACSVG-H3-small",
    "SACSVG-H3-late": "SACSVG-H3-late-small",
    "SACSVG-H3-causal": "SACSVG-H3-causal-small",
    "SACSVG-H3-causal-dense": "SACSVG-H3-causal-dense-small",
}
#: (env, row label) of every diagnosis run.
DIAGNOSIS = [
    *[("Humanoid-v4", label) for label in ("SAC", "SACSVG-H1", "SACSVG-H2", "SACSVG-H3", "SACSVG-H3-late")],
    ("HumanoidTruncatedObs-v4", "SAC"),
    ("HumanoidTruncatedObs-v4", "SACSVG-H3"),
    *[("Walker2d-v4", label) for label in ("SACSVG-H1", "SACSVG-H2", "SACSVG-H3", "SACSVG-H3-late")],
]
#: Issue 23's causal agent, which does not learn on HalfCheetah-v4 (its learning curves): the same diagnosis beside
#: the MLE agent and the causal model with every edge (``discovery="dense"``), which tells the mask from the
#: memoryless per-variable architecture.
CAUSAL_DIAGNOSIS = [("HalfCheetah-v4", label) for label in ("SACSVG-H3", "SACSVG-H3-causal", "SACSVG-H3-causal-dense")]
STAGES = {"diagnose": DIAGNOSIS, "causal": CAUSAL_DIAGNOSIS}
DIAGNOSIS_SEED = 0
#: The logged values the tables show, by column title (a run without a key shows "-").
SHOWN = {
    "model h1": "model_error/model/h1",
    "model h3": "model_error/model/h3",
    "model share": "train/expansion_model_share",
    "out of range": "train/expansion_out_of_range",
    "trust weight": "train/expansion_trust_weight",
    "edges": "train/n_edges",  # the causal trainer's parent mask
    "actor loss": "train/actor_loss",
    "critic loss": "train/critic_loss",
}


def diagnosis_record(label: str, env_id: str, seed: int) -> dict[str, Any]:
    return run_one(label, env_id, seed, CHECKPOINTS, EVAL_EPISODES, agent=AGENT_OF[label], diagnostics=Diagnostics())


def run_path(part: str, label: str, env_id: str, seed: int) -> Path:
    return RUNS / part / f"{label}__{env_id}__{seed}.json"


def cell(values: list[float | None] | None, index: int, digits: int = 3) -> str:
    value = None if values is None or index >= len(values) else values[index]
    return "-" if value is None else f"{value:.{digits}g}"


def diagnosis_lines(
    records: list[dict[str, Any]], runs_planned: list[tuple[str, str]] = DIAGNOSIS, title: str = "Diagnosis"
) -> list[str]:
    """One table per env of ``runs_planned``: per run and checkpoint, the return and the interval's logged values."""
    lines = [
        f"## {title} (seed 0, 30k steps, one record per run)",
        "",
        "Per 5k interval ending at the checkpoint: the deterministic return at it (5 episodes), the world model's "
        "held-out error (normalised MSE, h1 and h3), the model terms' share of the expansion, the share of imagined "
        "states out of range, the trust weight, and the losses (means over the interval's train() calls).",
        "",
    ]
    for env_id in dict.fromkeys(env for env, _ in runs_planned):
        runs = [r for r in records if r["env"] == env_id]
        if not runs:
            continue
        lines += [f"### {env_id}", "", "| run | steps | return | " + " | ".join(SHOWN) + " |", "|---" * (len(SHOWN) + 3) + "|"]
        for record in sorted(runs, key=lambda r: list(AGENT_OF).index(r["algorithm"])):
            metrics = record.get("metrics", {})
            for index, checkpoint in enumerate(record["checkpoints"]):
                values = " | ".join(cell(metrics.get(key), index) for key in SHOWN.values())
                lines.append(f"| {record['algorithm']} | {checkpoint // 1000}k | {record['returns'][index]:.1f} | {values} |")
        lines += [
            "",
            "Minutes of training: "
            + ", ".join(f"{r['algorithm']} {r['train_seconds'] / 60:.0f}" for r in runs)
            + " (2-core CPU machine, one thread per run, two runs at a time).",
            "",
        ]
    return lines


#: Each stage's section title.
TITLES = {"diagnose": "Diagnosis", "causal": "The causal world model in learning (issue 23)"}


def write_tables(output: Path = OUTPUT) -> str:
    lines = ["# Value expansion on Humanoid and Walker2d (issue 24): `python -m benchmarks.expansion`", ""]
    for stage, planned in STAGES.items():
        records = load_records(RUNS / stage)
        lines += (
            diagnosis_lines(records, planned, TITLES[stage])
            if records
            else [f"## {TITLES[stage]}", "", "Nothing recorded yet.", ""]
        )
    costs = load_records(RUNS / "cost")
    learning = load_records(RUNS / "evidence") + load_records(evidence.CURVES_RUNS)
    lines += record_sets_note([*learning, *load_records(RUNS / "control")])
    lines += evidence.evidence_lines(learning, evidence.cost_ratios(costs), load_records(RUNS / "control"))
    lines += evidence.cost_lines(costs)
    text = "\n".join(lines)
    write_atomically(output, text)
    return text


def decided_default() -> str | None:
    """The default trust rule the committed evidence and cost records decide (``"not decided"`` until complete)."""
    records = load_records(RUNS / "evidence") + load_records(evidence.CURVES_RUNS)
    return evidence.choose_default(records, evidence.cost_ratios(load_records(RUNS / "cost")))[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stage", choices=[*STAGES, "evidence", "cost", "rerun", "control", "report"])
    args = parser.parse_args()
    if args.stage == "report":
        print(write_tables())
        return
    (RUNS / args.stage).mkdir(parents=True, exist_ok=True)  # fail now, not after an hour of training
    if args.stage == "evidence":
        jobs: list[Job] = [(evidence.run_path(*run), (evidence.evidence_record, *run)) for run in evidence.planned_runs()]
    elif args.stage == "cost":
        jobs = [(evidence.cost_path(*run), (evidence.cost_record, *run)) for run in evidence.planned_costs()]
    elif args.stage == "rerun":
        default = decided_default()
        runs = evidence.planned_reruns(default)  # none while the default is undecided or None
        if not runs:
            print(f"The default trust rule is {'not decided yet' if default else 'None'}: nothing to rerun.")
            return
        jobs = [(evidence.run_path(*run), (evidence.evidence_record, *run)) for run in runs]
    elif args.stage == "control":
        jobs = [(evidence.control_path(*run), (evidence.evidence_record, *run)) for run in evidence.planned_controls()]
    else:
        jobs = [
            (run_path(args.stage, label, env_id, DIAGNOSIS_SEED), (diagnosis_record, label, env_id, DIAGNOSIS_SEED))
            for env_id, label in STAGES[args.stage]
        ]
    run_jobs(jobs, args.stage, write_tables)


if __name__ == "__main__":
    main()
