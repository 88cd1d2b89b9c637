"""
rl-zoo3's video and plot commands on a machine without a display.

- ``record-video``: with no display (Linux, neither ``DISPLAY`` nor ``WAYLAND_DISPLAY``) and no ``MUJOCO_GL``,
  MuJoCo is told to render through EGL (``MUJOCO_GL=egl``: OSMesa and GLFW fail without a display); then one
  frame of the env is rendered before rl-zoo3 starts, so that a backend that cannot render ends the command
  with one line saying what to set or install, not a traceback from inside the recorder.
- ``plot-train``: rl-zoo3 only calls ``plt.show()``, which shows nothing without a display; ``-o FILE`` saves
  the figure instead, and without a display and without ``-o`` the command says so before plotting.
- ``plot-from-file``: rl-zoo3 fails with ``min() arg is an empty sequence`` when an algorithm has a single run
  (``all-plots`` stores its last evaluation as one number); that file is refused with one line first.
"""

import argparse
import gc
import os
import pickle
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

#: The MuJoCo backend chosen where there is no display: the one that renders off screen without one.
HEADLESS_MUJOCO_GL = "egl"


def has_display(environ: Mapping[str, str] = os.environ, platform: str = sys.platform) -> bool:
    """Whether windows can be shown: always off Linux (macOS and Windows have their own), else an X or Wayland display."""
    return not platform.startswith("linux") or bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def headless_rendering_settings(environ: Mapping[str, str] = os.environ, platform: str = sys.platform) -> dict[str, str]:
    """The environment variables to set for off-screen rendering: ``MUJOCO_GL=egl`` without a display, unless set."""
    if has_display(environ, platform) or "MUJOCO_GL" in environ:
        return {}
    return {"MUJOCO_GL": HEADLESS_MUJOCO_GL}


#: MuJoCo's off-screen backends and what each needs, for the message when rendering fails.
OFFSCREEN_BACKENDS = {"egl": "libEGL, from a GPU driver or Mesa", "osmesa": "libOSMesa"}


def rendering_problem(make_env: Callable[[], Any]) -> str | None:
    """
    None if the env made by ``make_env`` (with ``render_mode="rgb_array"``) renders a frame; else one line saying
    what to set or install. An env that cannot be made at all is left to rl-zoo3 to report (None).
    """
    try:
        env = make_env()
    except Exception:
        return None
    problem = None
    with _quiet_cleanup():  # a viewer that failed half-way complains when it is closed and collected
        try:
            env.reset(seed=0)
            env.render()
        except Exception as error:
            problem = _rendering_message(error)
        try:
            env.close()
        except Exception:
            pass
        del env
        gc.collect()
    return problem


def _rendering_message(error: Exception) -> str:
    from gymnasium.error import DependencyNotInstalled

    reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
    if isinstance(error, DependencyNotInstalled):
        return f"error: the env cannot render: {reason}"
    backend = os.environ.get("MUJOCO_GL")
    others = " or ".join(f"MUJOCO_GL={name} (needs {needs})" for name, needs in OFFSCREEN_BACKENDS.items() if name != backend)
    return (
        f"error: the env cannot render off screen with MUJOCO_GL={backend or '(unset)'} ({type(error).__name__}: {reason}). "
        f"Set {others}, or run where there is a display."
    )


@contextmanager
def _quiet_cleanup() -> Iterator[None]:
    """Silence the exceptions that ``__del__`` methods raise within the block (Python prints and ignores them)."""
    original = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        yield
    finally:
        sys.unraisablehook = original


def check_record_video(args: Sequence[str]) -> None:
    """Choose the off-screen backend where there is no display, then refuse an env that cannot render, in one line."""
    os.environ.update(headless_rendering_settings())
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--env", default="CartPole-v1")  # rl-zoo3's default
    known, _ = parser.parse_known_args(list(args))
    if "-h" in args or "--help" in args:
        return
    import gymnasium as gym

    import sb3_invariant_mbrl.envs  # noqa: F401  (registers this package's env ids)

    problem = rendering_problem(lambda: gym.make(known.env, render_mode="rgb_array"))
    if problem is not None:
        raise SystemExit(problem)


def split_output_argument(args: Sequence[str]) -> tuple[list[str], str | None]:
    """``args`` without ``-o FILE`` / ``--output FILE`` (which rl-zoo3's ``plot_train`` does not know), and ``FILE``."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("-o", "--output", default=None)
    known, rest = parser.parse_known_args(list(args))
    return rest, known.output


@contextmanager
def saving_shown_figures(output: str | None) -> Iterator[None]:
    """Within the block, ``plt.show()`` saves the current figure to ``output`` (when given) instead of showing it."""
    if output is None:
        yield
        return
    from matplotlib import pyplot as plt

    original = plt.show

    def save(*args: Any, **kwargs: Any) -> None:
        plt.gcf().savefig(output)
        print(f"Saved the plot to {output}")

    plt.show = save  # type: ignore[assignment]
    try:
        yield
    finally:
        plt.show = original  # type: ignore[assignment]


def check_plot_train(args: Sequence[str], output: str | None) -> None:
    """Refuse, before plotting, a ``plot-train`` that would show nothing: no display and no ``-o FILE``."""
    if output is None and not has_display() and "-h" not in args and "--help" not in args:
        raise SystemExit("error: there is no display to show the plot: pass -o FILE (e.g. -o train.png) to save it.")


def single_run_entries(results: Mapping[str, Any], skip_keys: Sequence[str] = ()) -> list[str]:
    """
    ``"key on env"`` for every entry of an ``all-plots`` results file with a single run (its ``last_evals`` is one
    number), for the algorithms all of whose entries are single runs: those rl-zoo3's ``plot_from_file`` fails on.
    """
    envs = {env: entries for env, entries in results.items() if env != "results_table" and isinstance(entries, Mapping)}
    keys = {key for entries in envs.values() for key in entries if key not in skip_keys}
    failing = []
    for key in sorted(keys):
        entries = [(env, envs[env][key]) for env in envs if key in envs[env]]
        if all(getattr(entry.get("last_evals"), "ndim", 0) == 0 for _, entry in entries):
            failing += [f"{key} on {env}" for env, _ in entries]
    return failing


def check_plot_from_file(args: Sequence[str]) -> None:
    """Refuse, in one line, a results file that rl-zoo3's ``plot_from_file`` would crash on (one run per algorithm)."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("-i", "--input", default=None)
    parser.add_argument("--skip-keys", nargs="+", default=[])
    known, _ = parser.parse_known_args(list(args))
    if known.input is None:
        return
    filename = known.input if known.input.endswith(".pkl") else known.input + ".pkl"
    try:
        with open(filename, "rb") as file:
            results = pickle.load(file)
    except (OSError, pickle.UnpicklingError, EOFError) as error:
        raise SystemExit(f"error: cannot read the results file {filename}: {error}") from None
    failing = single_run_entries(results, known.skip_keys)
    if failing:
        raise SystemExit(
            f"error: plot-from-file needs at least 2 runs (seeds) per algorithm; {filename} has a single run for "
            f"{', '.join(failing)} (rl-zoo3's plot_from_file fails on it). Train another seed and run all-plots again, "
            "or leave the algorithm out with --skip-keys."
        )
