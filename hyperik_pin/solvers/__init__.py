"""Solvers: matrices in, joint velocities out. Importing this package registers them."""

from . import baselines, hqp, recursive
from .base import LevelReport, Solution, Solver
from .registry import available_solvers, get_solver, register_solver

__all__ = ["LevelReport", "Solution", "Solver", "available_solvers", "baselines", "get_solver",
           "hqp", "recursive", "register_solver"]
