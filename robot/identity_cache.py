"""A bounded cache of what is computed from an object, keyed by the object's identity.

Meshes are not hashable by value at a useful cost, and a scene's objects keep their meshes for
as long as they are planned with: identity is the key. Each entry keeps its object, so that
its ``id`` is not reused by another object while the entry lives.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any


class IdentityCache:
    """Values computed once per ``(owner, *extra)``; the oldest entry goes first past ``size``.

    Args:
        size: Entries kept at most.
    """

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self.size = size
        self._entries: dict[tuple, tuple[Any, Any]] = {}

    def get(self, owner: Any, extra: tuple[Hashable, ...], compute: Callable[[], Any]) -> Any:
        """The value for ``owner`` (by identity) and ``extra`` (by value), computed if new."""
        key = (id(owner), *extra)
        entry = self._entries.get(key)
        if entry is None or entry[0] is not owner:
            if len(self._entries) >= self.size:
                self._entries.pop(next(iter(self._entries)))
            entry = self._entries[key] = (owner, compute())
        return entry[1]

    def __len__(self) -> int:
        return len(self._entries)
