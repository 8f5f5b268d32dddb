"""Frozen dataclasses made without their ``__init__``, for the records of a control tick.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (about
0.2 µs a field on these machines); a tick makes several records of up to 13 fields.
:func:`record` gives the same object from a dict of every field, set at once. The call
sites pass every field (defaults included); the tests compare each record the tick makes
with the class's own ``__init__`` on the same values.
"""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")

_new = object.__new__
_set = object.__setattr__


def record(cls: type[T], fields: dict[str, Any]) -> T:
    """An instance of the frozen dataclass ``cls`` (no ``__post_init__``, no slots) with
    ``fields``, which must hold every field of ``cls`` and nothing else."""
    obj = _new(cls)
    _set(obj, "__dict__", fields)
    return obj
