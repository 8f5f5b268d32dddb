"""hyperik-pin: strict-priority inverse kinematics for hyper-redundant (snake) robots.

Joint limits first, obstacle avoidance second, end-effector pose third, solved at
velocity level every control tick on Pinocchio, coal and a hierarchical QP.
"""

from .controller import Controller, ControllerSettings, TickReport
from .exceptions import (
    BackendNotInstalledError,
    ConfigError,
    HyperIKError,
    ModelError,
    ObstacleError,
    SolverError,
    StartStateError,
    TargetError,
    UnknownBackendError,
    UnknownKeyError,
    UnknownSolverError,
    VelocityError,
    XacroError,
)
from .kinematics import Kinematics
from .model import RobotModel
from .obstacles import EntranceZone, Obstacle
from .scenario import Scenario, load_scenario
from .simulation import RunResult, load_run, run_scenario
from .solvers import LevelReport, Solution, available_solvers, get_solver
from .stack import EqualityRows, InequalityRows, Level, StackProblem
from .trajectory import CubicSplineTrajectory
from .urdf import SnakeSpec, render_snake_urdf, snake_urdf_path

__version__ = "0.1.0"

__all__ = [
    "BackendNotInstalledError",
    "ConfigError",
    "Controller",
    "ControllerSettings",
    "CubicSplineTrajectory",
    "EntranceZone",
    "EqualityRows",
    "HyperIKError",
    "InequalityRows",
    "Kinematics",
    "Level",
    "LevelReport",
    "ModelError",
    "Obstacle",
    "ObstacleError",
    "RobotModel",
    "RunResult",
    "Scenario",
    "SnakeSpec",
    "Solution",
    "SolverError",
    "StackProblem",
    "StartStateError",
    "TargetError",
    "TickReport",
    "UnknownBackendError",
    "UnknownKeyError",
    "UnknownSolverError",
    "VelocityError",
    "XacroError",
    "available_solvers",
    "get_solver",
    "load_run",
    "load_scenario",
    "render_snake_urdf",
    "run_scenario",
    "snake_urdf_path",
]
