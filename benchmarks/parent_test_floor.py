"""
Issue 40's diagnostic: is it drop_test's effect floor, or its significance test, that keeps the MuJoCo masks sparse
at large N?

Each run fits the causal trainer with its default rule as ``benchmarks.causal_edges`` does (as in learning: windows
of 3, batches of 256, the mask fixed after the warm-up, on the first N transitions of a 100k-step SAC buffer) and
keeps what the rule's test scored when it fixed the mask: per tested edge (self-edges are not tested), its p-value
and its rise over the variable's one-step change variance. The table counts, per env and N, the edges significant at
the rule's false discovery rate, those its floor (``min_rise``) then drops, and how many lower floors would keep. Each
run checks that the edges it counts at the default floor are the mask the rule chose.

No default is chosen from it: a new floor would be calibrated, by a rule written first, on data the tables do not
use (``benchmarks/parent_test_calibration.py``).

    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_floor            # the runs (one JSON record each), then the table
    python -m benchmarks.parent_test_floor --report                     # only the table

Records go to ``benchmarks/results/causal/floor/``; the table to ``benchmarks/results/causal/parent_test_floor.md``.
"""

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

if not __package__:  # run by its path: the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

from benchmarks.causal_edges import SAC_SIZES, learned_mask
from benchmarks.jobs import run_jobs
from benchmarks.paper_experiments import buffer_path
from benchmarks.records import rebuild_table, records_parser
from sb3_invariant_mbrl.trainers.parent_tests import benjamini_hochberg, paired_improvement_pvalues, scaled_rise
from sb3_invariant_mbrl.trainers.tested_discovery import DEFAULT_TEST, DropErrors, TestedDropDiscovery

RESULTS = Path(__file__).resolve().parent / "results" / "causal"
RUNS = RESULTS / "floor"
OUTPUT = RESULTS / "parent_test_floor.md"
#: Walker2d-v4 is the calibration's env; the other two are Figure 5's.
ENVS = ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4"]
SEEDS = [0, 1, 2]
#: The floors counted besides the default's (shares of the variable's one-step change variance).
FLOORS = [DEFAULT_TEST["min_rise"], 0.02, 0.01, 0.005, 0.0]


@contextmanager
def recorded_tests() -> Iterator[list[tuple[TestedDropDiscovery, DropErrors]]]:
    """Within the block, every drop_test scoring (the rule and what it scored) is appended to the yielded list."""
    seen: list[tuple[TestedDropDiscovery, DropErrors]] = []
    original = TestedDropDiscovery.drop_errors

    def recording(rule: TestedDropDiscovery, *args: Any, **kwargs: Any) -> DropErrors:
        errors = original(rule, *args, **kwargs)
        seen.append((rule, errors))
        return errors

    TestedDropDiscovery.drop_errors = recording  # type: ignore[method-assign]
    try:
        yield seen
    finally:
        TestedDropDiscovery.drop_errors = original  # type: ignore[method-assign]


def edge_statistics(rule: TestedDropDiscovery, errors: DropErrors) -> dict[str, Any]:
    """
    The tested edges' p-values and rises, how many are significant, and how many each floor of FLOORS keeps (and the
    rule's own floor, ``kept_by_rule``).
    """
    tested = rule.free_edges
    pvalues = paired_improvement_pvalues(errors.full, errors.dropped)
    significant = benjamini_hochberg(pvalues, rule.fdr, tested)
    rises = scaled_rise(errors.full, errors.dropped, errors.change_variance)
    return {
        "tested": int(tested.sum()),
        "scored": int(errors.full.shape[0]),
        "significant": int(significant.sum()),
        "kept_by_rule": int((significant & (rises >= rule.floor())).sum()),
        "kept_at": {str(floor): int((significant & (rises >= floor)).sum()) for floor in FLOORS},
        "untested": int((~tested).sum()),
        "pvalues": pvalues.cpu().numpy().round(6).tolist(),
        "rises": rises.cpu().numpy().round(6).tolist(),
    }


def floor_record(buffer: ReplayBuffer, size: int, seed: int) -> dict[str, Any]:
    """One fit's record: the mask the rule chose and the statistics of the test that chose it."""
    with recorded_tests() as seen:
        mask = learned_mask(buffer, size, seed)
    rule, errors = seen[-1]
    statistics = edge_statistics(rule, errors)
    chosen = statistics.pop("kept_by_rule") + statistics["untested"]
    if chosen != int(mask.sum()):  # the counts must be the rule's own decision
        raise AssertionError(f"the recomputed test keeps {chosen} edges, the rule's mask {int(mask.sum())}")
    return {"size": size, "seed": seed, "edges": int(mask.sum()), "possible": int(mask.size), **statistics}


def run(env_id: str, size: int, seed: int) -> dict[str, Any]:
    from stable_baselines3.common.save_util import load_from_pkl

    start = time.perf_counter()
    record = floor_record(load_from_pkl(buffer_path(env_id)), size, seed)
    return {"env": env_id, **record, "seconds": time.perf_counter() - start}


def record_path(env_id: str, size: int, seed: int) -> Path:
    return RUNS / f"{env_id}__{size}__{seed}.json"


def table(records: list[dict[str, Any]]) -> str:
    """Per (env, N): mean counts over seeds of the tested, significant and kept edges."""
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["env"], record["size"]), []).append(record)
    floors = " | ".join(f"kept, floor {floor:g}" for floor in FLOORS)
    lines = [
        "# drop_test on MuJoCo: what its significance test passes, and what its floor then drops (issue 40)",
        "",
        "Printed by `python -m benchmarks.parent_test_floor --report` from the records in",
        "`benchmarks/results/causal/floor/`: the default rule fit as in learning on the first N transitions of each",
        "100k-step SAC buffer (the fits of `causal_edges.py`). Mean over seeds of tested edges (self-edges untested,",
        f"always kept), of those significant at fdr = {DEFAULT_TEST['fdr']} (Benjamini-Hochberg), and of those a floor",
        f"on the rise, as a share of the variable's one-step change variance, then keeps (the default: "
        f"{DEFAULT_TEST['min_rise']:g}).",
        "",
        f"| env | N | seeds | scored transitions | tested | significant | {floors} |",
        "|---|---|---|---|---|---|" + "---|" * len(FLOORS),
    ]
    for (env_id, size), group in sorted(groups.items()):
        kept = " | ".join(f"{np.mean([r['kept_at'][str(floor)] for r in group]):.1f}" for floor in FLOORS)
        lines.append(
            f"| {env_id} | {size} | {len(group)} | {np.mean([r['scored'] for r in group]):.0f} | "
            f"{np.mean([r['tested'] for r in group]):.0f} | {np.mean([r['significant'] for r in group]):.1f} | {kept} |"
        )
    return "\n".join(lines) + "\n"


def write_table() -> str:
    return rebuild_table(table, RUNS, OUTPUT)


def main(argv: list[str] | None = None) -> None:
    parser = records_parser(__doc__, ENVS, SEEDS)
    args = parser.parse_args(argv)
    if args.report:
        print(write_table())
        return
    th.set_num_threads(1)
    missing = [env_id for env_id in args.envs if not buffer_path(env_id).exists()]
    if missing:
        raise SystemExit(
            f"missing buffers: {', '.join(str(buffer_path(e)) for e in missing)}; make them with python -m "
            "benchmarks.paper_experiments collect (Walker2d-v4: python -m benchmarks.parent_test_calibration --stage "
            "collect), or leave their envs out with --envs."
        )
    jobs = [
        (record_path(env_id, size, seed), (run, env_id, size, seed))
        for env_id in args.envs
        for size in SAC_SIZES
        for seed in args.seeds
    ]
    run_jobs(jobs, "parent-test-floor", write_table)


if __name__ == "__main__":
    main()
