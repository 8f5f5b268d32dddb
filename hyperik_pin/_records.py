"""Frozen dataclasses made without their ``__init__``, for the records of a control tick.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (about
0.2 µs a field on these machines); a tick makes several records of up to 13 fields.
:func:`record` gives the same object from a dict of every field, set at once. The call
sites pass every field (defaults included); the tests compare each record the tick makes
with the class's own ``__init__`` on the same values.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")

_new = object.__new__
_set = object.__setattr__


def record(cls: type[T], fields: dict[str, Any]) -> T:
    """An instance of the frozen dataclass ``cls`` (no ``__post_init__``, no slots) with
    ``fields``, which must hold every field of ``cls`` and nothing else (or, for a
    subclass that computes a field when it is read, what it computes it from)."""
    obj = _new(cls)
    _set(obj, "__dict__", fields)
    return obj


class ArrayBlocks:
    """Fresh arrays of fixed shapes, allocated for many takes at once.

    Each shape is one block of ``count`` arrays, and each :meth:`take` hands out the next
    array of every block (a view): an array handed out is never handed out again, as if
    allocated on its own, at about half the cost of ``np.empty`` (one view instead of one
    allocation). A new set of blocks is allocated when one is used up; the old one lives
    as long as an array that views it.

    Args:
        shapes: Shape and dtype of each array of a take.
        block_bytes: About how many bytes one set of blocks holds (at least one take).
    """

    def __init__(self, shapes: tuple[tuple[tuple[int, ...], Any], ...],
                 block_bytes: int = 1 << 20) -> None:
        self.shapes = tuple((tuple(shape), np.dtype(dtype)) for shape, dtype in shapes)
        per_take = sum(int(np.prod(shape)) * dtype.itemsize for shape, dtype in self.shapes)
        self.count = max(1, min(64, block_bytes // max(per_take, 1)))
        self._next = self.count
        self._blocks: tuple[Any, ...] = ()

    def take(self) -> list[Any]:
        """One array of each shape, none of them handed out before (a list: the callers
        unpack it, and a tuple of it would cost a tenth of the take)."""
        if self._next == self.count:
            empty, c = np.empty, self.count
            self._blocks = tuple(empty((c, *shape), dtype) for shape, dtype in self.shapes)
            self._next = 0
        i = self._next
        self._next = i + 1
        return [block[i] for block in self._blocks]
