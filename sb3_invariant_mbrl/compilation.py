"""
Optional ``torch.compile`` of the training computations (``compile_model=True``): the model trainers' losses,
SAC's critic loss and the actor's value expansion.

Only pure loss computations are compiled (no optimizer step, no ``.item()``), so a fallback can simply run the
same function eagerly. On a CPU the default inductor mode is used; on a GPU ``"reduce-overhead"``, which
captures CUDA graphs (the shapes of every compiled function are static: fixed batch sizes and horizons). Where
compilation is unavailable (no C++ compiler, an unsupported Python, a backend error), the function warns once, in
one line, and runs eagerly from then on. With compilation off, nothing here runs and results are bit-identical
to the eager code.
"""

import warnings
from collections.abc import Callable
from typing import Any

import torch as th


def compile_mode(device: th.device | str) -> str | None:
    """``torch.compile``'s mode for ``device``: CUDA graphs on a GPU, inductor's default elsewhere."""
    return "reduce-overhead" if th.device(device).type == "cuda" else None


def _compile_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [ImportError, OSError]
    try:
        from torch._dynamo.exc import TorchDynamoException

        errors.append(TorchDynamoException)
    except ImportError:  # pragma: no cover - a torch without dynamo
        pass
    return tuple(errors)


class CompiledFunction:
    """
    ``function`` compiled with ``torch.compile`` on its first call, or ``function`` itself where that fails
    (one ``RuntimeWarning``). Dynamo traces through ``nn.GRU`` here (``allow_rnn``), so the world model's
    rollout is one graph instead of a graph per step.

    :param function: A pure function of tensors (no optimizer step, no host synchronisation).
    :param device: Where it runs (chooses the mode, see :func:`compile_mode`).
    :param name: What it computes, for the warning.
    """

    def __init__(self, function: Callable[..., Any], device: th.device | str, name: str) -> None:
        self.function = function
        self.name = name
        self.compiled: Callable[..., Any] | None = None
        try:
            self.compiled = th.compile(function, mode=compile_mode(device), dynamic=False)
        except Exception as error:  # th.compile itself refuses (e.g. an unsupported Python)
            self._fall_back(error)

    def _fall_back(self, error: BaseException) -> None:
        self.compiled = None
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        warnings.warn(
            f"compile_model: torch.compile is unavailable for the {self.name} ({type(error).__name__}: {message[:200]}); "
            "running it eagerly.",
            RuntimeWarning,
            stacklevel=3,
        )

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.compiled is None:
            return self.function(*args, **kwargs)
        try:
            with th._dynamo.config.patch(allow_rnn=True):
                return self.compiled(*args, **kwargs)
        except _compile_errors() as error:
            self._fall_back(error)
            return self.function(*args, **kwargs)


def maybe_compiled(function: Callable[..., Any], enabled: bool, device: th.device | str, name: str) -> Callable[..., Any]:
    """``function`` compiled (:class:`CompiledFunction`) when ``enabled``, else ``function`` itself."""
    return CompiledFunction(function, device, name) if enabled else function


#: The SACSVG methods that ``compile_model=True`` replaces, per instance, with compiled versions (never saved).
COMPILED_METHODS = ("_critic_loss", "_value_expansion")


def compile_algorithm(algorithm: Any) -> None:
    """
    Give a SACSVG-like ``algorithm`` compiled versions of SAC's critic loss and the actor's value expansion, as
    instance attributes (listed in :data:`COMPILED_METHODS`, which saving excludes). Its model trainer compiles its
    own loss (``ModelTrainer.enable_compilation``).
    """
    for name in COMPILED_METHODS:
        method = getattr(type(algorithm), name).__get__(algorithm)
        setattr(algorithm, name, CompiledFunction(method, algorithm.device, name.strip("_").replace("_", " ")))
