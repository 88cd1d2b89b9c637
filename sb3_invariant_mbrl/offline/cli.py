"""``python -m sb3_invariant_mbrl.offline {collect,evaluate,mask}``: model test error from saved replay buffers."""

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from sb3_invariant_mbrl import cli_args
from sb3_invariant_mbrl.cli_args import OneLineErrorParser, nonnegative_int, positive_float, positive_int

DESCRIPTION = """\
Model test error from saved SB3 replay buffers or local Minari datasets, without any environment interaction.

  collect   train an SB3 off-policy agent and save its replay buffer (the data)
  evaluate  fit model trainers on the first N transitions of a buffer and score their H-step
            open-loop error on later, held-out transitions (test error vs. number of samples)
  mask      the spurious-correlation experiment on a Humanoid buffer: predict the left knee
            with groups of joints masked from the model's input
  shift     model error under a policy shift, on the ground-truth testbed (with each model's
            reliance on non-parent inputs) or on a buffer (fit on early data, score on late)

Run `python -m sb3_invariant_mbrl.offline COMMAND --help` for each command's options.
"""

EPILOG = """\
example:
  python -m sb3_invariant_mbrl.offline collect --env Hopper-v4 --steps 50000 --output data/hopper.pkl
  python -m sb3_invariant_mbrl.offline evaluate data/hopper.pkl --sizes 5000 10000 20000 --test-size 5000
  python -m sb3_invariant_mbrl.offline collect --env Humanoid-v4 --steps 20000 --output data/humanoid.pkl
  python -m sb3_invariant_mbrl.offline mask data/humanoid.pkl --env Humanoid-v4
  python -m sb3_invariant_mbrl.offline shift SpuriousCorrelation-v0 --sizes 1000 4000 --seeds 0 1 2 3 4
  python -m sb3_invariant_mbrl.offline shift data/hopper.pkl --sizes 10000 --test-size 5000
  python -m sb3_invariant_mbrl.offline parents data/humanoid.pkl --env Humanoid-v4 --seeds 0 1 2 --output parents.npz
  python -m sb3_invariant_mbrl.offline collect --env Hopper-v4 --steps 50000 --format minari --output sb3/hopper/sac-v0
  python -m sb3_invariant_mbrl.offline evaluate sb3/hopper/sac-v0 --sizes 5000 10000 20000 --test-size 5000
"""


SOURCE_HELP = (
    "replay buffer file written by model.save_replay_buffer or `collect`, or a Minari dataset: a local dataset id "
    "(e.g. mujoco/pendulum/expert-v0; never downloaded) or its directory; Minari needs pip install "
    "'sb3_invariant_mbrl[minari]'"
)


# ---------------------------------------------------------------- argument checks (argparse types)
# Each one turns a bad value into a one-line "argument --x: ..." error before any work starts; the generic
# ones (positive_int, ...) live in sb3_invariant_mbrl.cli_args.


def torch_device(text: str) -> str:
    """A torch device this machine has (``auto``: ``cuda`` when available, else ``cpu``)."""
    import torch as th

    if text == "auto":
        return "cuda" if th.cuda.is_available() else "cpu"
    try:
        device = th.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"not a torch device: {text!r}; use cpu, cuda, cuda:N or auto") from None
    if device.type == "cuda":
        if not th.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text}: CUDA is not available here (torch {th.__version__}); use --device cpu")
        if device.index is not None and device.index >= th.cuda.device_count():
            raise argparse.ArgumentTypeError(f"{text}: this machine has {th.cuda.device_count()} CUDA device(s)")
    elif device.type == "mps" and not th.backends.mps.is_available():
        raise argparse.ArgumentTypeError(f"{text}: MPS is not available here; use --device cpu")
    return text


def trainer_name(text: str) -> str:
    """A trainer name or ``module:Class`` that resolves to a ModelTrainer (kept as given: it names the CSV rows)."""
    from sb3_invariant_mbrl.offline.errors import OfflineInputError
    from sb3_invariant_mbrl.offline.evaluate import resolve_trainer

    try:
        resolve_trainer(text)
    except OfflineInputError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def env_id(text: str) -> str:
    """A registered Gymnasium env id."""
    import gymnasium as gym

    try:
        gym.spec(text)
    except gym.error.Error as error:
        raise argparse.ArgumentTypeError(f"{error} (a registered Gymnasium id such as Humanoid-v4)") from None
    return text


def json_dict(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"not valid JSON ({error}): {text}") from error
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text}")
    return value


def _fit_options() -> argparse.ArgumentParser:
    """Options shared by ``evaluate`` and ``mask``: how each model is fit and scored."""
    parser = OneLineErrorParser(add_help=False)
    group = parser.add_argument_group("model fitting (the same for every run)")
    group.add_argument("--updates", type=positive_int, default=2000, help="model updates per fit (default: %(default)s)")
    group.add_argument(
        "--updates-per-model",
        action="store_true",
        help=(
            "count --updates per dynamics model: the invariant trainer, which steps one of its two models per update, "
            "gets twice the update calls, so each model takes about as many gradient steps as the MLE model"
        ),
    )
    group.add_argument("--batch-size", type=positive_int, default=256, help="windows per update (default: %(default)s)")
    group.add_argument("--lr", type=positive_float, default=1e-3, help="Adam learning rate (default: %(default)s)")
    group.add_argument(
        "--hidden",
        type=positive_int,
        default=128,
        help="width of the encoder's 2 hidden layers, its output and the GRU (default: %(default)s)",
    )
    group.add_argument("--gru-layers", type=positive_int, default=1, help="stacked GRU layers (default: %(default)s)")
    group.add_argument(
        "--seeds",
        type=nonnegative_int,
        nargs="+",
        default=[0, 1, 2],
        help="seeds of the model initialization and window sampling (default: 0 1 2)",
    )
    group.add_argument(
        "--device", type=torch_device, default="cpu", help="torch device: cpu, cuda, cuda:N or auto (default: %(default)s)"
    )
    scoring = parser.add_argument_group("scoring")
    scoring.add_argument("--test-size", type=positive_int, default=1000, help="held-out transitions (default: %(default)s)")
    scoring.add_argument(
        "--max-test-windows",
        type=positive_int,
        default=2000,
        help="at most this many held-out windows, spread evenly (default: %(default)s)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's choice)")
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="python -m sb3_invariant_mbrl.offline",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    fit = _fit_options()

    collect = commands.add_parser(
        "collect",
        help="train an SB3 off-policy agent and save its replay buffer",
        description=(
            "Train an SB3 off-policy agent on ENV for STEPS environment steps and save its replay buffer with "
            "model.save_replay_buffer (a pickled ReplayBuffer, readable by `evaluate` and `mask`)."
        ),
    )
    collect.add_argument(
        "--env", type=env_id, required=True, help="Gymnasium env id, e.g. Pendulum-v1, HalfCheetah-v4, Humanoid-v4"
    )
    collect.add_argument("--steps", type=positive_int, required=True, help="environment steps (transitions over all envs)")
    collect.add_argument(
        "--output",
        required=True,
        help="path of the buffer file (.pkl is added when missing); with --format minari, "
        "the Minari dataset id, e.g. sb3/pendulum/sac-v0",
    )
    collect.add_argument(
        "--format",
        choices=["sb3", "minari"],
        default="sb3",
        help=(
            "sb3: SB3's pickled ReplayBuffer; minari: a Minari dataset in Minari's local storage (MINARI_DATASETS_PATH, "
            "default "
            "~/.minari/datasets), needs pip install 'sb3_invariant_mbrl[minari]' (default: %(default)s)"
        ),
    )
    collect.add_argument(
        "--algo",
        default="sac",
        choices=["sac", "td3", "ddpg", "tqc"],
        help="off-policy algorithm; tqc needs sb3-contrib (default: %(default)s)",
    )
    collect.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of the agent and the envs (default: %(default)s)"
    )
    collect.add_argument("--n-envs", type=positive_int, default=1, help="parallel envs (default: %(default)s)")
    collect.add_argument(
        "--buffer-size", type=positive_int, help="transitions the buffer keeps (default: --steps, so none is overwritten)"
    )
    collect.add_argument(
        "--learning-starts",
        type=nonnegative_int,
        help="random-action steps before learning (default: the algorithm's); "
        "--learning-starts equal to --steps gives a buffer of random actions",
    )
    collect.add_argument(
        "--algo-kwargs",
        type=json_dict,
        default={},
        help='further constructor arguments as JSON, e.g. \'{"policy_kwargs": {"net_arch": [64, 64]}}\'',
    )
    collect.add_argument(
        "--device", type=torch_device, default="cpu", help="torch device: cpu, cuda, cuda:N or auto (default: %(default)s)"
    )
    collect.add_argument("--no-progress", action="store_true", help="no progress bar")
    collect.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's choice)")

    evaluate = commands.add_parser(
        "evaluate",
        parents=[fit],
        help="test model error against the number of samples (Figure 5)",
        description=(
            "For each trainer, seed and size N: fit the world model from scratch on the first N transitions in time "
            "order (normalizer fit there too; training windows of max(--horizons) transitions drawn only from there) and "
            "score the k-step open-loop error, k in --horizons, on held-out transitions. Writes a CSV "
            "(trainer, seed, size, horizon, error, raw_error; error on normalized states, raw_error in the observation's "
            "units) and a figure of mean test error and standard error over seeds against N, one panel per horizon."
        ),
    )
    evaluate.add_argument("buffer", help=SOURCE_HELP)
    evaluate.add_argument(
        "--trainers",
        type=trainer_name,
        nargs="+",
        default=["mle", "invariant"],
        help="trainer names or 'module:Class' of your ModelTrainer subclass (default: mle invariant)",
    )
    evaluate.add_argument("--sizes", type=positive_int, nargs="+", required=True, help="training sizes N (transitions)")
    evaluate.add_argument(
        "--horizons", type=positive_int, nargs="+", default=[1, 3, 5], help="prediction horizons scored (default: 1 3 5)"
    )
    evaluate.add_argument(
        "--test-slice",
        choices=["end", "next"],
        default="end",
        help=(
            "held-out data: 'end' = the last --test-size transitions of the buffer, one test set for every size, never "
            "overlapping the largest training set; 'next' = the --test-size transitions right after each training set "
            "(default: %(default)s)"
        ),
    )
    evaluate.add_argument("--output", default="model_error.csv", help="CSV path (default: %(default)s)")
    evaluate.add_argument("--figure", help="figure path (default: the CSV path with .png)")
    evaluate.add_argument("--raw", action="store_true", help="plot raw_error instead of the normalized error")

    mask = commands.add_parser(
        "mask",
        parents=[fit],
        help="spurious-correlation experiment on a Humanoid buffer (Figure 4)",
        description=(
            "Predict one state variable (default: the left knee's position) with groups of joints zeroed in the model's "
            "input: No_Mask (none), Mask (left_shoulder1, left_shoulder2, left_elbow) and Mask_2 (left_hip_x, left_hip_y, "
            "left_hip_z, left_knee), each joint's qpos and qvel entries, indices read from ENV's MuJoCo model. One MLE model "
            "per scheme and seed is fit on the whole state and scored on the target variable on the last --test-size "
            "transitions, every --eval-every updates. Writes a CSV (scheme, seed, updates, horizon, error, raw_error) and "
            "a figure of test error against updates (mean, 1 std. dev. shaded), one panel per horizon."
        ),
    )
    mask.add_argument("buffer", help=f"data of a Humanoid env (v4 or v5): {SOURCE_HELP}")
    mask.add_argument(
        "--env",
        type=env_id,
        default="Humanoid-v4",
        help="env id the buffer was collected on, for its MuJoCo model (default: %(default)s)",
    )
    mask.add_argument("--target-joint", default="left_knee", help="joint whose position is predicted (default: %(default)s)")
    mask.add_argument(
        "--schemes",
        nargs="+",
        default=["No_Mask", "Mask", "Mask_2"],
        choices=["No_Mask", "Mask", "Mask_2"],
        help="masking schemes (default: all three)",
    )
    mask.add_argument(
        "--horizons",
        type=positive_int,
        nargs="+",
        default=[3, 5],
        help="prediction horizons scored (default: 3 5, as the paper)",
    )
    mask.add_argument(
        "--train-size", type=positive_int, help="training transitions, the oldest ones (default: all but the held-out ones)"
    )
    mask.add_argument("--eval-every", type=positive_int, help="score every this many updates (default: --updates / 5)")
    mask.add_argument("--output", default="mask.csv", help="CSV path (default: %(default)s)")
    mask.add_argument("--figure", help="figure path (default: the CSV path with .png)")
    shift = commands.add_parser(
        "shift",
        parents=[fit],
        help="model error under a policy shift; reliance on non-parents (testbed)",
        description=(
            "Fit each trainer, from scratch, on data of one policy and score its k-step open-loop error on data of another. "
            "SOURCE is a testbed env id (SpuriousCorrelation-v0, SpuriousCorrelation-Large-v0: train on the behaviour "
            "policy's first N steps; test on fresh behaviour episodes, 'in_distribution', and on the shifted policy's, "
            "'shifted'), or a replay buffer file (train on its first N transitions; 'in_distribution' = the --test-size "
            "transitions right after them, 'shifted' = the last --test-size, a later policy). Every model takes --updates "
            "gradient steps whatever the trainer. On the testbed it also writes each model's reliance on non-parents: the "
            "mean |d prediction_i / d input_j| over ground-truth non-parents j, relative to the parents. Writes the CSV after "
            "every run (--resume skips the runs it holds), the reliance CSV (<output>_reliance.csv) and figures."
        ),
    )
    shift.add_argument("source", help=f"a testbed env id, or {SOURCE_HELP}")
    shift.add_argument(
        "--trainers",
        type=trainer_name,
        nargs="+",
        default=["mle", "invariant", "invariant_literal"],
        help="trainer names or 'module:Class', each optionally LABEL=TRAINER (default: %(default)s)",
    )
    shift.add_argument(
        "--trainer-kwargs",
        type=json_dict,
        default={},
        help='options per trainer label as JSON, e.g. \'{"invariant": {"temperature": 0.2}}\'',
    )
    shift.add_argument("--sizes", type=positive_int, nargs="+", required=True, help="training sizes N (transitions)")
    shift.add_argument(
        "--horizons", type=positive_int, nargs="+", default=[1, 3, 5], help="prediction horizons scored (default: 1 3 5)"
    )
    shift.add_argument("--output", default="shift.csv", help="CSV path (default: %(default)s)")
    shift.add_argument("--figure", help="figure path (default: the CSV path with .png)")
    shift.add_argument("--resume", action="store_true", help="keep the runs already in --output and run only the missing ones")

    parents = commands.add_parser(
        "parents",
        parents=[fit],
        help="heat maps of each trainer's input sensitivity (learned parents)",
        description=(
            "Fit each trainer, from scratch, on the first --size transitions (default: all but the last --test-size) and "
            "measure "
            "on the last --test-size its input sensitivity: the mean over transitions of |d y_i / d u_j| for each predicted "
            "variable i and each input j of u = [normalized state, action], where y is the predicted change of the normalized "
            "state (--of change, the default: what the network learned) or the predicted state (--of state: with the delta "
            "model's identity on the diagonal). Writes every fit's matrix to --output (.npz, after every fit; --resume skips "
            "the "
            "fits it holds), a figure of the mean over seeds per trainer side by side, and with --env a MuJoCo Humanoid, a "
            "figure "
            "of the --target-joint position's sensitivity summed over each joint's inputs (<figure>_<joint>.png)."
        ),
    )
    parents.add_argument("buffer", help=SOURCE_HELP)
    parents.add_argument(
        "--trainers",
        type=trainer_name,
        nargs="+",
        default=["mle", "invariant"],
        help="trainer names or 'module:Class', each optionally LABEL=TRAINER (default: mle invariant)",
    )
    parents.add_argument(
        "--trainer-kwargs",
        type=json_dict,
        default={},
        help='options per trainer label as JSON, e.g. \'{"per_state": {"invariance": "per_state"}}\'',
    )
    parents.add_argument(
        "--size", type=positive_int, help="training transitions, the oldest ones (default: all but the last --test-size)"
    )
    parents.add_argument(
        "--of",
        choices=["change", "state"],
        default="change",
        help="differentiate the predicted change or the predicted state (default: %(default)s)",
    )
    parents.add_argument(
        "--env",
        type=env_id,
        help="the MuJoCo Humanoid env the buffer was collected on (e.g. Humanoid-v4), for the joint figure",
    )
    parents.add_argument(
        "--target-joint", default="left_knee", help="joint whose position's row the joint figure shows (default: %(default)s)"
    )
    parents.add_argument("--output", default="parents.npz", help="matrices of every fit, .npz (default: %(default)s)")
    parents.add_argument("--figure", help="heat-map figure path (default: the output path with .png)")
    parents.add_argument(
        "--resume", action="store_true", help="keep the fits already in --output and run only the missing ones"
    )
    return parser


def _fit_config(args: argparse.Namespace):
    from sb3_invariant_mbrl.offline.evaluate import FitConfig

    return FitConfig(
        updates=args.updates,
        updates_per_model=args.updates_per_model,
        batch_size=args.batch_size,
        learning_rate=args.lr,
        hidden=args.hidden,
        gru_layers=args.gru_layers,
        device=args.device,
    )


def _figure_path(args: argparse.Namespace) -> Path:
    return Path(args.figure) if args.figure else Path(args.output).with_suffix(".png")


def check_writable(*paths: str | Path) -> None:
    """:func:`sb3_invariant_mbrl.cli_args.check_writable` for each output file, as an :class:`OfflineInputError`."""
    from sb3_invariant_mbrl.offline.errors import OfflineInputError

    for path in paths:
        try:
            cli_args.check_writable(path)
        except ValueError as error:
            raise OfflineInputError(str(error)) from error


def run_collect(args: argparse.Namespace) -> None:
    from sb3_invariant_mbrl.offline.collect import collect_buffer
    from sb3_invariant_mbrl.offline.minari_io import load_offline_data
    from sb3_invariant_mbrl.offline.replay import summarize

    check_writable(args.output if args.output.endswith(".pkl") else args.output + ".pkl")
    path = collect_buffer(
        args.env,
        args.steps,
        args.output,
        algo=args.algo,
        seed=args.seed,
        n_envs=args.n_envs,
        buffer_size=args.buffer_size,
        learning_starts=args.learning_starts,
        algo_kwargs=args.algo_kwargs,
        progress=not args.no_progress,
        device=args.device,
        output_format=args.format,
    )
    print(f"wrote {path}: {summarize(load_offline_data(path))}")


def run_evaluate(args: argparse.Namespace) -> None:
    from sb3_invariant_mbrl.offline.evaluate import EVALUATE_FIELDS, evaluate_trainers
    from sb3_invariant_mbrl.offline.minari_io import load_offline_data
    from sb3_invariant_mbrl.offline.replay import summarize
    from sb3_invariant_mbrl.offline.report import markdown_table, plot_error_curves, write_csv

    check_writable(args.output, _figure_path(args))
    buffer = load_offline_data(args.buffer)
    print(f"{args.buffer}: {summarize(buffer)}")
    rows = evaluate_trainers(
        buffer,
        args.trainers,
        args.sizes,
        seeds=args.seeds,
        horizons=args.horizons,
        test_size=args.test_size,
        test_slice=args.test_slice,
        config=_fit_config(args),
        max_test_windows=args.max_test_windows,
        progress=not args.no_progress,
    )
    csv_path = write_csv(rows, args.output, EVALUATE_FIELDS)
    value = "raw_error" if args.raw else "error"
    figure = plot_error_curves(
        rows,
        _figure_path(args),
        x="size",
        line="trainer",
        value=value,
        xlabel="number of samples",
        log_x=True,
        title="test model error (mean and std. err. over seeds)",
    )
    print(markdown_table(rows, ("horizon", "trainer"), "size", value))
    print(f"wrote {csv_path} and {figure}")


def run_mask(args: argparse.Namespace) -> None:
    from sb3_invariant_mbrl.offline.mask import MASK_FIELDS, mask_experiment
    from sb3_invariant_mbrl.offline.minari_io import load_offline_data
    from sb3_invariant_mbrl.offline.replay import summarize
    from sb3_invariant_mbrl.offline.report import markdown_table, plot_error_curves, write_csv

    check_writable(args.output, _figure_path(args))
    buffer = load_offline_data(args.buffer)
    print(f"{args.buffer}: {summarize(buffer)}")
    rows = mask_experiment(
        buffer,
        env_id=args.env,
        target_joint=args.target_joint,
        schemes=args.schemes,
        seeds=args.seeds,
        horizons=args.horizons,
        train_size=args.train_size,
        test_size=args.test_size,
        config=_fit_config(args),
        eval_every=args.eval_every or max(args.updates // 5, 1),
        max_test_windows=args.max_test_windows,
        progress=not args.no_progress,
    )
    csv_path = write_csv(rows, args.output, MASK_FIELDS)
    figure = plot_error_curves(
        rows,
        _figure_path(args),
        x="updates",
        line="scheme",
        spread="std",
        xlabel="model updates",
        title=f"test error of {args.target_joint} position (mean, 1 std. dev.)",
    )
    final = [row for row in rows if row["updates"] == args.updates]
    print(markdown_table(final, ("scheme",), "horizon", "error"))
    print(f"wrote {csv_path} and {figure}")


def _trainer_choices(args: argparse.Namespace) -> dict:
    """``--trainers`` with their ``--trainer-kwargs``, as ``{label: (spec, options)}``."""
    from sb3_invariant_mbrl.offline.errors import OfflineInputError
    from sb3_invariant_mbrl.offline.evaluate import resolve_trainer, trainer_label

    labels = [trainer_label(name) for name in args.trainers]
    if len(set(labels)) < len(labels):
        raise OfflineInputError(
            f"--trainers {args.trainers} repeats a name; give each run its own label, e.g. per_state=invariant_living."
        )
    unknown = sorted(set(args.trainer_kwargs) - set(labels))
    if unknown:
        raise OfflineInputError(f"--trainer-kwargs names {unknown}, which are not among the --trainers labels {labels}.")
    return {label: (resolve_trainer(name), args.trainer_kwargs.get(label, {})) for label, name in zip(labels, args.trainers)}


def run_shift(args: argparse.Namespace) -> None:
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS
    from sb3_invariant_mbrl.offline.minari_io import load_offline_data
    from sb3_invariant_mbrl.offline.replay import summarize
    from sb3_invariant_mbrl.offline.report import markdown_table, plot_bars, plot_error_curves, read_csv, write_csv
    from sb3_invariant_mbrl.offline.shift import (
        RELIANCE_FIELDS,
        SHIFT_FIELDS,
        buffer_data,
        policy_shift_experiment,
        testbed_data,
    )

    trainers = _trainer_choices(args)
    output, reliance_path = Path(args.output), Path(args.output).with_name(Path(args.output).stem + "_reliance.csv")
    check_writable(output, reliance_path, _figure_path(args))
    length = max(args.horizons)
    if args.source in TESTBED_ENVS:
        data = testbed_data(args.source, args.sizes, args.test_size, length, args.max_test_windows)
        data_for_size = lambda size: data  # noqa: E731  (one behaviour-policy run holds every size)
    else:
        buffer = load_offline_data(args.source)
        print(f"{args.source}: {summarize(buffer)}")
        data_for_size = lambda size: buffer_data(buffer, size, args.test_size, length, args.max_test_windows)  # noqa: E731
    rows = read_csv(output) if args.resume and output.exists() else []
    reliance = read_csv(reliance_path) if args.resume and reliance_path.exists() else []
    finished = {(row["trainer"], row["seed"], row["size"]) for row in rows}

    def on_run(label: str, new_rows: list, new_reliance: dict | None) -> None:
        rows.extend(new_rows)
        write_csv(rows, output, SHIFT_FIELDS)
        if new_reliance is not None:
            reliance.append(new_reliance)
            write_csv(reliance, reliance_path, RELIANCE_FIELDS)

    policy_shift_experiment(
        data_for_size,
        trainers,
        args.sizes,
        args.seeds,
        args.horizons,
        _fit_config(args),
        progress=not args.no_progress,
        done=lambda label, seed, size: (label, seed, size) in finished,
        on_run=on_run,
    )
    series = [{**row, "series": f"{row['trainer']} ({row['test']})"} for row in rows]
    figure = plot_error_curves(
        series,
        _figure_path(args),
        x="size",
        line="series",
        xlabel="number of samples",
        log_x=len(set(args.sizes)) > 1,
        title="test model error under a policy shift (mean and std. err. over seeds)",
    )
    print(markdown_table(rows, ("test", "horizon", "trainer"), "size", "error"))
    written = [output, figure]
    if reliance:
        print(markdown_table(reliance, ("trainer",), "size", "reliance"))
        written += [
            reliance_path,
            plot_bars(
                reliance,
                reliance_path.with_suffix(".png"),
                x="size",
                group="trainer",
                value="reliance",
                ylabel="non-parent / parent input sensitivity",
                title="reliance on non-parents",
            ),
        ]
    print("wrote " + ", ".join(map(str, written)))


def run_parents(args: argparse.Namespace) -> None:
    import numpy as np

    from sb3_invariant_mbrl.offline import learned_masks, parents
    from sb3_invariant_mbrl.offline.mask import HUMANOID_SCHEMES, make_env
    from sb3_invariant_mbrl.offline.minari_io import load_offline_data
    from sb3_invariant_mbrl.offline.replay import summarize
    from sb3_invariant_mbrl.offline.report import plot_joint_bars, plot_sensitivity_maps
    from sb3_invariant_mbrl.trainers import ModelTrainer

    trainers = _trainer_choices(args)
    figure = _figure_path(args)
    joint_figure = figure.with_name(f"{figure.stem}_{args.target_joint}.png")
    check_writable(args.output, figure, *([joint_figure] if args.env else []))
    buffer = load_offline_data(args.buffer)
    print(f"{args.buffer}: {summarize(buffer)}")
    obs_dim, action_dim = int(buffer.obs_shape[0]), int(buffer.action_dim)
    env = make_env(args.env) if args.env else None
    if env is not None:  # check the joint figure's env before the first fit, on a matrix of the right shape
        parents.joint_sensitivity(np.zeros((obs_dim, obs_dim + action_dim)), env, args.target_joint)
    done = parents.load_runs(args.output) if args.resume else {}
    parents.check_stored_runs(done, obs_dim, action_dim)
    runs = dict(done)
    masks = learned_masks.load_masks(args.output) if args.resume else {}

    def on_run(key: str, matrix: np.ndarray) -> None:
        runs[key] = matrix
        parents.save_runs(args.output, runs)

    def on_fit(key: str, trainer: ModelTrainer) -> None:
        if learned_masks.record_mask(masks, key, trainer):
            learned_masks.save_masks(args.output, masks)

    parents.learned_parents(
        buffer,
        trainers,
        args.seeds,
        _fit_config(args),
        size=args.size,
        test_size=args.test_size,
        max_test_windows=args.max_test_windows,
        of=args.of,
        done=done,
        on_run=on_run,
        progress=not args.no_progress,
        on_fit=on_fit,
    )
    means = parents.mean_by_trainer(runs, list(trainers))
    seeds = {label: sum(parents.run_label(key) == label for key in runs) for label in means}
    counts = sorted(set(seeds.values()))
    plural = "s" if counts != [1] else ""
    title = f"input sensitivity of the predicted {args.of} (mean over {'-'.join(map(str, counts))} seed{plural})"
    written = [Path(args.output), plot_sensitivity_maps(means, figure, obs_dim, title=title)]
    for label, matrix in means.items():
        print(
            f"{label}: {seeds[label]} fits; mean sensitivity to state inputs {matrix[:, :obs_dim].mean():.4g}, to actions "
            f"{matrix[:, obs_dim:].mean():.4g}"
        )
    written += learned_masks.report_masks(masks, figure, obs_dim)
    if env is not None:
        sums = {label: parents.joint_sensitivity(matrix, env, args.target_joint) for label, matrix in means.items()}
        groups = {scheme: joints for scheme, joints in HUMANOID_SCHEMES.items() if joints}
        written.append(plot_joint_bars(sums, joint_figure, groups, title=f"{args.target_joint} position: what the model uses"))
        env.close()
    print("wrote " + ", ".join(map(str, written)))


COMMANDS = {"collect": run_collect, "evaluate": run_evaluate, "mask": run_mask, "shift": run_shift, "parents": run_parents}


def main(argv: Sequence[str] | None = None) -> int:
    """
    Run one command. Bad arguments exit through argparse (status 2, one ``error:`` line); bad input found while
    running (a file, a size, a trainer, an env) and unwritable outputs print one ``error:`` line and return 2.
    """
    args = build_parser().parse_args(argv)
    if args.threads:
        import torch as th

        th.set_num_threads(args.threads)
    from sb3_invariant_mbrl.offline.errors import OfflineInputError

    try:
        COMMANDS[args.command](args)
    except (OfflineInputError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0
