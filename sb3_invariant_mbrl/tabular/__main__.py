"""Command line: ``python -m sb3_invariant_mbrl.tabular`` regenerates Figure 3 and its table."""

import argparse
from typing import List, Optional

from sb3_invariant_mbrl.tabular.experiment import ExperimentConfig, markdown_table, run_experiment, save_results
from sb3_invariant_mbrl.tabular.icp import MDP_ALPHA


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """
    Parse the command line.

    :param argv: Arguments (default: ``sys.argv[1:]``).
    :return: The parsed arguments.
    """
    parser = argparse.ArgumentParser(
        prog="python -m sb3_invariant_mbrl.tabular",
        description="Tabular proof of concept (paper Section 5): MLE vs invariant model estimates on the "
        "linear MDP, ICP for the parents, and planning on the estimates (Algorithm 1).",
    )
    parser.add_argument("--seeds", type=int, default=10, help="number of random seeds")
    parser.add_argument("--max-samples", type=int, default=300_000, help="largest number of samples per environment")
    parser.add_argument("--min-samples", type=int, default=10, help="smallest number of samples per environment")
    parser.add_argument("--points", type=int, default=30, help="number of sample sizes on the curves")
    parser.add_argument("--icp-samples", type=int, default=1000, help="samples per environment given to ICP")
    parser.add_argument("--alpha", type=float, default=MDP_ALPHA, help="level of ICP's tests")
    parser.add_argument("--parents", choices=["icp", "true"], default="icp", help="parent sets of the invariant estimator")
    parser.add_argument("--unseen", choices=["stay", "uniform"], default="stay", help="prediction for unseen inputs")
    parser.add_argument("--gap-weights", choices=["initial", "uniform"], default="initial",
                        help="states the value gap averages over")
    parser.add_argument("--table-sizes", type=int, nargs="+", default=None, help="sample sizes of the table")
    parser.add_argument("--no-plan", action="store_true", help="skip planning (no value gaps)")
    parser.add_argument("--output-dir", default="results/tabular", help="where to write the figure, the CSVs and the table")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser.parse_args(argv)


def main(argv: Optional[List[str]] = None) -> None:
    """
    Run the experiment, write its outputs and print the table.

    :param argv: Arguments (default: ``sys.argv[1:]``).
    """
    args = parse_args(argv)
    config = ExperimentConfig(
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
    result = run_experiment(config, progress=not args.no_progress)
    paths = save_results(result, args.output_dir)
    print(markdown_table(result))
    print(f"\nWrote {paths['figure']}, {paths['curves']}, {paths['gaps']} and {paths['table']}")


if __name__ == "__main__":
    main()
