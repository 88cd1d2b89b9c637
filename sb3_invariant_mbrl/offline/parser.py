"""The ``python -m sb3_invariant_mbrl.offline`` argument parser: its commands, their options and the argument checks."""

import argparse
import json

from sb3_invariant_mbrl.cli_args import OneLineErrorParser, env_id, nonnegative_int, positive_float, positive_int

DESCRIPTION = """\
Model test error from saved SB3 replay buffers or local Minari datasets, without any environment interaction.

  collect   train an SB3 off-policy agent and save its replay buffer (the data)
  evaluate  fit model trainers on the first N transitions of a buffer and score their H-step
            open-loop error on later, held-out transitions (test error vs. number of samples)
  mask      the spurious-correlation experiment on a Humanoid buffer: predict the left knee
            with groups of joints masked from the model's input
  shift     model error under a policy shift, on the ground-truth testbed (with each model's
            reliance on non-parent inputs) or on a buffer (fit on early data, score on late)
  parents   heat maps of each trainer's input sensitivity (which inputs each predicted
            variable uses); with --env on a Humanoid, one joint's sensitivity per joint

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
    "'minari[hdf5]' (from a clone: pip install -e '.[minari]')"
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
            "count --updates per dynamics model: a trainer that steps one of its two models per update "
            "(invariant_literal, or any invariant trainer with update_models='random') gets twice the update calls, "
            "so each model takes about as many gradient steps as the MLE model; the other trainers are unchanged"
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
            "~/.minari/datasets), needs pip install 'minari[hdf5]' (default: %(default)s)"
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
    collect.add_argument(
        "--checkpoint-every",
        type=nonnegative_int,
        default=10_000,
        help="env steps between checkpoints of the agent and its buffer in OUTPUT.partial/, so that the same command "
        "resumes a killed collection (0: none; default: %(default)s)",
    )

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
    _add_trainers(evaluate, ["mle", "invariant"], '{"causal": {"discovery": "gated"}}')
    _add_sizes_and_horizons(evaluate)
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
    _add_outputs(evaluate, "model_error.csv")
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
    _add_outputs(mask, "mask.csv")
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
    _add_trainers(shift, ["mle", "invariant", "invariant_literal"], '{"invariant": {"temperature": 0.2}}')
    _add_sizes_and_horizons(shift)
    _add_outputs(shift, "shift.csv", resume="runs")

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
    _add_trainers(parents, ["mle", "invariant"], '{"per_state": {"invariance": "per_state"}}')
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
    _add_outputs(parents, "parents.npz", what="matrices of every fit, .npz", figure="heat-map figure", resume="fits")
    return parser


def _add_trainers(parser: argparse.ArgumentParser, default: list[str], kwargs_example: str | None = None) -> None:
    """``--trainers`` (each optionally ``LABEL=TRAINER``) and, given an example, ``--trainer-kwargs`` keyed by label."""
    parser.add_argument(
        "--trainers",
        type=trainer_name,
        nargs="+",
        default=default,
        help=f"trainer names or 'module:Class', each optionally LABEL=TRAINER (default: {' '.join(default)})",
    )
    if kwargs_example is not None:
        parser.add_argument(
            "--trainer-kwargs", type=json_dict, default={}, help=f"options per trainer label as JSON, e.g. '{kwargs_example}'"
        )


def _add_sizes_and_horizons(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=positive_int, nargs="+", required=True, help="training sizes N (transitions)")
    parser.add_argument(
        "--horizons", type=positive_int, nargs="+", default=[1, 3, 5], help="prediction horizons scored (default: 1 3 5)"
    )


def _add_outputs(
    parser: argparse.ArgumentParser, default: str, what: str = "CSV path", figure: str = "figure", resume: str | None = None
) -> None:
    """``--output`` and ``--figure`` (default: the output path with .png) and, for a record of ``resume``, ``--resume``."""
    parser.add_argument("--output", default=default, help=f"{what} (default: %(default)s)")
    parser.add_argument("--figure", help=f"{figure} path (default: the output path with .png)")
    if resume is not None:
        parser.add_argument(
            "--resume",
            action="store_true",
            help=f"keep the {resume} already finished in --output and run only the missing ones; refused when a setting "
            "the results depend on differs from the recorded one (<output>_settings.json)",
        )
