"""One registry style for every family of named things in Simify.

Tasks, optimizers, segmenters, completers, drivers, env ids and search configs are each a
:class:`Registry`: entries are added by name with :meth:`Registry.register` (a class decorator,
or a call with the object), or with :meth:`Registry.register_lazy` as a ``"module:attribute"``
path where importing the module would cost every user (the simulated arm imports ManiSkill, the
real one pylibfranka). Lookups by an unknown name raise a ``ValueError`` that lists the valid
names.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Names to objects (classes, factories or plain values) of one kind.

    Args:
        kind: What an entry is, for error messages (``"optimizer"``, ``"driver"``, ...).
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T | str] = {}

    def register(self, name: str, obj: T | None = None) -> Any:
        """Add ``obj`` under ``name``; without ``obj``, a decorator that adds what it decorates.

        A registered class gets ``name`` as its ``name`` attribute, so an instance knows the
        name it is made by.

        Raises:
            ValueError: ``name`` is already taken by another object.
        """

        def add(entry: T) -> T:
            old = self._entries.get(name)
            if old is not None and old is not entry:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            if isinstance(entry, type):
                entry.name = name
            self._entries[name] = entry
            return entry

        return add if obj is None else add(obj)

    def register_lazy(self, name: str, target: str) -> None:
        """Add ``"module:attribute"`` under ``name``, imported on first :meth:`get`."""
        if ":" not in target:
            raise ValueError(f"{self.kind} {name!r}: a lazy entry is 'module:attribute'")
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._entries[name] = target

    def get(self, name: str) -> T:
        """The object registered under ``name`` (a lazy entry is imported now).

        Raises:
            ValueError: Unknown name; the message lists the valid ones.
        """
        if name not in self._entries:
            raise ValueError(f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}")
        entry = self._entries[name]
        if isinstance(entry, str):
            module, attribute = entry.split(":")
            entry = getattr(importlib.import_module(module), attribute)
            if isinstance(entry, type):
                entry.name = name
            self._entries[name] = entry
        return entry

    def make(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Call the entry registered under ``name`` (a class or factory) with the arguments."""
        factory: Callable[..., Any] = self.get(name)  # type: ignore[assignment]
        return factory(*args, **kwargs)

    def names(self) -> tuple[str, ...]:
        """The registered names, in the order they were added."""
        return tuple(self._entries)

    def items(self) -> Iterator[tuple[str, T]]:
        """``(name, object)`` pairs, importing lazy entries."""
        return ((name, self.get(name)) for name in self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {list(self._entries)})"
