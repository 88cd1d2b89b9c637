"""
``python -m sb3_invariant_mbrl.zoo COMMAND ...`` (console script ``sb3-invariant-zoo``).

Registers ``sac_svg``, ``invariant_sac_svg``, ``tqc_svg`` and ``invariant_tqc_svg`` with rl-zoo3 and runs rl-zoo3's own
``train``, ``enjoy``,
``record_video`` or plotting scripts, so every rl-zoo3 flag works unchanged. The additions:

- ``--conf-file`` defaults to this package's ``zoo_hyperparams/<algo>.yml`` for our algorithms;
- ``train`` merges ``model_trainer_kwargs`` / ``dynamics_kwargs`` overrides (``-params``, ``-optimize``,
  ``--trial-id``) into the yml's dicts (:mod:`sb3_invariant_mbrl.zoo.nested`), loads ``--trial-id 0``
  (rl-zoo3 ignores it) and refuses ``--trial-id`` without ``--storage`` and ``--study-name``;
- ``train`` takes ``-params preset:cpu`` (and ``model_trainer:causal``, ``expansion_trust:error``,
  ``target_entropy:auto``) as written: rl-zoo3 evaluates every ``-params`` value as Python, where a bare ``cpu`` is an
  undefined name, so a bare identifier after these keys is quoted first (``None``, ``True``, ``False`` are not);
- a bad argument that this package's checks refuse (a preset, trainer or trust rule name, an option) is printed as
  their one ``error:`` line, exit status 2, not a traceback;
- ``enjoy`` and ``record-video`` load our models with ``buffer_size=1`` (rl-zoo3 does so only for its own
  off-policy algorithms), so watching an agent does not allocate a million-transition replay buffer;
- without a display, ``record-video`` renders MuJoCo through EGL and refuses, in one line, an env that cannot
  render; ``plot-train`` takes ``-o FILE`` to save its figure; ``plot-from-file`` refuses a results file with
  a single run per algorithm, which rl-zoo3's script crashes on (:mod:`sb3_invariant_mbrl.zoo.headless`).
"""

import argparse
import importlib
import re
import runpy
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from sb3_invariant_mbrl.zoo import ALGORITHMS, default_conf_file, headless, register
from sb3_invariant_mbrl.zoo.nested import merging_nested_hyperparameters

#: This package's source folder: an error raised in it is one of its own checks.
PACKAGE_DIR = Path(__file__).resolve().parents[1]

#: Sub-commands: rl-zoo3's functions as ``module:function``, or a script run as ``__main__`` as ``module``.
COMMANDS = {
    "train": "rl_zoo3.train:train",
    "enjoy": "rl_zoo3.enjoy:enjoy",
    "record-video": "rl_zoo3.record_video",
    "plot-train": "rl_zoo3.plots.plot_train:plot_train",
    "all-plots": "rl_zoo3.plots.all_plots:all_plots",
    "plot-from-file": "rl_zoo3.plots.plot_from_file:plot_from_file",
}

#: Commands that load a trained model of ours (and get the one-transition replay buffer).
LOADING_COMMANDS = ("enjoy", "record-video")

USAGE = (
    "usage: python -m sb3_invariant_mbrl.zoo {" + ",".join(COMMANDS) + "} [rl-zoo3 arguments]\n"
    "  e.g. python -m sb3_invariant_mbrl.zoo train --algo sac_svg --env Pendulum-v1 -n 5000\n"
    "  `... COMMAND --help` lists rl-zoo3's flags; rl-zoo3's names (plot_train, record_video, ...) work too."
)


def with_default_conf_file(args: Sequence[str]) -> list[str]:
    """Append ``--conf-file zoo_hyperparams/<algo>.yml`` when ``--algo`` is ours and no config is given."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default=None)
    parser.add_argument("-conf", "--conf-file", default=None)
    known, _ = parser.parse_known_args(list(args))
    args = list(args)
    if known.algo in ALGORITHMS and known.conf_file is None and "-h" not in args and "--help" not in args:
        args += ["--conf-file", str(default_conf_file(known.algo))]
    return args


#: The string-valued options of our algorithms: rl-zoo3's ``-params`` evaluates every value as Python, so a bare name
#: (``model_trainer:causal``) would be an undefined variable.
STRING_OPTIONS = ("preset", "model_trainer", "expansion_trust", "target_entropy")
#: ``KEY:NAME`` for one of :data:`STRING_OPTIONS` with a bare identifier as its value.
_BARE_NAME = re.compile(rf"({'|'.join(STRING_OPTIONS)}):([A-Za-z_]\w*)")
#: Bare names that are Python values, left as they are (``expansion_trust:None`` is no trust rule).
PYTHON_CONSTANTS = ("None", "True", "False")


def with_quoted_names(args: Sequence[str]) -> list[str]:
    """
    ``model_trainer:causal`` -> ``model_trainer:'causal'`` (and so for every :data:`STRING_OPTIONS` key), so that
    rl-zoo3's ``-params`` parser reads the name as a string; ``None``, ``True`` and ``False`` stay Python's.
    """
    quoted = []
    for arg in args:
        match = _BARE_NAME.fullmatch(arg)
        quoted.append(f"{match.group(1)}:{match.group(2)!r}" if match and match.group(2) not in PYTHON_CONSTANTS else arg)
    return quoted


def raised_here(error: BaseException) -> bool:
    """Whether ``error`` was raised by this package's code (its argument checks), not by rl-zoo3 or a library."""
    frame = error.__traceback__
    while frame is not None and frame.tb_next is not None:
        frame = frame.tb_next
    return frame is not None and Path(frame.tb_frame.f_code.co_filename).resolve().is_relative_to(PACKAGE_DIR)


class _ReplayFreeLoader:
    """Stands in for an algorithm class in ``ALGOS`` while enjoy runs: ``load()`` defaults ``buffer_size=1``."""

    def __init__(self, algorithm_class: type) -> None:
        self.algorithm_class = algorithm_class

    def load(self, path: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("buffer_size", 1)
        return self.algorithm_class.load(path, **kwargs)


@contextmanager
def replay_free_loading() -> Iterator[None]:
    """Within the block, ``rl_zoo3.utils.ALGOS[...].load`` of our algorithms allocates a 1-transition buffer."""
    from rl_zoo3.utils import ALGOS

    originals = {name: ALGOS[name] for name in ALGORITHMS if name in ALGOS}
    try:
        for name, cls in originals.items():
            ALGOS[name] = _ReplayFreeLoader(cls)  # type: ignore[assignment]
        yield
    finally:
        ALGOS.update(originals)


def check_trial_id(args: Sequence[str]) -> None:
    """Refuse ``--trial-id`` without ``--storage`` and ``--study-name``, which rl-zoo3 would silently ignore."""
    parser = argparse.ArgumentParser(add_help=False)
    for flag in ("--trial-id", "--storage", "--study-name"):
        parser.add_argument(flag, default=None)
    known, _ = parser.parse_known_args(list(args))
    if known.trial_id is not None and not (known.storage and known.study_name):
        raise SystemExit("error: --trial-id needs --storage and --study-name (the Optuna study to load the trial from).")


def _load_command(command: str) -> Callable[[], Any]:
    target = COMMANDS[command]
    module_name, _, function_name = target.partition(":")
    try:
        module = importlib.import_module(module_name) if function_name else None
    except ImportError as error:
        raise SystemExit(
            f"error: rl-zoo3's {command} needs {error.name}: pip install {error.name} "
            "(from a clone of this repository: pip install -e '.[plots]')"
        ) from error
    if module is None:  # a script: run its `if __name__ == "__main__"` block, as `python -m` would
        return lambda: runpy.run_module(module_name, run_name="__main__", alter_sys=False)
    return getattr(module, function_name)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point: ``main(["train", "--algo", "sac_svg", ...])`` or the command line."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return
    command, args = argv[0].replace("_", "-"), argv[1:]
    if command not in COMMANDS:
        raise SystemExit(f"Unknown command {argv[0]!r}.\n{USAGE}")
    output = None
    if command == "record-video":
        headless.check_record_video(args)  # before anything imports MuJoCo, which reads MUJOCO_GL once
    register()
    script = _load_command(command)
    if command == "train":
        args = with_quoted_names(with_default_conf_file(args))
        check_trial_id(args)
    if command == "plot-train":
        args, output = headless.split_output_argument(args)
        headless.check_plot_train(args, output)
    if command == "plot-from-file":
        headless.check_plot_from_file(args)
    saved_argv = sys.argv
    sys.argv = [f"sb3-invariant-zoo {command}", *args]
    try:
        with ExitStack() as stack:
            if command in LOADING_COMMANDS:
                stack.enter_context(replay_free_loading())
            if command == "train":
                stack.enter_context(merging_nested_hyperparameters(tuple(ALGORITHMS)))
            stack.enter_context(headless.saving_shown_figures(output))
            script()
    except (TypeError, ValueError) as error:
        if not raised_here(error):
            raise
        print(f"error: {error}", file=sys.stderr)  # our checks' one line (an argument and what to do), not a traceback
        raise SystemExit(2) from None
    finally:
        sys.argv = saved_argv


if __name__ == "__main__":
    main()
