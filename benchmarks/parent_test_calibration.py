"""
Issue 40's calibration of ``discovery="drop_test"``: its effect floor ``min_rise`` and false discovery rate ``fdr``,
chosen by a rule written before each round's runs, on data the tables never use. Four rounds (``--round``):

- ``rise`` (:data:`~benchmarks.parent_test_probe.CALIBRATION_RULE`): the floor as a relative rise of the error;
- ``share`` (:data:`SHARE_CALIBRATION_RULE`, written after the first round's verdict): the floor as a share of the
  variable's one-step change variance (``rise_scale="variance"``).
- ``band`` (:data:`BAND_CALIBRATION_RULE`, written after the second round's testbed records): floors of both kinds
  inside the bands that separated the testbed's graph there, with the drop rule fit beside them on Walker2d-v4 (the
  winner replaces it as the causal trainer's default only if it beats it).
- ``decay`` (:data:`DECAY_CALIBRATION_RULE`, written after issue 40's Figure 5 rows and the floor diagnostic): floors
  that fall with the data as a standard error does (``floor_decay=0.5``), against the constant floor the third round
  chose, the incumbent.

Each round has three stages, each resumable (rerun the same command after a stop):

- ``testbed``: both testbed variants, N = 1000, 4000, 16000, the selection seeds 100-102; one drop_test warm-up per
  run (the causal benchmark's fit), then every setting's mask from the same held-out errors
  (:meth:`~sb3_invariant_mbrl.research.discovery.TestedDropDiscovery.drop_errors`), with its graph F1. One JSON record
  per run under the round's directory of ``benchmarks/results/causal/``.
- ``walker``: the Figure 5 protocol (``offline shift``, paper_experiments' fit) on a Walker2d-v4 buffer of 100k SAC
  steps, N = 5k, 20k, 80k, seeds 100-102: MLE and the causal trainer with each setting, into one CSV (resumed row by
  row). The buffer comes from ``--stage collect`` (``offline collect``, about an hour on one core; not committed).
- ``report``: the table and the rule's verdict -> ``benchmarks/results/causal/parent_test_calibration*.md``.

    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_calibration --round band --stage testbed
    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_calibration --stage collect
    OMP_NUM_THREADS=1 python -m benchmarks.parent_test_calibration --round band --stage walker
    python -m benchmarks.parent_test_calibration --round band --stage report
"""

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

if not __package__:  # run by its path: the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np

from benchmarks.jobs import run_jobs
from benchmarks.parent_test_probe import CALIBRATION_RULE, SEEDS, SIZES, WARMUP_UPDATES, selection_runs
from benchmarks.records import load_records
from sb3_invariant_mbrl.files import write_atomically

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results" / "causal"
WALKER = "Walker2d-v4"
WALKER_BUFFER = ROOT / "data" / "walker2d_sac_100k.pkl"
WALKER_SIZES = ("5000", "20000", "80000")
#: The rule's bar on the testbed, at N >= F1_FROM, and its tie margin on Walker2d's error ratio.
F1_BAR, F1_FROM, TIE = 0.95, 4000, 0.01

#: The second round's rule, written after the first round's verdict and before its runs.
SHARE_CALIBRATION_RULE = (
    "drop_test with rise_scale='variance' (an edge's floor is a share of its variable's one-step change variance on "
    "the held-out transitions, not of its error): min_rise (0.001, 0.003 or 0.01) and fdr (0.01 or 0.05) are chosen "
    "on the same data as the first round, by the same bar and order: the testbed's selection seeds 100-102 (both "
    "variants, N = 1000, 4000 and 16000) and the Walker2d-v4 buffer of 100k SAC steps, fit as the Figure 5 protocol "
    "at N = 5k, 20k and 80k with seeds 100-102. Among the settings whose mean graph F1 is at least 0.95 at N >= 4000 "
    "on both testbed variants, the one with the lowest mean shifted 1-step error over MLE's on Walker2d-v4 wins; within "
    "0.01 of it, the larger min_rise, then the smaller fdr. If no setting reaches the F1, none becomes a default."
)


#: The third round's rule, written after the second round's testbed records and before any of its runs.
BAND_CALIBRATION_RULE = (
    "Third round, written after the second round's testbed records and before any Walker2d-v4 fit. Its floors lie "
    "in the bands that separated the testbed's graph at N >= 4000 in the second round's records (selection seeds "
    "100-102: a non-edge's share of the change's variance at most 0.0375 and a true edge's at least 0.0925; relative "
    "rises at most 0.54 and at least 1.32), so its testbed stage is in-sample and only checks the bar again: drop_test "
    "at fdr 0.01 with rise_scale='variance' and min_rise 0.04, 0.06 or 0.08, or with rise_scale='error' and min_rise "
    "0.6, 0.9 or 1.2. On the Walker2d-v4 buffer of 100k SAC steps, fit as the Figure 5 protocol at N = 5k, 20k and "
    "80k with seeds 100-102, beside MLE and the drop rule: among the settings whose mean graph F1 is at least 0.95 at "
    "N >= 4000 on both testbed variants, the one with the lowest mean shifted 1-step error over MLE's wins; within "
    "0.01 of it, a variance share before a relative rise, then the larger min_rise. The winner becomes the causal "
    "trainer's default discovery only if its ratio is also below the drop rule's on the same fits; otherwise the "
    "default stays 'drop'."
)
#: The fourth round's rule, written after issue 40's Figure 5 rows and the floor diagnostic, before any of its runs.
DECAY_CALIBRATION_RULE = (
    "Fourth round, written after issue 40's Figure 5 rows (both targets missed) and the floor diagnostic "
    "(parent_test_floor.md: at the constant floor the MuJoCo masks do not grow with N, while the edges significant at "
    "fdr 0.01 do, and the floor drops most of them at N = 80k), before any of its runs. drop_test at fdr 0.01 with "
    "rise_scale='variance' and a floor that falls with the data size N as a standard error does, min_rise x (4000 / "
    "N) ** 0.5, for min_rise 0.04, 0.06 or 0.08 at N = 4000, beside the incumbent, the constant floor 0.04 (the third "
    "round's choice and the default). Testbed stage: the selection seeds 100-102, both variants, N = 1000, 4000 and "
    "16000 (in-sample: the floors' bands were read off these seeds). Walker2d-v4 stage: the Figure 5 protocol on the "
    "buffer of 100k SAC steps at N = 5k, 20k and 80k with seeds 100-102, beside MLE. Among the settings, the "
    "incumbent included, whose mean graph F1 is at least 0.95 at N >= 4000 on both testbed variants, the one with the "
    "lowest mean shifted 1-step error over MLE's wins; within 0.01 of it, the incumbent first, then the larger "
    "min_rise. A decaying floor becomes the default only if it wins, and then only after the testbed rows, the Figure "
    "5 rows, the knee and the cost are measured again with it."
)
#: A setting's label prefix, by drop_test's ``rise_scale``.
SCALE_PREFIX = {"error": "rise", "variance": "share"}


class Setting(NamedTuple):
    """One drop_test setting a round chooses among."""

    rise_scale: str
    min_rise: float
    fdr: float
    #: drop_test's ``floor_decay`` (0: a constant floor).
    decay: float = 0.0


def grid(rise_scale: str, min_rises: tuple[float, ...], fdrs: tuple[float, ...]) -> tuple[Setting, ...]:
    """Every (min_rise, fdr) of one scale, min_rise first."""
    return tuple(Setting(rise_scale, min_rise, fdr) for min_rise in min_rises for fdr in fdrs)


@dataclass(frozen=True)
class CalibrationRound:
    """
    One round of the calibration: the drop_test settings it chooses among, the rule written before its runs, the
    rules fit beside them on Walker2d-v4, and where its records, Walker2d-v4 fits and table go.
    """

    name: str
    grid: tuple[Setting, ...]
    rule: str
    title: str
    #: Causal trainers fit beside MLE and the settings on Walker2d-v4 (label -> the causal trainer's options).
    comparators: tuple[tuple[str, dict[str, Any]], ...] = ()
    #: The setting of the grid that is the default now (its label), if the round may replace it.
    incumbent: str | None = None

    @property
    def runs(self) -> Path:
        """The testbed records' directory."""
        return RESULTS / ("calibration" if self.name == "rise" else f"calibration_{self.name}")

    @property
    def walker_csv(self) -> Path:
        return RESULTS / ("calibration_walker2d.csv" if self.name == "rise" else f"calibration_{self.name}_walker2d.csv")

    @property
    def output(self) -> Path:
        return RESULTS / ("parent_test_calibration.md" if self.name == "rise" else f"parent_test_calibration_{self.name}.md")

    def settings(self) -> list[Setting]:
        """Every setting the rule chooses among."""
        return list(self.grid)

    @staticmethod
    def label(setting: Setting) -> str:
        """A setting's name in the records and the CSV (a plain identifier, as ``offline shift`` labels must be)."""
        decay = f"_decay{setting.decay:g}" if setting.decay else ""
        return f"{SCALE_PREFIX[setting.rise_scale]}{setting.min_rise:g}_fdr{setting.fdr:g}{decay}".replace(".", "p")

    def labels(self) -> list[str]:
        return [self.label(setting) for setting in self.settings()]

    @staticmethod
    def discovery_kwargs(setting: Setting) -> dict[str, Any]:
        """drop_test's options for one setting."""
        # every option named: drop_test's defaults are the third round's choice, not the grid's
        options: dict[str, Any] = dict(min_rise=setting.min_rise, fdr=setting.fdr, rise_scale=setting.rise_scale)
        return {**options, "floor_decay": setting.decay} if setting.decay else options

    def run_path(self, env_id: str, size: int, seed: int) -> Path:
        return self.runs / f"{env_id}_N{size}_s{seed}.json"


ROUNDS = {
    "rise": CalibrationRound(
        "rise", grid("error", (0.05, 0.1, 0.2), (0.01, 0.05)), CALIBRATION_RULE, "drop_test's min_rise and fdr (issue 40)"
    ),
    "share": CalibrationRound(
        "share",
        grid("variance", (0.001, 0.003, 0.01), (0.01, 0.05)),
        SHARE_CALIBRATION_RULE,
        "drop_test's min_rise as a share of the change's variance, and fdr (issue 40, second round)",
    ),
    "band": CalibrationRound(
        "band",
        grid("variance", (0.04, 0.06, 0.08), (0.01,)) + grid("error", (0.6, 0.9, 1.2), (0.01,)),
        BAND_CALIBRATION_RULE,
        "drop_test's floor inside the bands that separated the testbed (issue 40, third round)",
        comparators=(("drop", dict(discovery="drop")),),
    ),
    "decay": CalibrationRound(
        "decay",
        (Setting("variance", 0.04, 0.01),)
        + tuple(Setting("variance", min_rise, 0.01, decay=0.5) for min_rise in (0.04, 0.06, 0.08)),
        DECAY_CALIBRATION_RULE,
        "drop_test's floor falling with the data (issue 40, fourth round)",
        incumbent="share0p04_fdr0p01",
    ),
}


def testbed_record(calibration: CalibrationRound, env_id: str, size: int, seed: int) -> dict[str, Any]:
    """
    One drop_test warm-up on the testbed, then each setting's mask from the same held-out errors, with its F1, and
    the statistics any other floor could be applied to (per edge the p-value and the mean rise; per variable the error
    with every input and the change's variance).
    """
    import torch as th

    from benchmarks.causal import CONFIG, HORIZONS, MAX_TEST_WINDOWS, TEST_SIZE
    from sb3_invariant_mbrl.offline.evaluate import fresh_world_model
    from sb3_invariant_mbrl.offline.shift import testbed_data
    from sb3_invariant_mbrl.trainers.causal import edge_agreement
    from sb3_invariant_mbrl.trainers.parent_tests import paired_improvement_pvalues, significant_edges
    from sb3_invariant_mbrl.trainers.tested_discovery import FLOOR_REFERENCE_SIZE, decayed_floor

    th.set_num_threads(1)
    data = testbed_data(env_id, [size], TEST_SIZE, max(HORIZONS), MAX_TEST_WINDOWS, seed=seed)
    th.manual_seed(seed)
    world_model = fresh_world_model(
        "causal",
        data.train,
        (0, size),
        seed,
        CONFIG,
        max(HORIZONS),
        discovery="drop_test",  # its warm-up is the same whatever the floor's scale
        warmup_updates=WARMUP_UPDATES + 1,
    )
    for _ in range(WARMUP_UPDATES):
        world_model.update()
    trainer = world_model.trainer
    rule = trainer.discovery
    rule.set_data_size(trainer.data_size)  # as the trainer tells the rule when it fixes the mask
    errors = rule.drop_errors(trainer.model, world_model.sample)
    record: dict[str, Any] = dict(env=env_id, size=size, seed=seed, scored=int(errors.full.shape[0]), f1={}, edges={})
    for setting in calibration.settings():
        scale = errors.change_variance if setting.rise_scale == "variance" else None
        floor = decayed_floor(setting.min_rise, trainer.data_size, setting.decay, FLOOR_REFERENCE_SIZE)
        kept = significant_edges(errors.full, errors.dropped, setting.fdr, floor, rule.free_edges, scale)[0]
        learned = (kept | ~rule.free_edges).cpu().numpy()
        record["f1"][calibration.label(setting)] = edge_agreement(learned, data.parents)["f1"]
        record["edges"][calibration.label(setting)] = int(learned.sum())
    if calibration.name != "rise":  # the first round's records predate these statistics
        record["statistics"] = dict(
            parents=np.asarray(data.parents, dtype=int).tolist(),
            pvalues=paired_improvement_pvalues(errors.full, errors.dropped).tolist(),
            mean_rise=(errors.dropped - errors.full.unsqueeze(-1)).mean(dim=0).tolist(),
            full_error=errors.full.mean(dim=0).tolist(),
            change_variance=errors.change_variance.tolist(),
        )
    return record


def walker_command(calibration: CalibrationRound, device: str = "cpu") -> list[str]:
    """The ``offline shift`` command of the walker stage: MLE and every setting, resumed into the round's CSV."""
    from benchmarks.paper_experiments import offline, resumed_into, shift_scoring

    causal = dict(calibration.comparators)
    for setting in calibration.settings():
        causal[calibration.label(setting)] = dict(
            discovery="drop_test", discovery_kwargs=calibration.discovery_kwargs(setting)
        )
    return offline(
        "shift",
        str(WALKER_BUFFER),
        "--trainers",
        "mle",
        *(f"{name}=causal" for name in causal),
        "--trainer-kwargs",
        json.dumps(causal),
        "--sizes",
        *WALKER_SIZES,
        *shift_scoring([str(seed) for seed in SEEDS]),
        *resumed_into(calibration.walker_csv, ["--threads", "1", "--device", device]),
    )


def collect_command() -> list[str]:
    """``offline collect`` of the Walker2d-v4 buffer, as paper_experiments collects its buffers (seed 0)."""
    from benchmarks.paper_experiments import BUFFER_STEPS, offline

    return offline(
        *("collect", "--env", WALKER, "--steps", str(BUFFER_STEPS), "--learning-starts", "10000", "--seed", "0"),
        *("--output", str(WALKER_BUFFER), "--threads", "1"),
    )


def testbed_f1(calibration: CalibrationRound, records: list[dict[str, Any]]) -> dict[str, dict[str, dict[int, float]]]:
    """Mean F1 over the seeds: setting -> env -> N."""
    means: dict[str, dict[str, dict[int, float]]] = {}
    for name in calibration.labels():
        for env_id in sorted({r["env"] for r in records}):
            for size in sorted({r["size"] for r in records if r["env"] == env_id}):
                runs = [r["f1"][name] for r in records if r["env"] == env_id and r["size"] == size]
                means.setdefault(name, {}).setdefault(env_id, {})[size] = float(np.mean(runs))
    return means


def walker_ratios(calibration: CalibrationRound, rows: list[dict[str, Any]]) -> dict[str, float]:
    """Per setting, the mean over N and seeds of its shifted 1-step error over MLE's (same N and seed)."""
    shifted = {(r["trainer"], r["seed"], r["size"]): r["error"] for r in rows if r["test"] == "shifted" and r["horizon"] == 1}
    ratios: dict[str, float] = {}
    for name in [*calibration.labels(), *(comparator for comparator, _ in calibration.comparators)]:
        pairs = [
            value / shifted[("mle", seed, size)]
            for (trainer, seed, size), value in shifted.items()
            if trainer == name and ("mle", seed, size) in shifted
        ]
        if pairs:
            ratios[name] = float(np.mean(pairs))
    return ratios


def passes_bar(f1: dict[str, dict[str, dict[int, float]]], name: str, envs: list[str]) -> bool:
    """Whether setting ``name`` has a mean F1 of at least :data:`F1_BAR` at every N >= :data:`F1_FROM` on every variant."""
    return all(
        any(size >= F1_FROM for size in f1[name].get(env_id, {}))
        and all(value >= F1_BAR for size, value in f1[name][env_id].items() if size >= F1_FROM)
        for env_id in envs
    )


def choose(
    calibration: CalibrationRound,
    f1: dict[str, dict[str, dict[int, float]]],
    ratios: dict[str, float],
    envs: list[str],
) -> str | None:
    """
    The rule: among the settings that pass the testbed's bar (:func:`passes_bar`), the lowest Walker2d-v4 ratio; within
    :data:`TIE` of it, a variance share before a relative rise, then a constant floor before a decaying one (the
    fourth round's incumbent), then the larger min_rise, then the smaller fdr. None when no setting passes the bar or
    none has a Walker2d-v4 ratio.
    """
    label = calibration.label
    passing = [s for s in calibration.settings() if passes_bar(f1, label(s), envs) and label(s) in ratios]
    if not passing:
        return None
    best = min(ratios[label(setting)] for setting in passing)
    tied = [setting for setting in passing if ratios[label(setting)] <= best + TIE]
    # a variance share before a relative rise (one scale per round before the third), then the sparser mask, then fdr
    return label(max(tied, key=lambda s: (s.rise_scale == "variance", not s.decay, s.min_rise, -s.fdr)))


def separation(records: list[dict[str, Any]]) -> list[str]:
    """
    From the records that keep their statistics: per run, the smallest rise of a true (non-self) edge and the largest
    of a non-edge, as a share of the change's variance and relative to the error, so that one can see which floors
    would separate the two (a Markdown table; no lines without such records).
    """
    rows = []
    for record in sorted(records, key=lambda r: (r["env"], r["size"], r["seed"])):
        if "statistics" not in record:
            continue
        statistics = record["statistics"]
        parents = np.asarray(statistics["parents"], dtype=bool)
        free = ~np.eye(*parents.shape, dtype=bool)
        rise = np.asarray(statistics["mean_rise"])
        share = rise / np.maximum(np.asarray(statistics["change_variance"]), 1e-12)[:, None]
        relative = rise / np.maximum(np.asarray(statistics["full_error"]), 1e-12)[:, None]
        edges, others = parents & free, ~parents & free
        rows.append(
            f"| {record['env']} | {record['size']} | {record['seed']} | {share[edges].min():.4f} | {share[others].max():.4f} "
            f"| {relative[edges].min():.2f} | {relative[others].max():.2f} |"
        )
    if not rows:
        return []
    return [
        "",
        "Which floors would separate the graph (from the records' statistics): per run, the smallest rise of a true edge "
        "and the largest of a non-edge (self-edges are always kept), as a share of the change's variance and relative "
        "to the error with every input.",
        "",
        "| env | N | seed | true edge, least share | non-edge, largest share | true edge, least relative rise "
        "| non-edge, largest relative rise |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]


def per_size(rows: list[dict[str, Any]], trainers: list[str]) -> list[str]:
    """
    Per trainer, slice and horizon, the mean over seeds of its error over MLE's on the same fit, at each Walker2d-v4 N
    (a Markdown table; no lines without fits).
    """
    errors = {(r["trainer"], r["seed"], r["size"], r["test"], r["horizon"]): r["error"] for r in rows}
    sizes = sorted({int(r["size"]) for r in rows})
    lines = []
    for trainer in trainers:
        for test in ("shifted", "in_distribution"):
            for horizon in sorted({int(r["horizon"]) for r in rows}):
                cells = []
                for size in sizes:
                    ratios = [
                        value / errors[("mle", seed, n, t, h)]
                        for (name, seed, n, t, h), value in errors.items()
                        if (name, int(n), t, int(h)) == (trainer, size, test, horizon) and ("mle", seed, n, t, h) in errors
                    ]
                    cells.append(f"{np.mean(ratios):.2f}" if ratios else "-")
                lines.append(f"| {trainer} | {test} | {horizon} | " + " | ".join(cells) + " |")
    if not lines:
        return []
    return [
        "",
        f"Per N on {WALKER} (the error over MLE's on the same fit, mean over the seeds):",
        "",
        "| trainer | slice | H | " + " | ".join(f"N={size}" for size in sizes) + " |",
        "|---|---|---|" + "---|" * len(sizes),
        *lines,
    ]


def table(calibration: CalibrationRound, records: list[dict[str, Any]], rows: list[dict[str, Any]]) -> str:
    """The table and the rule's verdict, from the testbed records and the Walker2d-v4 CSV's rows."""
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS

    f1 = testbed_f1(calibration, records)
    ratios = walker_ratios(calibration, rows)
    expected = len(TESTBED_ENVS) * len(SIZES) * len(SEEDS)
    walker_fits = len({(r["trainer"], r["seed"], r["size"]) for r in rows})
    walker_expected = (1 + len(calibration.comparators) + len(calibration.settings())) * len(WALKER_SIZES) * len(SEEDS)
    command = f"python -m benchmarks.parent_test_calibration --round {calibration.name}"
    lines = [
        f"# Calibrating {calibration.title}",
        "",
        f"Rebuilt by `{command} --stage report` from `benchmarks/results/causal/{calibration.runs.name}/` and "
        f"`{calibration.walker_csv.name}`; the runs by `--stage testbed` and `--stage walker` (`OMP_NUM_THREADS=1`). "
        "The rule, written before the runs:",
        "",
        f"> {calibration.rule}",
        "",
        f"Testbed runs recorded: {len(records)} of {expected}. Walker2d-v4 fits recorded: {walker_fits} of {walker_expected}.",
        "",
        "| setting | " + " | ".join(f"{env_id} F1 (N={size})" for env_id in TESTBED_ENVS for size in SIZES) + " | "
        f"{WALKER} shifted 1-step error / MLE's |",
        "|---|" + "---|" * (len(TESTBED_ENVS) * len(SIZES) + 1),
    ]
    names = calibration.labels()
    for name in names:
        cells = [
            f"{f1[name][env_id][size]:.3f}" if size in f1.get(name, {}).get(env_id, {}) else "-"
            for env_id in TESTBED_ENVS
            for size in SIZES
        ]
        ratio = f"{ratios[name]:.3f}" if name in ratios else "-"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ratio} |")
    for name, _ in calibration.comparators:  # fit on Walker2d-v4 only
        ratio = f"{ratios[name]:.3f}" if name in ratios else "-"
        lines.append(
            f"| {name} (comparator) | " + " | ".join("-" for _ in range(len(TESTBED_ENVS) * len(SIZES))) + f" | {ratio} |"
        )
    testbed_complete = len(records) == expected
    chosen = choose(calibration, f1, ratios, list(TESTBED_ENVS)) if testbed_complete else None
    passing = [name for name in names if testbed_complete and passes_bar(f1, name, list(TESTBED_ENVS))]
    if testbed_complete and not passing:
        worst = {
            name: min((by_size[size], env_id) for env_id, by_size in f1[name].items() for size in by_size if size >= F1_FROM)
            for name in names
        }
        closest = max(value for value, _ in worst.values())
        nearest = ", ".join(f"`{name}` ({worst[name][1]})" for name in names if worst[name][0] == closest)
        verdict = (
            f"No setting keeps the testbed's graph: none reaches a mean F1 of {F1_BAR} at every N >= {F1_FROM} on both "
            f"variants (the closest reach {closest:.3f} at worst: {nearest}), so by the rule none becomes a default, "
            "whatever the Walker2d-v4 fits would give."
        )
    elif not testbed_complete or walker_fits < walker_expected:
        passed = f" Passing the testbed's bar: {', '.join(f'`{name}`' for name in passing)}." if passing else ""
        verdict = "Not decided: the runs are not all recorded yet (the rule is applied to complete runs only)." + passed
    else:
        verdict = f"The rule chooses `{chosen}`." if chosen else "No setting passes the rule: none becomes a default."
        for name, _ in calibration.comparators if chosen else ():
            beats = ratios[chosen] < ratios.get(name, float("inf"))
            verdict += (
                f" Its ratio {ratios[chosen]:.3f} is {'below' if beats else 'not below'} `{name}`'s "
                f"{ratios.get(name, float('nan')):.3f}: {'it becomes' if beats else 'it does not become'} the causal "
                "trainer's default."
            )
        if chosen and calibration.incumbent:
            verdict += (
                " It is the incumbent: the default stays."
                if chosen == calibration.incumbent
                else f" Its ratio {ratios[chosen]:.3f} beats the incumbent `{calibration.incumbent}`'s "
                f"{ratios[calibration.incumbent]:.3f}: it becomes the default once the testbed rows, the Figure 5 "
                "rows, the knee and the cost are measured again with it."
            )
    shown = [chosen] if chosen else [name for name in names if name in ratios]
    comparators = [name for name, _ in calibration.comparators if name in ratios]
    lines += ["", f"**Verdict.** {verdict}", *per_size(rows, [*shown, *comparators]), *separation(records)]
    return "\n".join(lines)


def report(calibration: CalibrationRound) -> str:
    """Rebuild the round's table from what is recorded, and return it."""
    from sb3_invariant_mbrl.offline.report import read_csv

    rows = read_csv(calibration.walker_csv) if calibration.walker_csv.exists() else []
    text = table(calibration, load_records(calibration.runs), rows)
    write_atomically(calibration.output, text + "\n")
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stage", choices=["testbed", "collect", "walker", "report"], required=True)
    parser.add_argument(
        "--round", choices=list(ROUNDS), default="rise", help="the calibration round (rise: the first; share; band; decay)"
    )
    parser.add_argument("--device", default="cpu", help="the walker stage's fits (cpu or cuda)")
    args = parser.parse_args(argv)
    calibration = ROUNDS[args.round]
    if args.stage == "report":
        print(report(calibration))
        return
    if args.stage == "testbed":
        record = partial(testbed_record, calibration)
        part = f"drop_test calibration (testbed, {calibration.name})"
        run_jobs(selection_runs(calibration.run_path, record), part, partial(report, calibration))
        return
    if args.stage == "collect":
        if WALKER_BUFFER.exists():
            print(f"{WALKER_BUFFER.relative_to(ROOT.parent)} exists: nothing to collect.")
            return
        subprocess.run(collect_command(), check=True, cwd=ROOT.parent)
        return
    if not WALKER_BUFFER.exists():
        sys.exit(f"error: {WALKER_BUFFER.relative_to(ROOT.parent)} is missing: run --stage collect first.")
    subprocess.run(walker_command(calibration, args.device), check=True, cwd=ROOT.parent)
    report(calibration)


if __name__ == "__main__":
    main()
