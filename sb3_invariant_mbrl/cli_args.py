"""
Argument checks shared by the package's command lines (standard library only, so the numpy-only tabular
CLI can use them): a parser whose errors are one line, and argparse ``type=`` functions that reject a bad
value before any work starts.
"""

import argparse
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (the usage is left to ``--help``); sub-commands inherit it."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(text: str, kind: type) -> float:
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer ``>= minimum``."""

    def check(text: str) -> int:
        value = int(_number(text, int))
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text}")
        return value

    check.__name__ = f"int_at_least_{minimum}"
    return check


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


def positive_float(text: str) -> float:
    value = _number(text, float)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def open_unit_interval(text: str) -> float:
    """A probability strictly between 0 and 1 (a test level, a discount)."""
    value = _number(text, float)
    if not 0 < value < 1:  # also False for NaN
        raise argparse.ArgumentTypeError(f"expected a number strictly between 0 and 1, got {text}")
    return value


def env_id(text: str) -> str:
    """A registered Gymnasium env id (gymnasium is imported only when the check runs)."""
    import gymnasium as gym

    try:
        gym.spec(text)
    except gym.error.Error as error:
        raise argparse.ArgumentTypeError(f"{error} (a registered Gymnasium id such as Humanoid-v4)") from None
    return text


def check_writable(path: str | Path, folder: bool = False) -> None:
    """
    Make sure an output file (or, with ``folder``, files inside an output folder) can be written, creating
    the folder if needed, so that nothing is lost at the end of a long run.

    :raise ValueError: Naming the path and why it cannot be written.
    """
    path = Path(path)
    target = path if folder else path.parent
    try:
        if not folder and path.is_dir():
            raise IsADirectoryError(f"{path} is a folder")
        target.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=target):
            pass
    except OSError as error:
        raise ValueError(f"Cannot write the output {path} ({error}); choose another path.") from error
