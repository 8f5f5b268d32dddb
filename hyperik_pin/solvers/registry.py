"""Solvers by name: ``get_solver("exact")``, ``available_solvers()``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..exceptions import UnknownSolverError
from .base import Solver

SolverFactory = Callable[..., Solver]

_REGISTRY: dict[str, SolverFactory] = {}


def register_solver(name: str, factory: SolverFactory) -> None:
    """Register ``factory(**options) -> Solver`` under ``name``."""
    _REGISTRY[name] = factory


def available_solvers() -> tuple[str, ...]:
    """Names of every registered solver."""
    return tuple(sorted(_REGISTRY))


def get_solver(name: str, **options: Any) -> Solver:
    """A new solver instance (solvers may keep warm-start state per controller)."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise UnknownSolverError(name, _REGISTRY) from None
    return factory(**options)
