"""Command line: ``python -m sb3_invariant_mbrl.tabular`` regenerates Figure 3 and its table."""

import argparse
import sys

from sb3_invariant_mbrl.cli_args import OneLineErrorParser, check_writable, int_at_least, open_unit_interval, positive_int
from sb3_invariant_mbrl.tabular.experiment import ExperimentConfig, markdown_table, run_experiment, save_results
from sb3_invariant_mbrl.tabular.icp import MDP_ALPHA

#: Largest ``--max-samples``: a run with 3,000,000 samples per environment peaks near 0.8 GB of memory
#: (``--no-plan``, one seed), and memory grows linearly with the samples.
MAX_SAMPLES = 10_000_000


def sample_count(text: str) -> int:
    """A number of samples per environment, at most :data:`MAX_SAMPLES`."""
    value = positive_int(text)
    if value > MAX_SAMPLES:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_SAMPLES} samples per environment (memory grows linearly: 3000000 peak near 0.8 GB; "
            f"the paper's figure needs 300000), got {text}"
        )
    return value


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """
    Parse the command line; a bad value exits with one ``error:`` line (status 2).

    :param argv: Arguments (default: ``sys.argv[1:]``).
    :return: The parsed arguments.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.config = make_config(args)
        check_writable(args.output_dir, folder=True)
    except ValueError as error:
        parser.error(str(error))
    return args


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="python -m sb3_invariant_mbrl.tabular",
        description="Tabular proof of concept (paper Section 5): MLE vs invariant model estimates on the "
        "linear MDP, ICP for the parents, and planning on the estimates (Algorithm 1).",
    )
    parser.add_argument("--seeds", type=positive_int, default=10, help="number of random seeds")
    parser.add_argument(
        "--max-samples",
        type=sample_count,
        default=300_000,
        help=f"largest number of samples per environment (at most {MAX_SAMPLES})",
    )
    parser.add_argument(
        "--min-samples",
        type=positive_int,
        default=10,
        help="smallest number of samples per environment (capped at --max-samples)",
    )
    parser.add_argument("--points", type=positive_int, default=30, help="number of sample sizes on the curves")
    parser.add_argument(
        "--icp-samples",
        type=int_at_least(2),
        default=1000,
        help="samples per environment given to ICP (at least 2: its tests need them)",
    )
    parser.add_argument("--alpha", type=open_unit_interval, default=MDP_ALPHA, help="level of ICP's tests, in (0, 1)")
    parser.add_argument("--parents", choices=["icp", "true"], default="icp", help="parent sets of the invariant estimator")
    parser.add_argument(
        "--unseen",
        choices=["stay", "uniform"],
        default="stay",
        help="prediction for unseen inputs ('stay' is uniform where a factor's parents leave out its variable)",
    )
    parser.add_argument(
        "--gap-weights", choices=["initial", "uniform"], default="initial", help="states the value gap averages over"
    )
    parser.add_argument(
        "--table-sizes",
        type=positive_int,
        nargs="+",
        default=None,
        help="sample sizes of the table, each at most --max-samples",
    )
    parser.add_argument("--no-plan", action="store_true", help="skip planning (no value gaps)")
    parser.add_argument(
        "--output-dir", default="benchmarks/results/tabular", help="where to write the figure, the CSVs and the table"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def make_config(args: argparse.Namespace) -> ExperimentConfig:
    """
    The experiment's settings from the parsed arguments.

    :raise ValueError: For a combination the config rejects (e.g. a table size above ``--max-samples``).
    """
    return ExperimentConfig(
        seeds=args.seeds,
        max_samples=args.max_samples,
        min_samples=min(args.min_samples, args.max_samples),
        n_points=args.points,
        icp_samples=args.icp_samples,
        alpha=args.alpha,
        parents=args.parents,
        unseen=args.unseen,
        gap_weights=args.gap_weights,
        table_sizes=None if args.table_sizes is None else tuple(args.table_sizes),
        plan=not args.no_plan,
    )


def main(argv: list[str] | None = None) -> int:
    """
    Check the arguments and the output folder, run the experiment, print the table, then write the outputs.

    :param argv: Arguments (default: ``sys.argv[1:]``).
    :return: Exit status: 0, or 1 if writing the outputs failed (the table is printed first either way).
    """
    args = parse_args(argv)
    result = run_experiment(args.config, progress=not args.no_progress)
    print(markdown_table(result))
    try:
        paths = save_results(result, args.output_dir)
    except OSError as error:
        print(f"error: could not write the outputs to {args.output_dir} ({error}); the table is above.", file=sys.stderr)
        return 1
    print(f"\nWrote {paths['figure']}, {paths['curves']}, {paths['gaps']} and {paths['table']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
