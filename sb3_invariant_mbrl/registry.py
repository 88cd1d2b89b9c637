"""
The named choices of the package (``model_trainer=``, ``expansion_trust=``, the causal trainer's ``discovery=``, the
invariant trainer's ``critic_update=``), each a :class:`Registry` of names to classes.

A registry lists its core: the choices worth making. The research shelf (:mod:`sb3_invariant_mbrl.research`: the
options that lost in the measurements, and the controls) registers its names into the same registries when it is
imported; the core never imports it in code. A name that only the shelf provides loads the shelf on first use, so
every record and yml file that names a research option still runs, while ``sorted(registry)`` and the errors show
the core.
"""

import importlib
from collections.abc import Iterator, Mapping
from typing import Any, Generic, TypeVar

#: The module that registers the research options when it is imported.
RESEARCH_MODULE = "sb3_invariant_mbrl.research"

T = TypeVar("T")


def load_research() -> None:
    """Import the research shelf, which registers its names (once; a plugin load by name, not an import edge)."""
    importlib.import_module(RESEARCH_MODULE)


class Registry(Mapping[str, T], Generic[T]):
    """
    Names to classes for one kind of choice. Iteration (``sorted``, ``items()``) gives the core and the names added by
    :meth:`register`; ``registry[name]`` and ``name in registry`` also find a research name, loading the shelf then.

    :param kind: The argument the names are given to, for messages (``"model_trainer"``).
    :param entries: The core choices, by name.
    :param research: The names the research shelf registers (:data:`RESEARCH_MODULE`).
    """

    def __init__(self, kind: str, entries: Mapping[str, T], research: tuple[str, ...] = ()) -> None:
        self.kind = kind
        self._core: dict[str, T] = dict(entries)
        self._research: dict[str, T | None] = dict.fromkeys(research)

    def register(self, name: str, value: T) -> None:
        """Add (or replace) a core name: a user's own choice."""
        self._core[name] = value
        self._research.pop(name, None)

    def register_research(self, name: str, value: T) -> None:
        """Add a research option (the shelf's modules call this when imported); it stays out of the listing."""
        self._research[name] = value

    def is_research(self, name: str) -> bool:
        """Whether ``name`` is a research option (found through the shelf, not listed with the core)."""
        return name in self._research and name not in self._core

    def research_names(self) -> list[str]:
        """The research options' names, sorted (the shelf is not loaded for this)."""
        return sorted(self._research)

    def __getitem__(self, name: str) -> T:
        if name in self._core:
            return self._core[name]
        if name in self._research:
            if self._research[name] is None:
                load_research()
            value = self._research[name]
            if value is None:
                raise KeyError(f"{RESEARCH_MODULE} did not register {self.kind} {name!r}")
            return value
        raise KeyError(name)

    def __contains__(self, name: Any) -> bool:
        return isinstance(name, str) and (name in self._core or name in self._research)

    def __iter__(self) -> Iterator[str]:
        return iter(self._core)

    def __len__(self) -> int:
        return len(self._core)

    def all_names(self) -> list[str]:
        """The core's and the research shelf's names, sorted."""
        return sorted({*self._core, *self._research})

    def unknown(self, name: Any, also: str = "", kind: str | None = None) -> str:
        """
        The one-line message for a name that is neither: the core's names, then where the research options live.

        :param also: What else the argument takes, after the names (``", a ModelTrainer subclass or an instance"``).
        :param kind: The argument's name in the message, where it is not :attr:`kind` (a CLI flag's).
        """
        research = f" Research options ({', '.join(map(repr, self.research_names()))}) live in {RESEARCH_MODULE}."
        shelf = research if self._research else ""
        return f"Unknown {kind or self.kind} {name!r}. Available: {sorted(self._core)}{also}.{shelf}"


def moved_to_research(module: str, names: Mapping[str, str]) -> Any:
    """
    A module ``__getattr__`` for classes that moved to the research shelf: ``names`` maps each old name to its module
    there, so old imports and pickles (a save file whose ``model_trainer`` was a class) still find them.
    """

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        return getattr(importlib.import_module(names[name]), name)

    return __getattr__
