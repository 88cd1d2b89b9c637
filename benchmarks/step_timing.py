"""
Wall seconds per environment step of SAC, SACSVG (horizon 0 and 3) and InvariantSACSVG, with value expansion
on in every timed step, and the cost of one model update against the machine's measured matmul peak.

    OMP_NUM_THREADS=1 python -m benchmarks.step_timing --env HalfCheetah-v4 --steps 500 --repeats 3

(``python benchmarks/timing.py ...``, the old path, runs the same.) Every algorithm uses the CPU-sized configuration of
``compare_algorithms``. Each run takes its
``learning_starts`` random steps untimed; then ``value_expansion_starts`` is set to the current step, so that
**every timed step uses value expansion** (the configuration's own switch at 2000 steps would leave the first
timed steps on SAC's actor loss), and the next ``--steps`` steps are timed. Algorithms and trainers are timed
in turn inside each repeat (interleaved, one thread, one process), so that machine load hits all of them alike;
the tables give medians over repeats, and every ratio is a ratio of medians of the same run.

It also measures, in the same run, the float32 matmul peak (the best ``512x1024 @ 1024x512`` product) and times
one ``update()`` of the MLE and the invariant trainer alone (best of ``--updates`` per repeat, like the peak), at the CPU-sized
and at the reference model size;
the FLOPs of an update (forward and backward) are counted with ``torch.utils.flop_counter.FlopCounterMode``,
which gives the achieved fraction of the peak. ``--device cuda`` synchronises the device around every timed
phase. ``--compile-model`` adds rows with ``compile_model=True`` (SACSVG-H3, InvariantSACSVG-H3 and both trainers alone;
the first calls, which compile, are not timed). ``--expansion-trust RULE ...`` adds rows of SACSVG-H3 and
InvariantSACSVG-H3 with that ``expansion_trust`` rule (``disagreement``, ``disagreement+models``: with
``include_models=True``, ``in_range``, ``error``), and their cost against the same agent without it (issue 24's
target: <= 1.2x).
Writes ``benchmarks/results/timing.md`` (or ``--output``) from its records, written first: ``timing.csv`` (the medians)
and ``timing_settings.json`` (how they were measured). ``--report`` measures nothing and rebuilds the tables from
those records.
"""

import argparse
import csv
import io
import json
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

if not __package__:  # run by its path (python benchmarks/step_timing.py): the package from the repository root
    sys.path[0] = str(Path(__file__).resolve().parents[1])

import torch as th
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.compare_algorithms import ALGORITHMS, make_model
from sb3_invariant_mbrl.algorithms.presets import CPU
from sb3_invariant_mbrl.buffers import TransitionWindows
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.timing import synchronize, time_training_steps
from sb3_invariant_mbrl.trainers import ModelTrainer, make_trainer

#: Trainer sizes whose update cost is compared directly: the benchmark's CPU-sized model and the reference's.
UPDATE_SIZES: dict[str, dict[str, Any]] = {
    "CPU-sized": dict(dynamics_kwargs=CPU["dynamics_kwargs"], batch_size=256),
    "reference": dict(dynamics_kwargs={}, batch_size=512),
}
#: The trainers timed alone: the MLE trainer, the invariant trainer with the paper's critic (one hidden layer of
#: 512, 128 outputs) and with the ``"cpu"`` preset's smaller one (which the InvariantSACSVG-H3 runs use).
TRAINERS: dict[str, tuple[str, dict[str, Any]]] = {
    "mle": ("mle", {}),
    "invariant": ("invariant", {}),
    "invariant, critic 64 -> 32": ("invariant", dict(critic_hidden=(64,), critic_output_dim=32)),
    "invariant, batched pass": ("invariant", dict(fused=True)),
}
#: With ``--compile-model``, the trainers timed alone also compiled.
COMPILED_TRAINERS: dict[str, tuple[str, dict[str, Any]]] = {
    "mle, compiled": ("mle", dict(compile_model=True)),
    "invariant, compiled (batched pass)": ("invariant", dict(compile_model=True)),
}
#: With ``--expansion-trust``, the rules (a row label each) and the constructor arguments that choose them.
TRUST_RULES: dict[str, dict[str, Any]] = {
    "disagreement": dict(expansion_trust="disagreement"),
    "disagreement+models": dict(expansion_trust="disagreement", expansion_trust_kwargs=dict(include_models=True)),
    "in_range": dict(expansion_trust="in_range"),
    "error": dict(expansion_trust="error"),
}
#: The agents timed with each rule, beside their rows without one.
TRUST_AGENTS = ("SACSVG-H3", "InvariantSACSVG-H3")
SIZE_LABELS = {
    "CPU-sized": "CPU-sized (width 64, 1 GRU layer, batch 256)",
    "reference": "reference (width 512, 2 GRU layers, batch 512)",
}
#: The matmul whose best time defines the peak.
PEAK_SHAPE = (512, 1024, 512)

RESULTS = Path(__file__).resolve().parent / "results"
OUTPUT = RESULTS / "timing.md"
#: Training steps taken untimed after the random warm-up, so that first calls (lazy allocation, compilation) are not timed.
WARMUP_TRAINING_STEPS = 20


def matmul_peak(device: str, repeats: int = 50) -> float:
    """FLOP/s of the best ``512x1024 @ 1024x512`` float32 product."""
    m, k, n = PEAK_SHAPE
    a, b = th.randn(m, k, device=device), th.randn(k, n, device=device)
    best = float("inf")
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        a @ b
        synchronize(device)
        best = min(best, time.perf_counter() - start)
    return 2 * m * k * n / best


def seconds_per_step(
    algorithm: str, env_id: str, steps: int, seed: int, device: str, extra: dict[str, Any]
) -> tuple[float, float | None]:
    """Seconds per training env step with value expansion on, and seconds per model update (None without a world model)."""
    model = make_model(algorithm, env_id, seed, device=device, **extra)
    timed = time_training_steps(model, steps, WARMUP_TRAINING_STEPS)
    return timed.seconds_per_step, timed.seconds_per_model_update


def fixed_windows_trainer(
    trainer_name: str, obs_dim: int, action_dim: int, sizes: dict, horizon: int = 3, device: str = "cpu", **kwargs: Any
) -> tuple[ModelTrainer, Callable[[int], TransitionWindows]]:
    """
    A set-up trainer and a sampler that returns the same random windows every call (the cost does not depend on the data).
    """
    th.manual_seed(0)
    trainer = make_trainer(trainer_name, **sizes, **kwargs)
    trainer.setup(obs_dim, action_dim, device)
    batch = sizes["batch_size"]
    windows = TransitionWindows(
        th.randn(horizon + 1, batch, obs_dim, device=device),
        th.rand(horizon, batch, action_dim, device=device) * 2 - 1,
        th.zeros(horizon, batch, device=device),
        th.zeros(horizon, batch, device=device),
    )
    return trainer, lambda n: windows


def update_cost(
    choice: tuple[str, dict[str, Any]], obs_dim: int, action_dim: int, sizes: dict, updates: int, device: str
) -> tuple[float, float]:
    """
    Seconds per ``update()`` of a trainer (``choice``: its name and options, as in :data:`TRAINERS`; best of
    ``updates``), and the FLOPs of one update (forward and backward, counted).
    """
    name, kwargs = choice
    counted, count_sample = fixed_windows_trainer(
        name, obs_dim, action_dim, sizes, device=device, **{**kwargs, "compile_model": False}
    )
    counted.update(count_sample)
    counter = FlopCounterMode(display=False)
    with counter:  # counted on the eager twin: compiled code does the same arithmetic but hides its operators
        counted.update(count_sample)
    trainer, sample = fixed_windows_trainer(name, obs_dim, action_dim, sizes, device=device, **kwargs)
    for _ in range(2):
        trainer.update(sample)
    best = float("inf")
    for _ in range(updates):
        synchronize(device)
        start = time.perf_counter()
        trainer.update(sample)
        synchronize(device)
        best = min(best, time.perf_counter() - start)
    return best, float(counter.get_total_flops())


#: The columns of the CSV record (``kind``: ``env_step``, ``model_update`` or ``matmul_peak``; medians over repeats).
FIELDS = ["kind", "name", "ms", "ratio", "ratio_per_model_step", "ms_model_update", "gflop", "fraction_of_peak", "gflop_per_s"]


def measure(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The timings of one run, as the CSV record's rows (medians over ``args.repeats`` interleaved repeats)."""
    th.set_num_threads(1)
    import gymnasium as gym

    env = gym.make(args.env)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    runs: dict[str, tuple[str, dict[str, Any]]] = {name: (name, {}) for name in ALGORITHMS}
    if args.compile_model:
        runs.update({f"{name} compiled": (name, dict(compile_model=True)) for name in ("SACSVG-H3", "InvariantSACSVG-H3")})
    runs.update({f"{name} trust={rule}": (name, TRUST_RULES[rule]) for rule in args.expansion_trust for name in TRUST_AGENTS})
    trainers = {**TRAINERS, **(COMPILED_TRAINERS if args.compile_model else {})}

    per_step: dict[str, list[float]] = {name: [] for name in runs}
    per_update: dict[str, list[float]] = {name: [] for name in runs}
    lone: dict[tuple[str, str], list[float]] = {(size, trainer): [] for size in UPDATE_SIZES for trainer in trainers}
    flops: dict[tuple[str, str], float] = {}
    peaks: list[float] = []
    for repeat in range(args.repeats):
        peaks.append(matmul_peak(args.device))
        print(f"repeat {repeat}: matmul peak {peaks[-1] / 1e9:.1f} GFLOP/s", flush=True)
        for name, (algorithm, extra) in runs.items():
            step_seconds, update_seconds = seconds_per_step(algorithm, args.env, args.steps, repeat, args.device, extra)
            per_step[name].append(step_seconds)
            if update_seconds is not None:
                per_update[name].append(update_seconds)
            print(f"repeat {repeat} {name}: {1000 * step_seconds:.2f} ms/step", flush=True)
        for size, trainer in lone:
            seconds, flops[size, trainer] = update_cost(
                trainers[trainer], obs_dim, action_dim, UPDATE_SIZES[size], args.updates, args.device
            )
            lone[size, trainer].append(seconds)
            print(f"repeat {repeat} {trainer} update, {size}: {1000 * seconds:.2f} ms", flush=True)

    median = statistics.median
    peak, sac = median(peaks), median(per_step["SAC"])
    rows: list[dict[str, Any]] = []
    for name in runs:
        step = median(per_step[name])
        update = 1000 * median(per_update[name]) if per_update[name] else None
        rows.append(dict(kind="env_step", name=name, ms=1000 * step, ratio=step / sac, ms_model_update=update))
    for size in UPDATE_SIZES:
        mle = median(lone[size, "mle"])
        for trainer in trainers:
            seconds = median(lone[size, trainer])
            steps = 1 if trainer.startswith("mle") else 2
            rows.append(
                dict(
                    kind="model_update",
                    name=f"{trainer}, {size}",
                    ms=1000 * seconds,
                    ratio=seconds / mle,
                    ratio_per_model_step=seconds / steps / mle,
                    gflop=flops[size, trainer] / 1e9,
                    fraction_of_peak=flops[size, trainer] / seconds / peak,
                )
            )
    rows.append(dict(kind="matmul_peak", name="float32 512x1024@1024x512", gflop_per_s=peak / 1e9))
    return rows


def run_settings(args: argparse.Namespace) -> dict[str, Any]:
    """What the tables say about how they were measured, kept beside the CSV (``<output>_settings.json``)."""
    return {
        "command": "OMP_NUM_THREADS=1 python -m benchmarks.step_timing " + shlex.join(sys.argv[1:]),
        "env": args.env,
        "steps": args.steps,
        "repeats": args.repeats,
        "updates": args.updates,
        "device": args.device,
        "warmup_training_steps": WARMUP_TRAINING_STEPS,
    }


def render(rows: list[dict[str, Any]], settings: dict[str, Any], output: Path) -> str:
    """The tables ``output`` of :func:`measure`'s rows (as read back from the CSV) and the run's :func:`run_settings`."""
    steps = [row for row in rows if row["kind"] == "env_step"]
    updates = [row for row in rows if row["kind"] == "model_update"]
    peak = next(row["gflop_per_s"] for row in rows if row["kind"] == "matmul_peak")
    step = {row["name"]: row for row in steps}
    update = {tuple(row["name"].rsplit(", ", 1)): row for row in updates}
    env, repeats = settings["env"], settings["repeats"]
    csv_path, settings_path = record_paths(output)
    report = "python -m benchmarks.step_timing --report"
    report += "" if output.resolve() == OUTPUT else f" --output {shown_path(output)}"
    lines = [
        f"Measured with `{settings['command']}`; `{report}` rebuilds this file from `{csv_path.name}` and "
        f"`{settings_path.name}`.",
        "",
        f"#### Time per environment step on {env}, value expansion on in every timed step",
        "",
        f"({settings['steps']} timed training steps after the random warm-up and {settings['warmup_training_steps']} "
        f"untimed ones, median of {repeats} interleaved repeats, one process, one thread, device {settings['device']})",
        "",
        "| algorithm | ms / env step | x SAC | ms / model update |",
        "|---|---|---|---|",
    ]
    for row in steps:
        model_update = "-" if row["ms_model_update"] is None else f"{row['ms_model_update']:.2f}"
        lines.append(f"| {row['name']} | {row['ms']:.2f} | {row['ratio']:.2f}x | {model_update} |")
    lines += [
        "",
        f"#### One model update alone on {env}'s sizes (windows of 3 transitions; per repeat the best of "
        f"{settings['updates']} updates, then the median over {repeats} repeats)",
        "",
        f"Matmul peak measured in this run: {peak:.1f} GFLOP/s (best {PEAK_SHAPE[0]}x{PEAK_SHAPE[1]} @ "
        f"{PEAK_SHAPE[1]}x{PEAK_SHAPE[2]} float32 product, median over repeats).",
        "",
        'An invariant ``update()`` steps both models (``update_models="both"``), so it is also compared per model',
        "gradient step (half an update); the FLOP ratio is the ratio the arithmetic alone sets at equal efficiency.",
        "",
        "| model size | trainer | ms / update | GFLOP / update | GFLOP/s | of peak | time x MLE, per update | per model step "
        "| FLOP x MLE |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (trainer, size), row in update.items():
        lines.append(
            f"| {SIZE_LABELS[size]} | {trainer} | {row['ms']:.2f} | {row['gflop']:.3f} "
            f"| {row['gflop'] / row['ms'] * 1000:.1f} | {row['fraction_of_peak']:.0%} | {row['ratio']:.2f}x "
            f"| {row['ratio_per_model_step']:.2f}x "
            f"| {row['gflop'] / update['mle', size]['gflop']:.2f}x |"
        )
    invariant, reference = update["invariant", "CPU-sized"], update["invariant", "reference"]
    in_training = step["InvariantSACSVG-H3"]["ms_model_update"] / step["SACSVG-H3"]["ms_model_update"]
    lines += [
        "",
        "Against the targets of issue 14 (ratios of medians of this run):",
        "",
        f"- InvariantSACSVG-H3's trainer vs the MLE trainer per model update: {invariant['ratio']:.2f}x alone at the CPU "
        f"size (target <= 1.5x; {invariant['ratio_per_model_step']:.2f}x per model step), {in_training:.2f}x inside "
        f"training, {reference['ratio']:.2f}x at the reference size (target <= 1.2x; {reference['ratio_per_model_step']:.2f}x "
        "per model step).",
        f"- SACSVG-H3: {step['SACSVG-H3']['ratio']:.2f}x SAC per env step (target <= 1.5x); InvariantSACSVG-H3: "
        f"{step['InvariantSACSVG-H3']['ratio']:.2f}x (target <= 2.0x).",
        f"- Fraction of the matmul peak of one MLE update: {update['mle', 'reference']['fraction_of_peak']:.0%} at the "
        f"reference size (target >= 75%), {update['mle', 'CPU-sized']['fraction_of_peak']:.0%} at the CPU size "
        "(target >= 40%).",
        f"- SACSVG with horizon 0: {step['SACSVG-H0']['ratio']:.2f}x SAC per env step (target <= 1.05x).",
    ]
    for label, row in step.items():
        if " trust=" in label:
            agent = label.split(" trust=")[0]
            lines.append(
                f"- {label}: {row['ratio'] / step[agent]['ratio']:.2f}x {agent} per env step (issue 24's target <= 1.2x)."
            )
    return "\n".join(lines) + "\n"


def shown_path(path: Path) -> str:
    """``path`` as a reader types it: from the repository root where it lies below it."""
    path = path.resolve()
    return str(path.relative_to(RESULTS.parents[1])) if path.is_relative_to(RESULTS.parents[1]) else str(path)


def record_paths(output: Path) -> tuple[Path, Path]:
    """The CSV record and the settings file of the tables ``output``."""
    return output.with_suffix(".csv"), output.with_name(output.stem + "_settings.json")


def read_record(output: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The rows (numbers as floats, empty cells as None) and the settings of the tables ``output``."""
    csv_path, settings_path = record_paths(output)
    with csv_path.open(newline="") as handle:
        rows = [
            {key: value if key in ("kind", "name") else (float(value) if value else None) for key, value in row.items()}
            for row in csv.DictReader(handle)
        ]
    return rows, json.loads(settings_path.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v4")
    parser.add_argument("--steps", type=int, default=500, help="timed training env steps per algorithm and repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--updates", type=int, default=10, help="model updates timed per trainer, size and repeat")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument(
        "--compile-model", action="store_true", help="also time the model-based algorithms with compile_model=True"
    )
    parser.add_argument(
        "--expansion-trust",
        nargs="+",
        default=[],
        choices=list(TRUST_RULES),
        help="also time SACSVG-H3 and InvariantSACSVG-H3 with these expansion_trust rules",
    )
    parser.add_argument("--output", type=Path, default=OUTPUT)
    parser.add_argument(
        "--report", action="store_true", help="measure nothing: rebuild --output from its CSV and settings records"
    )
    args = parser.parse_args()
    csv_path, settings_path = record_paths(args.output)
    if args.report:
        missing = [str(path) for path in (csv_path, settings_path) if not path.exists()]
        if missing:
            parser.error(f"--report: no record {' or '.join(missing)}; run the measurement first (without --report)")
        rows, settings = read_record(args.output)
    else:
        if th.device(args.device).type == "cuda" and not th.cuda.is_available():
            parser.error("--device cuda: no CUDA device is available here")
        if not args.output.parent.is_dir():
            parser.error(f"the output folder {args.output.parent} does not exist")
        table = io.StringIO()
        writer = csv.DictWriter(table, fieldnames=FIELDS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(measure(args))
        write_atomically(csv_path, table.getvalue())
        write_atomically(settings_path, json.dumps(run_settings(args), indent=1) + "\n")
        rows, settings = read_record(args.output)  # the tables are what the records rebuild
    text = render(rows, settings, args.output)
    print(text, end="")
    write_atomically(args.output, text)


if __name__ == "__main__":
    main()
