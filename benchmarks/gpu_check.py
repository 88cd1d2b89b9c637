"""
The GPU check (issue 25, item 19): on a machine with a CUDA device, in under 8 minutes, run the tests that need
CUDA, then time the paper preset on HalfCheetah-v4 and Humanoid-v4 against SB3's SAC on the same device, and
write a small record.

    python -m benchmarks.gpu_check              # on a GPU machine, from the repository root
    python -m benchmarks.gpu_check --dry-run    # anywhere: small sizes on the CPU, record in a temporary folder

1. **Tests**: ``pytest -m cuda`` on :data:`CUDA_TEST_FILES` (the tests marked ``cuda``: the batched invariant pass,
   ``compile_model=True`` with CUDA graphs, ``python -m benchmarks.step_timing --device cuda``), counted from
   pytest's JUnit report. Without CUDA they skip, so ``--dry-run`` runs the step but checks nothing on a GPU.
2. **Time per env step**, value expansion on in every timed step (``sb3_invariant_mbrl.timing.time_training_steps``):
   the ``"paper"`` preset (actor and critic 4 x 512, batch 1024, GRU model 2 x 512, 4 model updates per step,
   horizon 3) as SACSVG-H3 and InvariantSACSVG-H3, eager (the invariant trainer's two model steps one after the
   other), with the batched pass (``fused=True``) and compiled (``compile_model=True``: CUDA graphs, batched pass),
   against SB3's SAC with the preset's networks, batch, learning rate and temperature. Each row: its random steps
   and ``--warmup-steps`` training steps untimed (compilation happens there), then ``--steps`` timed. A compiled
   row whose compilation fell back to eager says so (``fell_back``): its time is then an eager time.

Rows run eager first, then compiled (the slow ones to start); a row is not started once ``--time-limit`` seconds
have passed since the start, and is recorded as skipped. The record (``benchmarks/results/gpu_check.json`` and a
table in ``gpu_check.md``) is rewritten atomically after the tests and after every row, so a run cut short keeps
what it measured. Without CUDA it refuses in one line, unless ``--dry-run``: the CPU, the ``"cpu"`` preset,
Pendulum-v1, a few steps, the record in a temporary folder unless ``--output`` is given.
"""

import argparse
import copy
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
import xml.etree.ElementTree as ElementTree
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch as th

from benchmarks.machine import machine_stamp
from sb3_invariant_mbrl.algorithms.presets import SAC_SVG_PRESETS
from sb3_invariant_mbrl.compilation import COMPILED_METHODS, CompiledFunction
from sb3_invariant_mbrl.files import write_atomically
from sb3_invariant_mbrl.timing import time_training_steps

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results"
#: The test files that hold tests marked ``cuda`` (a test checks that no other file has one).
CUDA_TEST_FILES = ("tests/test_fused_invariant.py", "tests/test_compilation.py", "tests/test_gpu_check.py")
ENVS = ("HalfCheetah-v4", "Humanoid-v4")
#: SB3's SAC takes these settings of the preset (networks, batch, learning rate, temperature).
SAC_SETTINGS = ("learning_rate", "batch_size", "ent_coef", "policy_kwargs")
#: The timed agents, in the order they run: (algorithm, keyword arguments), each with the preset's settings
#: (``"paper"``; ``"cpu"`` in the dry run).
EAGER_AGENTS: dict[str, tuple[str, dict[str, Any]]] = {
    "SAC": ("SAC", {}),
    "SACSVG-H3": ("SACSVG", dict(horizon=3)),
    "InvariantSACSVG-H3": ("InvariantSACSVG", dict(horizon=3, model_trainer_kwargs=dict(fused=False))),
    "InvariantSACSVG-H3 fused": ("InvariantSACSVG", dict(horizon=3, model_trainer_kwargs=dict(fused=True))),
}
COMPILED_AGENTS: dict[str, tuple[str, dict[str, Any]]] = {
    "SACSVG-H3 compiled": ("SACSVG", dict(horizon=3, compile_model=True)),
    "InvariantSACSVG-H3 compiled": ("InvariantSACSVG", dict(horizon=3, compile_model=True)),
}


def junit_summary(path: Path) -> dict[str, Any]:
    """Counts (passed, failed, errors, skipped) and the names of the failed and skipped tests in a JUnit report."""
    summary: dict[str, Any] = {"passed": 0, "failed": 0, "errors": 0, "skipped": 0, "failures": [], "skips": []}
    for case in ElementTree.parse(path).getroot().iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        outcome = next((child.tag for child in case if child.tag in ("failure", "error", "skipped")), None)
        if outcome is None:
            summary["passed"] += 1
        elif outcome == "skipped":
            summary["skipped"] += 1
            summary["skips"].append(name)
        else:
            summary["failed" if outcome == "failure" else "errors"] += 1
            summary["failures"].append(name)
    return summary


def repo_environment() -> dict[str, str]:
    """This process's environment with the repository first on ``PYTHONPATH`` (an uninstalled clone imports too)."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


def run_cuda_tests(timeout: float) -> dict[str, Any]:
    """``pytest -m cuda`` on :data:`CUDA_TEST_FILES` in a subprocess: its summary, exit code and wall seconds."""
    with tempfile.TemporaryDirectory() as folder:
        report = Path(folder) / "junit.xml"
        command = [sys.executable, "-m", "pytest", "-m", "cuda", "-v", "-p", "no:cacheprovider", f"--junitxml={report}"]
        start = time.perf_counter()
        try:
            completed = subprocess.run(
                [*command, *CUDA_TEST_FILES], cwd=REPO, env=repo_environment(), capture_output=True, text=True, timeout=timeout
            )
        except subprocess.TimeoutExpired as error:  # no JUnit report then: keep the verbose lines of what finished
            partial = error.stdout.decode() if isinstance(error.stdout, bytes) else error.stdout or ""
            note = f"timed out after {timeout:.0f} s"
            return {"returncode": None, "seconds": time.perf_counter() - start, "note": note, "output_tail": partial[-3000:]}
        result: dict[str, Any] = {"returncode": completed.returncode, "seconds": time.perf_counter() - start}
        if report.exists():
            result.update(junit_summary(report))
        if completed.returncode not in (0, 5):  # 5: no test collected
            result["output_tail"] = completed.stdout[-3000:] + completed.stderr[-1000:]
        return result


def make_agent(label: str, env_id: str, device: str, preset: str, random_steps: int, buffer_size: int) -> Any:
    """The agent of ``label`` (:data:`EAGER_AGENTS` or :data:`COMPILED_AGENTS`) with the settings of ``preset``, seed 0."""
    from stable_baselines3 import SAC

    from sb3_invariant_mbrl import SACSVG, InvariantSACSVG

    algorithm, kwargs = {**EAGER_AGENTS, **COMPILED_AGENTS}[label]
    common = dict(learning_starts=random_steps, buffer_size=buffer_size, seed=0, device=device)
    if algorithm == "SAC":
        # copies: SB3 writes use_sde into the policy_kwargs it is given, which would change the preset table itself
        settings = {key: copy.deepcopy(SAC_SVG_PRESETS[preset][key]) for key in SAC_SETTINGS}
        return SAC("MlpPolicy", env_id, **settings, **common)
    cls = InvariantSACSVG if algorithm == "InvariantSACSVG" else SACSVG
    return cls(env_id, preset=preset, **kwargs, **common)


def fallen_back(model: Any) -> list[str]:
    """The compiled functions of ``model`` and its trainer that fell back to eager code."""
    trainer = getattr(model, "model_trainer", None)
    functions = [vars(model).get(name) for name in COMPILED_METHODS] + list(getattr(trainer, "_compiled", {}).values())
    return sorted(f.name for f in functions if isinstance(f, CompiledFunction) and f.compiled is None)


def time_row(label: str, env_id: str, args: argparse.Namespace) -> dict[str, Any]:
    """One timed row of the record."""
    row: dict[str, Any] = {"env": env_id, "agent": label}
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        buffer_size = args.random_steps + args.warmup_steps + args.steps + 100
        model = make_agent(label, env_id, args.device, args.preset, args.random_steps, buffer_size)
        timed = time_training_steps(model, args.steps, args.warmup_steps)
    row.update(
        ms_per_env_step=1000 * timed.seconds_per_step,
        ms_per_model_update=None if timed.seconds_per_model_update is None else 1000 * timed.seconds_per_model_update,
        warmup_seconds=timed.warmup_seconds,
        seconds=time.perf_counter() - start,
    )
    if label in COMPILED_AGENTS:
        row["fell_back"] = fallen_back(model)
    messages = {str(w.message).splitlines()[0][:300] for w in caught if issubclass(w.category, RuntimeWarning)}
    if messages:
        row["warnings"] = sorted(messages)[:5]
    return row


def markdown(record: dict[str, Any]) -> str:
    """The record as a short table per env, with the test summary above it."""
    tests = record.get("tests")
    lines = [
        "# GPU check (`python -m benchmarks.gpu_check`)",
        "",
        f"{record['device']}, torch {record['torch']} (CUDA {record['cuda']}), commit {record['commit']}, {record['date']}"
        + (" -- **dry run: the cpu preset on a CPU, a few steps, not a measurement**" if record["dry_run"] else ""),
        "",
    ]
    if tests is not None:
        counts = ", ".join(f"{tests.get(key, 0)} {key}" for key in ("passed", "failed", "errors", "skipped"))
        note = f"; {tests['note']}" if "note" in tests else ""
        lines += [f"Tests marked `cuda`: {counts} ({tests['seconds']:.0f} s){note}."]
        lines += [f"- failed: `{name}`" for name in tests.get("failures", [])]
        lines.append("")
    settings = record["settings"]
    lines += [
        f"Time per env step, preset `{settings['preset']}`, value expansion on: {settings['steps']} timed steps after "
        f"{settings['random_steps']} random and {settings['warmup_steps']} untimed training steps, seed 0, one run each.",
        "",
    ]
    for env_id in settings["envs"]:
        rows = [row for row in record["timings"] if row["env"] == env_id]
        sac = next((row["ms_per_env_step"] for row in rows if row["agent"] == "SAC" and "ms_per_env_step" in row), None)
        lines += [
            f"| {env_id} | ms / env step | x SAC | ms / model update | untimed warm-up (s) | notes |",
            "|---|---|---|---|---|---|",
        ]
        for row in rows:
            if "ms_per_env_step" not in row:
                lines.append(f"| {row['agent']} | - | - | - | - | {row.get('note', '')} |")
                continue
            ratio = "-" if sac is None else f"{row['ms_per_env_step'] / sac:.2f}x"
            update = "-" if row["ms_per_model_update"] is None else f"{row['ms_per_model_update']:.2f}"
            notes = "; ".join(
                ([f"fell back to eager: {', '.join(row['fell_back'])}"] if row.get("fell_back") else [])
                + row.get("warnings", [])
            )
            step, warmup = f"{row['ms_per_env_step']:.2f}", f"{row['warmup_seconds']:.1f}"
            lines.append(f"| {row['agent']} | {step} | {ratio} | {update} | {warmup} | {notes} |")
        lines.append("")
    if not record["complete"]:
        lines.append("**Incomplete**: the run was cut short; the rows above are those it finished.")
    return "\n".join(lines).rstrip() + "\n"


def save(record: dict[str, Any], output: Path) -> None:
    """Write the record's ``.json`` and its ``.md`` table, each atomically (never a torn file)."""
    write_atomically(output, json.dumps(record, indent=1) + "\n")
    write_atomically(output.with_suffix(".md"), markdown(record))


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dry-run", action="store_true", help="cpu preset, CPU, Pendulum-v1, few steps")
    parser.add_argument("--envs", nargs="+", help=f"envs to time (default: {' '.join(ENVS)}; dry run: Pendulum-v1)")
    parser.add_argument("--steps", type=int, help="timed env steps per row (default 100; dry run 10)")
    parser.add_argument("--warmup-steps", type=int, help="untimed training steps per row (default 10; dry run 3)")
    parser.add_argument("--random-steps", type=int, help="untimed random steps per row (default 1000; dry run 60)")
    parser.add_argument("--time-limit", type=float, default=420.0, help="seconds after which no new row starts")
    parser.add_argument("--tests-timeout", type=float, default=300.0, help="seconds the CUDA tests may take")
    parser.add_argument("--skip-tests", action="store_true", help="time only")
    parser.add_argument("--output", type=Path, help="the record's .json (default benchmarks/results/gpu_check.json)")
    args = parser.parse_args(argv)
    defaults = dict(envs=["Pendulum-v1"], steps=10, warmup_steps=3, random_steps=60) if args.dry_run else {}
    defaults = {**dict(envs=list(ENVS), steps=100, warmup_steps=10, random_steps=1000), **defaults}
    for name, value in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    if min(args.steps, args.warmup_steps + 1, args.random_steps) < 1:
        parser.error("--steps and --random-steps must be >= 1, --warmup-steps >= 0")
    if args.output is None:
        args.output = (Path(tempfile.mkdtemp(prefix="gpu_check_")) if args.dry_run else RESULTS) / "gpu_check.json"
    if not args.output.parent.is_dir():
        parser.error(f"the output folder {args.output.parent} does not exist")
    args.device, args.preset = ("cpu", "cpu") if args.dry_run else ("cuda", "paper")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.dry_run and not th.cuda.is_available():
        print(
            "gpu_check: no CUDA device here (torch.cuda.is_available() is False); run it on a machine with a GPU, "
            "or add --dry-run for the small CPU mode.",
            file=sys.stderr,
        )
        return 2
    start = time.perf_counter()
    stamp = machine_stamp()  # one git call: the record's commit is the stamp's
    record: dict[str, Any] = {
        "command": "python -m benchmarks.gpu_check " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": stamp["commit"],
        "torch": th.__version__,
        "cuda": th.version.cuda,
        "device": th.cuda.get_device_name() if args.device == "cuda" else "CPU",
        "machine": stamp,
        "dry_run": args.dry_run,
        "settings": {
            key: getattr(args, key) for key in ("preset", "envs", "steps", "warmup_steps", "random_steps", "time_limit")
        },
        "tests": None,
        "timings": [],
        "complete": False,
    }
    if not args.skip_tests:
        print(f"gpu_check: pytest -m cuda on {len(CUDA_TEST_FILES)} files ...", flush=True)
        record["tests"] = run_cuda_tests(args.tests_timeout)
        save(record, args.output)
    plan = [(env_id, label) for agents in (EAGER_AGENTS, COMPILED_AGENTS) for label in agents for env_id in args.envs]
    for env_id, label in plan:
        if time.perf_counter() - start > args.time_limit:
            record["timings"].append({"env": env_id, "agent": label, "note": f"skipped: --time-limit {args.time_limit:g} s"})
        else:
            print(f"gpu_check: timing {label} on {env_id} ...", flush=True)
            record["timings"].append(time_row(label, env_id, args))
        save(record, args.output)
    record["complete"] = True
    record["seconds"] = time.perf_counter() - start
    save(record, args.output)
    print(markdown(record))
    print(f"gpu_check: wrote {args.output} and {args.output.with_suffix('.md')}")
    tests = record["tests"]
    return 1 if tests is not None and (tests.get("failed") or tests.get("errors") or tests["returncode"] not in (0, 5)) else 0


if __name__ == "__main__":
    sys.exit(main())
