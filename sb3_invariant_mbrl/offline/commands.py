"""The ``python -m sb3_invariant_mbrl.offline`` command handlers: each runs one parsed command and prints what it wrote."""

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_invariant_mbrl import cli_args

if TYPE_CHECKING:
    from stable_baselines3.common.buffers import ReplayBuffer

    from sb3_invariant_mbrl.offline.evaluate import FitConfig


def _options(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The parsed values of the options ``names`` (their ``dest`` names), as keyword arguments."""
    return {name: getattr(args, name) for name in names}


def _fit_config(args: argparse.Namespace) -> "FitConfig":
    from sb3_invariant_mbrl.offline.evaluate import FitConfig

    fit = _options(args, "updates", "updates_per_model", "batch_size", "hidden", "gru_layers", "device")
    return FitConfig(learning_rate=args.lr, **fit)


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
        checkpoint_every=args.checkpoint_every or None,
    )
    print(f"wrote {path}: {summarize(load_offline_data(path))}")


def load_source(source: str, command: str, testbeds: Sequence[str] = ()) -> "ReplayBuffer":
    """
    The data ``command`` reads from ``source`` (a buffer file or a Minari dataset), its summary printed. Where no
    data is found there, the error says what was expected: for a Gymnasium env id, how to collect a buffer of it;
    for ``shift``, also the ``testbeds`` ids (and the nearest one to a typo).
    """
    from sb3_invariant_mbrl.offline.errors import OfflineInputError
    from sb3_invariant_mbrl.offline.minari_io import MinariNotInstalledError, SourceNotFoundError, load_offline_data
    from sb3_invariant_mbrl.offline.replay import summarize

    try:
        buffer = load_offline_data(source)
    except (SourceNotFoundError, MinariNotInstalledError) as error:
        message = _not_data(source, command, testbeds, error)
        if message is None:
            raise
        raise OfflineInputError(message) from error
    print(f"{source}: {summarize(buffer)}")
    return buffer


def _not_data(source: str, command: str, testbeds: Sequence[str], error: Exception) -> str | None:
    """What ``command`` expected instead of ``source``, where that says more than ``error`` (else None)."""
    import difflib

    import gymnasium as gym

    ids = ", ".join(sorted(testbeds))
    expected = (f"a testbed id ({ids}), " if testbeds else "") + "a replay-buffer file"
    expected += " or a Minari dataset (a directory, or the id of one in local storage)"
    try:
        gym.spec(source)
    except gym.error.Error:
        if not testbeds:
            return None
        guess = difflib.get_close_matches(source, testbeds, n=1)
        if not guess:
            return f"{error} `{command}` also reads a testbed id: {ids}."
        return f"{source} is not a testbed id (did you mean {guess[0]}?), and `{command}` reads {expected}: {error}"
    return (
        f"{source} is a Gymnasium env id, not data: `{command}` reads {expected}. Collect a buffer first, e.g. "
        f"python -m sb3_invariant_mbrl.offline collect --env {source} --steps 50000 --output data/{source.lower()}.pkl"
    )


def run_evaluate(args: argparse.Namespace) -> None:
    from sb3_invariant_mbrl.offline.evaluate import EVALUATE_FIELDS, evaluate_trainers
    from sb3_invariant_mbrl.offline.report import markdown_table, plot_error_curves, write_csv

    _trainer_choices(args)  # the labels of --trainer-kwargs, before any work
    check_writable(args.output, _figure_path(args))
    rows = evaluate_trainers(
        load_source(args.buffer, "evaluate"),
        args.trainers,
        args.sizes,
        **_options(args, "seeds", "horizons", "test_size", "test_slice", "max_test_windows", "trainer_kwargs"),
        config=_fit_config(args),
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
    from sb3_invariant_mbrl.offline.report import markdown_table, plot_error_curves, write_csv

    check_writable(args.output, _figure_path(args))
    rows = mask_experiment(
        load_source(args.buffer, "mask"),
        env_id=args.env,
        **_options(args, "target_joint", "schemes", "seeds", "horizons", "train_size", "test_size", "max_test_windows"),
        config=_fit_config(args),
        eval_every=args.eval_every or max(args.updates // 5, 1),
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
    not_objects = sorted(label for label, options in args.trainer_kwargs.items() if not isinstance(options, dict))
    if not_objects:
        raise OfflineInputError(
            f"--trainer-kwargs: the value of {', '.join(not_objects)} must be a JSON object of options, e.g. "
            '\'{"invariant": {"temperature": 0.2}}\'.'
        )
    return {label: (resolve_trainer(name), args.trainer_kwargs.get(label, {})) for label, name in zip(labels, args.trainers)}


def check_trainers(trainers: dict, buffer: "ReplayBuffer", config: "FitConfig") -> None:
    """Build every trainer once with its options before the first fit: a bad option is one line, not a failed fit."""
    from sb3_invariant_mbrl.offline.evaluate import check_trainer

    for label, (spec, options) in trainers.items():
        check_trainer(label, spec, buffer, config, **options)


#: Options whose values every ``shift`` and ``parents`` result depends on (checked on ``--resume``).
FIT_SETTINGS = ("updates", "batch_size", "lr", "hidden", "gru_layers", "test_size", "max_test_windows")


def recorded_settings(
    args: argparse.Namespace, source: str, *options: str, data: "ReplayBuffer | None" = None
) -> dict[str, Any]:
    """
    What a record's results depend on, by option name: the source (an existing path resolved, else the id as given),
    the digest of the ``data`` read from it (:func:`~sb3_invariant_mbrl.offline.replay.data_fingerprint`: a buffer
    rebuilt under the same path is other data) and ``options`` (``--device``, ``--threads`` and the progress bar are
    left out: they do not change what is measured, beyond floating-point noise).
    """
    from sb3_invariant_mbrl.offline.replay import data_fingerprint

    return {
        "source": str(Path(source).resolve()) if Path(source).exists() else source,
        **({"data digest": data_fingerprint(data)} if data is not None else {}),
        **{"--" + option.replace("_", "-"): value for option, value in _options(args, *options).items()},
    }


def recorded_trainers(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Each ``--trainers`` label's trainer and ``--trainer-kwargs``, as a record keeps them."""
    from sb3_invariant_mbrl.offline.evaluate import trainer_label

    return {
        trainer_label(name): {
            "trainer": name.partition("=")[2] or name,
            "options": args.trainer_kwargs.get(trainer_label(name), {}),
        }
        for name in args.trainers
    }


def run_shift(args: argparse.Namespace) -> None:
    from sb3_invariant_mbrl.envs.spurious import TESTBED_ENVS
    from sb3_invariant_mbrl.offline.records import RecordFile, RunRecord, settings_path
    from sb3_invariant_mbrl.offline.report import markdown_table, plot_bars, plot_error_curves
    from sb3_invariant_mbrl.offline.shift import (
        RELIANCE_FIELDS,
        SHIFT_FIELDS,
        TESTS,
        SeededTestbedData,
        buffer_data,
        policy_shift_experiment,
        testbed_data,
    )

    trainers = _trainer_choices(args)
    output, reliance_path = Path(args.output), Path(args.output).with_name(Path(args.output).stem + "_reliance.csv")
    check_writable(output, reliance_path, settings_path(output), _figure_path(args))
    length, config = max(args.horizons), _fit_config(args)
    testbed = args.source in TESTBED_ENVS
    if testbed:
        data = testbed_data(args.source, args.sizes, args.test_size, length, args.max_test_windows)
        data_for_size = lambda size: data  # noqa: E731  (one behaviour-policy run holds every size)
        # the trainers are checked on the first seed's data (cached: its first run fits on the same data)
        reference = (data.for_seed(args.seeds[0]) if isinstance(data, SeededTestbedData) else data).train
    else:
        reference = buffer = load_source(args.source, "shift", sorted(TESTBED_ENVS))
        data_for_size = lambda size: buffer_data(buffer, size, args.test_size, length, args.max_test_windows)  # noqa: E731
        for size in args.sizes:  # every size's split checked before the record is opened
            data_for_size(size)
    check_trainers(trainers, reference, dataclasses.replace(config, updates_per_model=True))  # as shift_run counts
    errors = RecordFile(output, SHIFT_FIELDS, ("test", "horizon"), [(test, k) for test in TESTS for k in args.horizons])
    reliance = RecordFile(reliance_path, RELIANCE_FIELDS)
    record = RunRecord("shift", [errors, reliance] if testbed else [errors])
    settings = recorded_settings(args, args.source, "horizons", *FIT_SETTINGS, data=None if testbed else buffer)
    record.begin(settings, recorded_trainers(args), args.resume)
    policy_shift_experiment(
        data_for_size,
        trainers,
        args.sizes,
        args.seeds,
        args.horizons,
        config,
        progress=not args.no_progress,
        done=record.done,
        on_run=lambda label, rows, run_reliance: record.add(rows, *([[run_reliance]] if testbed else [])),
    )
    series = [{**row, "series": f"{row['trainer']} ({row['test']})"} for row in errors.rows]
    figure = plot_error_curves(
        series,
        _figure_path(args),
        x="size",
        line="series",
        xlabel="number of samples",
        log_x=len(set(args.sizes)) > 1,
        title="test model error under a policy shift (mean and std. err. over seeds)",
    )
    print(markdown_table(errors.rows, ("test", "horizon", "trainer"), "size", "error"))
    written = [output, figure]
    if reliance.rows:
        print(markdown_table(reliance.rows, ("trainer",), "size", "reliance"))
        written += [
            reliance_path,
            plot_bars(
                reliance.rows,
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
    from sb3_invariant_mbrl.offline.records import begin_record, settings_path
    from sb3_invariant_mbrl.offline.report import plot_joint_bars, plot_sensitivity_maps
    from sb3_invariant_mbrl.trainers import ModelTrainer

    trainers = _trainer_choices(args)
    figure = _figure_path(args)
    joint_figure = figure.with_name(f"{figure.stem}_{args.target_joint}.png")
    check_writable(args.output, settings_path(args.output), figure, *([joint_figure] if args.env else []))
    buffer = load_source(args.buffer, "parents")
    obs_dim, action_dim = int(buffer.obs_shape[0]), int(buffer.action_dim)
    env = make_env(args.env) if args.env else None
    if env is not None:  # check the joint figure's env before the first fit, on a matrix of the right shape
        parents.joint_sensitivity(np.zeros((obs_dim, obs_dim + action_dim)), env, args.target_joint)
    config = _fit_config(args)
    check_trainers(trainers, buffer, config)

    def learned_parents(chosen: dict, **more: Any) -> dict:
        options = {**_options(args, "size", "test_size", "max_test_windows", "of"), "progress": not args.no_progress, **more}
        return parents.learned_parents(buffer, chosen, args.seeds, config, **options)

    learned_parents({}, progress=False)  # no trainer: checks the split and the windows before the record is opened
    done = parents.load_runs(args.output) if args.resume else {}
    parents.check_stored_runs(done, obs_dim, action_dim)
    settings = recorded_settings(args, args.buffer, "size", "of", "updates_per_model", *FIT_SETTINGS, data=buffer)
    begin_record(args.output, settings, recorded_trainers(args), args.resume, lambda: parents.save_runs(args.output, {}))
    runs = dict(done)
    masks = learned_masks.load_masks(args.output) if args.resume else {}

    def on_run(key: str, matrix: np.ndarray) -> None:
        runs[key] = matrix
        parents.save_runs(args.output, runs)

    def on_fit(key: str, trainer: ModelTrainer) -> None:
        if learned_masks.record_mask(masks, key, trainer):
            learned_masks.save_masks(args.output, masks)

    learned_parents(trainers, done=done, on_run=on_run, on_fit=on_fit)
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
