"""
Helpers for the algorithms' explicit constructor signatures (sb3-contrib's style): a variant that changes one
default, and the arguments an ``__init__`` hands on to its base by name.
"""

import functools
import inspect
from typing import Any

from sb3_invariant_mbrl.algorithms.presets import InitT


def with_default_model_trainer(init: InitT, model_trainer: str) -> InitT:
    """
    ``init`` with ``model_trainer`` defaulting to ``model_trainer`` (for a subclass such as InvariantTQCSVG that
    changes only that default). The signature ``inspect`` shows is ``init``'s with the new default, so rl-zoo3's
    preset handling and the yml checks see it; ``default_model_trainer`` on the result names the default, for
    ``load()``'s warning about a file of another trainer.
    """
    signature = inspect.signature(init)

    @functools.wraps(init)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
        bound = signature.bind(self, *args, **kwargs)  # model_trainer may also come positionally
        bound.arguments.setdefault("model_trainer", model_trainer)
        init(*bound.args, **bound.kwargs)

    parameters = [p.replace(default=model_trainer) if p.name == "model_trainer" else p for p in signature.parameters.values()]
    wrapper.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
    wrapper.default_model_trainer = model_trainer  # type: ignore[attr-defined]  (what load() warns about)
    return wrapper  # type: ignore[return-value]


def named_arguments(init_locals: dict[str, Any]) -> dict[str, Any]:
    """
    The named parameters of an ``__init__``, from its ``locals()`` taken before it binds a name of its own: every
    one but ``self``, ``kwargs`` and ``__class__`` (the cell of ``super()``), to hand on unchanged, by name, to the
    base's ``__init__``.
    """
    return {name: value for name, value in init_locals.items() if name not in ("self", "kwargs", "__class__")}
