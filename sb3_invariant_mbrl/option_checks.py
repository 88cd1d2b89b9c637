"""
Checks of option values, each a one-line ``ValueError`` that names the option and what it takes: the pieces every
options family builds its one validation function from (the causal trainer's options and its discovery rules'
in ``trainers/``, the expansion trust rules' in ``algorithms/expansion_trust.py``).

An :data:`OptionCheck` is called as ``check(name, value)``; ``name`` is the option as the user wrote it (with its
family's prefix, e.g. ``"discovery_kwargs score_windows"``). Standard library and numpy only.
"""

import math
from collections.abc import Callable, Collection, Mapping
from typing import Any

import numpy as np

#: ``check(name, value)``: raise a one-line ``ValueError`` naming ``name`` where ``value`` is not valid.
OptionCheck = Callable[[str, Any], None]


def is_integer(value: Any) -> bool:
    """An ``int`` or numpy integer, not a ``bool``."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A real number (``int``, ``float`` or numpy's), not a ``bool`` and not NaN."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) and not math.isnan(value)


def integer_at_least(minimum: int) -> OptionCheck:
    """An integer ``>= minimum``."""

    def check(name: str, value: Any) -> None:
        if not is_integer(value) or value < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}.")

    return check


def number_above(bound: float, inclusive: bool = False, meaning: str = "") -> OptionCheck:
    """
    A real number ``> bound`` (``>= bound`` with ``inclusive``).

    :param meaning: What the option is, added to the message (e.g. ``"a ratio of errors"``).
    """
    relation = ">=" if inclusive else ">"
    what = ", ".join(["a number", *([meaning] if meaning else [])])

    def check(name: str, value: Any) -> None:
        if not is_number(value) or not (value >= bound if inclusive else value > bound):
            raise ValueError(f"{name} must be {relation} {bound:g} ({what}), got {value!r}.")

    return check


def number_between(low: float, high: float) -> OptionCheck:
    """A real number strictly between ``low`` and ``high``."""

    def check(name: str, value: Any) -> None:
        if not is_number(value) or not low < value < high:
            raise ValueError(f"{name} must be a number in ({low:g}, {high:g}), got {value!r}.")

    return check


def finite_number(name: str, value: Any) -> None:
    """A finite real number."""
    if not is_number(value) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}.")


def boolean(name: str, value: Any) -> None:
    """``True`` or ``False`` (numpy's too), not a truthy value of another type."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}.")


def one_of(choices: Collection[str]) -> OptionCheck:
    """One of the names ``choices``."""

    def check(name: str, value: Any) -> None:
        if not isinstance(value, str) or value not in choices:
            research = getattr(choices, "research_names", None)  # a Registry: say where its research options live
            shelf = f" (research options {research()}: sb3_invariant_mbrl.research)" if research and research() else ""
            raise ValueError(f"Unknown {name} {value!r}: use one of {sorted(choices)}{shelf}.")

    return check


def layer_sizes(name: str, value: Any) -> None:
    """Hidden-layer widths: a list or tuple of integers ``>= 1`` (e.g. ``[64, 64]``)."""
    if not isinstance(value, (list, tuple)) or not all(is_integer(width) and width >= 1 for width in value):
        raise ValueError(f"{name} must be a list of layer widths, integers >= 1 such as [64, 64], got {value!r}.")


def optional(check: OptionCheck) -> OptionCheck:
    """``None``, or a value that ``check`` accepts."""

    def check_optional(name: str, value: Any) -> None:
        if value is not None:
            check(name, value)

    return check_optional


def options_mapping(name: str, value: Any) -> None:
    """``None`` or a dict of options by name (string keys)."""
    if value is not None and (not isinstance(value, Mapping) or not all(isinstance(key, str) for key in value)):
        raise ValueError(f"{name} must be a dict of options by name, e.g. dict(option=value), got {value!r}.")


def options_dict(name: str, value: Any) -> dict[str, Any]:
    """``value`` as a dict of options (``None``: none), refused by :func:`options_mapping` where it is not one."""
    options_mapping(name, value)
    return dict(value or {})


def check_options(checks: Mapping[str, OptionCheck], options: Mapping[str, Any], owner: str, prefix: str = "") -> None:
    """
    Refuse an option that ``checks`` does not hold (naming the valid ones), and every value its check refuses.

    :param checks: Each accepted option's check, by name.
    :param owner: Whose options they are, for the message (e.g. ``"the 'drop' rule"``).
    :param prefix: Put before each option's name in the messages (e.g. ``"discovery_kwargs "``).
    """
    unknown = sorted(set(options) - set(checks))
    if unknown:
        raise ValueError(f"{prefix}{unknown} are not options of {owner} (its options: {sorted(checks)}).")
    for name, value in options.items():
        checks[name](prefix + name, value)


def model_options(model_class: type) -> list[str]:
    """The size options of a dynamics model class: its constructor's parameters after ``obs_dim`` and ``action_dim``."""
    import inspect

    parameters = inspect.signature(model_class.__init__).parameters
    return [name for name in parameters if name not in ("self", "obs_dim", "action_dim")]
