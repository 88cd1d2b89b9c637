"""
``python -m sb3_invariant_mbrl.zoo train|enjoy ...`` (console script ``sb3-invariant-zoo``).

Registers ``sac_svg`` and ``invariant_sac_svg`` with rl-zoo3 and runs rl-zoo3's own ``train`` or
``enjoy``, so every rl-zoo3 flag works unchanged. Two additions:

- ``--conf-file`` defaults to this package's ``zoo_hyperparams/<algo>.yml`` for our algorithms;
- ``enjoy`` loads our models with ``buffer_size=1`` (rl-zoo3 does so only for its own off-policy algorithms),
  so watching an agent does not allocate a million-transition replay buffer.
"""

import argparse
import importlib
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from sb3_invariant_mbrl.zoo import ALGORITHMS, default_conf_file, register

#: Sub-commands: rl-zoo3's scripts, as ``module:function``.
COMMANDS = {
    "train": "rl_zoo3.train:train",
    "enjoy": "rl_zoo3.enjoy:enjoy",
}

USAGE = (
    "usage: python -m sb3_invariant_mbrl.zoo {" + ",".join(COMMANDS) + "} [rl-zoo3 arguments]\n"
    "  e.g. python -m sb3_invariant_mbrl.zoo train --algo sac_svg --env Pendulum-v1 -n 5000\n"
    "  `... train --help` lists rl-zoo3's flags."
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


def _load_command(command: str) -> Any:
    module_name, function_name = COMMANDS[command].split(":")
    return getattr(importlib.import_module(module_name), function_name)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point: ``main(["train", "--algo", "sac_svg", ...])`` or the command line."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return
    command, args = argv[0], argv[1:]
    if command not in COMMANDS:
        raise SystemExit(f"Unknown command {command!r}.\n{USAGE}")
    register()
    script = _load_command(command)
    if command == "train":
        args = with_default_conf_file(args)
    saved_argv = sys.argv
    sys.argv = [f"sb3-invariant-zoo {command}", *args]
    try:
        if command == "enjoy":
            with replay_free_loading():
                script()
        else:
            script()
    finally:
        sys.argv = saved_argv


if __name__ == "__main__":
    main()
