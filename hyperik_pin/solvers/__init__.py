"""Solvers: matrices in, joint velocities out. Importing this package registers them."""

from . import baselines, recursive
from .base import LevelReport, Solution, Solver
from .registry import available_solvers, get_solver, register_solver

try:  # the hierarchical QP registers itself when its module is present
    from . import hqp  # noqa: F401
except ImportError:  # pragma: no cover - hqp.py is part of the package
    pass

__all__ = ["LevelReport", "Solution", "Solver", "available_solvers", "baselines", "get_solver",
           "recursive", "register_solver"]
