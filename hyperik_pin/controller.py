"""The per-tick controller: kinematics once, tasks to matrices, a solver, a report."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, cast

import numpy as np

from ._cascade import SOLVED, hqp_tick
from ._kernels import (
    ACTIVE_SET_ROWS,
    Q_LANDED,
    Q_NOT_FINITE,
    all_finite,
    axes_distance,
    both_finite,
    checked_euler_step,
    closing_in,
    joint_bounds,
    measured_state,
    past_limits,
    recursive_tick,
    same_values,
    stack_rows,
)
from ._records import ArrayBlocks, record
from .exceptions import ConfigError, SolverError, StartStateError, TargetError, VelocityError
from .kinematics import Kinematics
from .model import RobotModel
from .obstacles import DistanceEngine, Obstacle, ObstacleState, PairDistances
from .solvers import Solution, Solver, get_solver
from .solvers.hqp import HierarchicalQPSolver
from .solvers.recursive import ExactSolver, RecursiveSolver, SuccessiveSolver
from .stack import EqualityRows, FloatArray, InequalityRows, Level, StackProblem
from .tasks import JointLimitTask, ObstacleAvoidanceTask, PoseTask
from .tasks.obstacle_avoidance import NearPairs

logger = logging.getLogger(__name__)

#: Target provider: time [s] -> (position (3,), velocity (3,)) in the world [m, m/s].
TargetFunction = Callable[[float], tuple[FloatArray, FloatArray]]

INEQUALITY_METHODS = frozenset({"hqp"})
#: Methods that honour inequality rows beside their equality rows.
GUARDED_METHODS = frozenset({"exact", "successive"})
#: Bisection steps of the step check (the scale is found to 2^-8), and how many times a
#: landing that fails on pairs the bisection did not watch restarts it with those pairs.
STEP_CHECK_BISECTIONS = 8
STEP_CHECK_ROUNDS = 3


@dataclass(frozen=True)
class ControllerSettings:
    """Gains and options of the controller (every field has the YAML key of the same name).

    Attributes:
        dt: Control period [s].
        pose_gain: K of the tip task [1/s].
        joint_limit_band: β [rad]. joint_limit_gain: λ_JL [1/s].
        joint_limit_activation: ``smooth`` | ``binary``.
        max_joint_velocity: |qdot| bound [rad/s].
        obstacle_gain: Escape-velocity gain [1/s] (recursive solvers).
        obstacle_damper_gain: ξ [m/s] (hqp). obstacle_safety_fraction: d_s = fraction * d_m.
        obstacle_combine: ``stack`` | ``sum``. obstacle_rows: ``per_obstacle`` (the thesis:
            the critical link only) | ``per_link`` (every link within d_i), for the
            recursive solvers; hqp_obstacle_rows: the same for ``hqp`` (default
            ``per_link``: an inequality row only binds when it must, so more rows cost no
            tracking, and the guarantee covers every link, not only the nearest).
        obstacle_guard: Recursive solvers also get the velocity-damper rows of ``hqp`` as
            inequalities, saturated when violated (the clearance guarantee); ``False`` is the
            thesis's method alone.
        step_check: Check every step where it lands (the distances at ``q + qdot dt``) and,
            if a body point would come within d_m / 2 of an obstacle, or closer to one it is
            already within d_m / 2 of, scale qdot back toward zero until none does (methods
            that handle obstacles); the report gives the scale. The obstacle rows are first
            order; this makes the clearance hold for steps of any size. For the chapter-2
            baselines the check only declares.
        posture_gain: Gain [1/s] of an optional fourth level below the tip,
            ``qdot = -k (q - q_mid)`` on the limited joints (0 = off): the thesis's push to
            the centre, kept where it cannot disturb the three priorities.
        activation_projector: ``full`` | ``weighted``, recursive solvers: what a partly
            active row (0 < α < 1) takes from the levels below: its whole direction (the
            exact projector; a link that has just entered d_i is held there) or the share
            its damped increment achieves (``RecursiveSolver.solve``).
        damping_epsilon, damping_max: Damped pseudo-inverse settings.
        qp_backend: Backend of ``hqp``.
    """

    dt: float = 0.01
    pose_gain: float = 10.0
    joint_limit_band: float = 0.1
    joint_limit_gain: float = 0.3
    joint_limit_activation: Literal["smooth", "binary"] = "smooth"
    max_joint_velocity: float = 2.0
    obstacle_gain: float = 3.0
    obstacle_damper_gain: float = 0.5
    obstacle_safety_fraction: float = 1.0
    obstacle_combine: Literal["stack", "sum"] = "stack"
    obstacle_rows: Literal["per_obstacle", "per_link"] = "per_obstacle"
    hqp_obstacle_rows: Literal["per_obstacle", "per_link"] = "per_link"
    posture_gain: float = 0.0
    joint_centering: Literal["off", "above_pose"] = "off"
    obstacle_guard: bool = True
    step_check: bool = True
    activation_projector: Literal["full", "weighted"] = "full"
    damping_epsilon: float = 0.02
    damping_max: float = 0.02
    qp_backend: str = "proxsuite"

    def __post_init__(self) -> None:
        for name in _POSITIVE:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError("<settings>", f"controller.{name}", f"must be > 0, got {value!r}")
        for name in _NON_NEGATIVE:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError("<settings>", f"controller.{name}", f"must be >= 0, got {value!r}")
        if not 0.0 <= self.obstacle_safety_fraction <= 1.0:
            raise ConfigError("<settings>", "controller.obstacle_safety_fraction",
                              f"must be in [0, 1] (d_s = fraction * d_m <= d_m), got "
                              f"{self.obstacle_safety_fraction!r}")
        from .solvers.qp_backends import describe_backends, known_backends

        if self.qp_backend not in known_backends():
            raise ConfigError("<settings>", "controller.qp_backend",
                              f"unknown QP backend {self.qp_backend!r}; valid backends: "
                              f"{describe_backends()}")
        for name, valid in SETTING_CHOICES.items():
            if getattr(self, name) not in valid:
                raise ConfigError("<settings>", f"controller.{name}",
                                  f"{getattr(self, name)!r} is not valid; choose one of "
                                  f"{', '.join(valid)}")


_POSITIVE = ("dt", "max_joint_velocity", "joint_limit_band", "damping_epsilon")
_NON_NEGATIVE = ("pose_gain", "joint_limit_gain", "obstacle_gain", "obstacle_damper_gain",
                 "posture_gain", "damping_max")
SETTING_CHOICES = {"joint_limit_activation": ("smooth", "binary"), "obstacle_combine": ("stack", "sum"),
            "obstacle_rows": ("per_obstacle", "per_link"),
            "hqp_obstacle_rows": ("per_obstacle", "per_link"),
            "joint_centering": ("off", "above_pose"),
            "activation_projector": ("full", "weighted")}


class _Workspace(NamedTuple):
    """Arrays the compiled tick writes and the controller reads in the same tick:
    the near pairs' clearance (room,) and J_d (room, n), and the figures of
    :func:`hyperik_pin._kernels.recursive_tick`, which it writes to ``reals`` (7,) and
    ``ints`` (13,): the levels' figures (2, 3) and the tip error (1,), the levels (2, 4)
    and the counts (5,), each also a view of its own."""

    near_clear: FloatArray
    near_j: FloatArray
    reals: FloatArray
    ints: np.ndarray
    figures: FloatArray
    levels: np.ndarray
    counts: np.ndarray
    error: FloatArray


class _FixedInputs(NamedTuple):
    """The compiled tick's inputs that follow the tasks and the settings they were formed
    from: the joint bounds' after q, the obstacles' after the joint Jacobians, the tip
    task's axes and gain."""

    #: What they were formed from, compared by identity: the joint, obstacle, guard and
    #: pose tasks, the settings, the solver, the method and ``use_compiled_rows``.
    key: tuple[object, ...]
    #: :attr:`Controller.compiled_rows` for these; the fields below are only formed if so.
    compiled: bool
    limits: tuple[Any, ...]
    obstacles: tuple[Any, ...]
    axes: np.ndarray
    pose_gain: float
    #: The same, packed for :func:`hyperik_pin._kernels.recursive_tick`: the joints'
    #: values (4, n) and flags (2, n), the segments' support, the obstacles' values
    #: (3, O) and the constants (8,).
    packed: tuple[Any, ...]


#: ``Controller._near`` when the last solve's near pairs are in the workspace.
_NEAR_IN_WORKSPACE = NearPairs(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                               np.zeros(0), np.zeros((0, 0)))
#: The level names of the compiled recursive tick below the joint limits.
_LEVEL_NAMES = ("obstacles", "pose")
#: The landed posture :func:`hyperik_pin._kernels.measured_state` compares with when the
#: last tick left none.
_NO_LANDING = np.zeros(0)


def _plain(x: Any) -> FloatArray:
    """``x`` as a float64 array that is C-contiguous and writable, the kind the compiled
    tick is loaded for: ``x`` itself when it is one, else a copy. A read-only or strided
    array (a caller's view, a ``setflags(write=False)`` buffer) would have numba load or
    compile another version of every kernel it reaches, in the middle of a run."""
    a = np.asarray(x, dtype=np.float64)
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, dtype=np.float64)


@dataclass(frozen=True)
class TickReport:
    """Everything measured in one tick (SPEC §7).

    Attributes:
        t: Time [s]. tip_position, target_position: [m], (3,). ee_error: |e| [m].
        clearance: Per-obstacle minimum clearance [m], (O,). critical_link: (O,).
        joint_activation: h_i, (n,). obstacle_activation: α_i, (O,).
        solution: The solver's result with per-level reports.
        solve_time_s: Wall time of the whole tick [s].
        clearance_infeasible: A pair below d_m still closes in after the solve: the
            obstacle level is not being kept (joint bounds forbid it, or the method does
            not enforce obstacles). ``level_status["obstacles"]`` is then ``infeasible``.
        level_status: Status of each level by name (``joint_limits``, ``obstacles``, ...).
            ``joint_limits`` is ``degraded`` while the measured q is past a joint's limit
            (measurement noise, a push): that joint returns toward its range at no more
            than the joint task's ``max_velocity``, over as many ticks as it takes.
        step_scale: The factor the step check scaled qdot by (1 = not scaled; below 1,
            every level below the obstacles is ``degraded``).
    """

    t: float
    tip_position: FloatArray
    target_position: FloatArray
    ee_error: float
    clearance: FloatArray
    critical_link: np.ndarray
    joint_activation: FloatArray
    obstacle_activation: FloatArray
    solution: Solution
    solve_time_s: float
    clearance_infeasible: bool = False
    level_status: dict[str, str] = field(default_factory=dict)
    step_scale: float = 1.0


class Controller:
    """Three strict priorities: joint limits, obstacles, tip pose.

    Args:
        robot: The robot.
        obstacles: The world.
        target: Time -> (target position, target velocity).
        method: Registered solver name (``exact``, ``successive``, ``hqp``, baselines).
        settings: Gains and options.
        pose_task: Tip task (defaults to planar x-z position).
        locked_joints: Joints whose velocity is forced to zero (faults).
    """

    # made from the settings (:attr:`settings`), unless given or assigned
    solver: Solver
    joint_task: JointLimitTask
    obstacle_task: ObstacleAvoidanceTask
    obstacle_guard_task: ObstacleAvoidanceTask
    pose_task: PoseTask
    #: made from the settings and the method, always
    scales_steps: bool

    def __init__(self, robot: RobotModel, obstacles: tuple[Obstacle, ...],
                 target: TargetFunction, method: str = "exact",
                 settings: ControllerSettings | None = None,
                 pose_task: PoseTask | None = None,
                 locked_joints: FloatArray | None = None) -> None:
        self.robot = robot
        self.obstacles = obstacles
        self.target = target
        self.method = method
        self.kinematics = Kinematics(robot)
        self.distances = DistanceEngine(obstacles, robot.segments.radius)
        self.locked = (np.zeros(robot.nv, dtype=bool) if locked_joints is None
                       else np.asarray(locked_joints, dtype=bool))
        if self.locked.shape != (robot.nv,):
            raise ConfigError("<controller>", "locked_joints",
                              f"must be {robot.nv} booleans, one per joint, got shape "
                              f"{self.locked.shape}")
        if pose_task is not None:
            self.pose_task = pose_task  # given: kept when the settings change
        self._derived: dict[str, Any] = {}
        self.settings = settings or ControllerSettings()  # the solver and the tasks
        self.uses_inequalities = method in INEQUALITY_METHODS
        self.last_state: ObstacleState | None = None
        # d_m / 2 of each obstacle: the step check's floor
        self._guard_floor = 0.5 * self._derived["obstacle_task"].critical_distance
        self._mid = 0.5 * (np.nan_to_num(robot.lower) + np.nan_to_num(robot.upper))
        self._near: NearPairs | None = None
        # (q, distances) where the last checked step landed; the kinematics are there too
        self._landed: tuple[FloatArray, ObstacleState] | None = None
        #: The measured q was past a joint limit at this tick's start (``joint_limits`` is
        #: then reported ``degraded``).
        self._past_limit = False
        #: :meth:`step` may form its rows in one compiled call (see :attr:`compiled_rows`);
        #: ``False`` makes every tick take :meth:`build_problem`.
        self.use_compiled_rows = True
        self._work: _Workspace | None = None
        self._plain_integrate = type(self).integrate is Controller.integrate
        #: fresh qdot, bounds (3, n), obstacle activations and saturated joints per tick
        n = robot.nv
        self._outputs = ArrayBlocks((((n,), np.float64), ((3, n), np.float64),
                                     ((len(obstacles),), np.float64), ((n,), np.bool_)))
        self._fixed: _FixedInputs | None = None
        self._near_of: tuple[np.ndarray, np.ndarray] = (np.zeros(0, dtype=np.int64),) * 2
        if obstacles:
            self._load_rare_kernels()

    def _load_rare_kernels(self) -> None:
        """Load (or compile) now the compiled functions of the tick's rare paths, which the
        first ticks of a run may not take: the step check's scaling (forward kinematics
        alone, :meth:`Kinematics.segments_at`) and the first-order check after a scaled
        step (:func:`hyperik_pin._kernels.closing_in`, through
        :meth:`_clearance_infeasible`). Else the first scaled step of a process loads them
        mid-run: that tick took 15.8 ms, the next scaled ones 1.0-1.4 (cache warm). The
        calls take no near pair and change nothing."""
        n, none = self.robot.nv, np.zeros(0, dtype=np.int64)
        self.kinematics.segments_at(self._mid.copy())
        self._clearance_infeasible(NearPairs(none, none, np.zeros(0), np.zeros((0, n))),
                                   np.zeros(n))
        if self.uses_inequalities and isinstance(self.solver, HierarchicalQPSolver):
            self._load_hand_over_kernels(self.solver)

    def _load_hand_over_kernels(self, qp: HierarchicalQPSolver) -> None:
        """Load now what ``hqp``'s hand-over to the Python cascade runs (the rows formed
        from Python, the cascade's active set and its backend), which a run takes only on
        a tick the compiled cascade cannot finish: else that tick loads them (121 ms at 200
        joints and 100 spheres, measured). The rows come from a kinematics of its own at
        the middle of the limits (2.6 ms to make at 200 joints: it makes no Pinocchio
        ``Data`` for a serial chain), and two small problems of this robot's size, which
        take the backend (a level of more than ``ACTIVE_SET_ROWS`` rows) and the active
        set, go to a solver of its own with ``qp``'s backend and default options: the
        kernels are the process's, and the controller's kinematics, solver and warm starts
        are left as they are."""
        fixed = self._fixed_inputs()
        if not fixed.compiled:
            return
        kin, n = Kinematics(self.robot), self.robot.nv
        kin.update(self._mid.copy())
        state = self.distances.state(kin.segment_start, kin.segment_end)
        limits, near, tip = self._kernel_inputs(kin, state, kin.tip_position.copy(),
                                                np.zeros(3), fixed)
        scratch = HierarchicalQPSolver(backend=qp.backend_name)
        joint_bounds(*limits)  # the Python cascade's, with the compiled one switched off
        stack_rows(*near, False, True, *tip)  # type: ignore[call-arg]
        lower, upper = -np.ones(n), np.ones(n)
        many = ACTIVE_SET_ROWS + 1
        pushed = np.zeros((many, n))
        pushed[np.arange(many), np.arange(many) % n] = 1.0  # q_i >= 0.5: 0 is infeasible
        pull = np.full((1, n), 1.0 / math.sqrt(n))  # toward -1, against the rows
        for rows in (pushed, pushed[:1].copy()):
            scratch.solve_levels(self._hqp_problem(
                lower, upper, InequalityRows(rows, np.full(rows.shape[0], 0.5),
                                             np.full(rows.shape[0], np.inf)),
                EqualityRows(pull, -np.ones(1), np.ones(1))))

    def _hqp_problem(self, lower: FloatArray, upper: FloatArray, obstacle_rows: InequalityRows,
                     pose_rows: EqualityRows) -> StackProblem:
        """``hqp``'s two levels with the compiled rows, as its Python cascade takes them:
        the obstacles' inequality rows, then the tip's equality rows."""
        n = self.robot.nv
        return StackProblem(lower, upper, (
            Level(_LEVEL_NAMES[0], EqualityRows.empty(n), obstacle_rows),
            Level(_LEVEL_NAMES[1], pose_rows, InequalityRows.empty(n))), self.robot.joint_names)

    @property
    def settings(self) -> ControllerSettings:
        """Gains and options. Assigning new settings (between ticks) rebuilds what is made
        from them: the solver (its warm starts start afresh), the joint-limit, obstacle
        and guard tasks (the locked joints kept) and the pose task, each unless it is one
        you gave or assigned yourself, which is kept as it is."""
        return self._settings

    @settings.setter
    def settings(self, settings: ControllerSettings) -> None:
        if not isinstance(settings, ControllerSettings):
            raise ConfigError("<controller>", "settings",
                              f"expected ControllerSettings, got {type(settings).__name__}")
        derived = self.__dict__.get("_derived")
        if derived is None:  # before __init__ (a subclass): __init__ derives
            self._settings = settings
            return
        if derived and settings is self._settings:
            return  # the same (frozen) settings: nothing to rebuild, warm starts kept
        self._derive(settings)  # first: if it raises, nothing has changed
        self._settings = settings

    def _derive(self, s: ControllerSettings) -> None:
        """The solver and the tasks of settings ``s``; an attribute that is not the one
        made from the previous settings (given or assigned by the user) is kept."""
        method, robot, obstacles = self.method, self.robot, self.obstacles
        options: dict[str, object] = {}
        if method in ("exact", "successive"):
            options = {"epsilon": s.damping_epsilon, "max_damping": s.damping_max,
                       "activation_projector": s.activation_projector}
        elif method in INEQUALITY_METHODS:
            options = {"backend": s.qp_backend}
        dm = np.array([o.critical_distance for o in obstacles])
        di = np.array([o.influence_distance for o in obstacles])
        obstacle_task = ObstacleAvoidanceTask(
            dm, di, s.obstacle_safety_fraction * dm, s.obstacle_gain, s.obstacle_damper_gain,
            s.obstacle_combine,
            s.hqp_obstacle_rows if method in INEQUALITY_METHODS else s.obstacle_rows, "smooth")
        derived: dict[str, Any] = {
            "solver": get_solver(method, **options),
            "joint_task": JointLimitTask(robot.lower, robot.upper, s.joint_limit_band,
                                         s.joint_limit_gain, s.max_joint_velocity,
                                         s.joint_limit_activation, self.locked),
            "obstacle_task": obstacle_task,
            "obstacle_guard_task": dataclasses.replace(obstacle_task, rows=s.hqp_obstacle_rows),
            # the last pose task made from the settings, with their gain (its axes kept)
            "pose_task": dataclasses.replace(self._derived.get("pose_task", PoseTask()),
                                             gain=s.pose_gain),
        }
        for name, value in derived.items():
            current = getattr(self, name, None)
            if current is None or current is self._derived.get(name):
                setattr(self, name, value)
        self._derived = derived
        self.scales_steps = s.step_check and (method in GUARDED_METHODS
                                              or method in INEQUALITY_METHODS)

    def follow_settings(self, name: str) -> None:
        """Take the current ``name`` attribute (``"pose_task"``, ``"joint_task"``, ...) as
        made from the settings: new :attr:`settings` then replace it (a pose task keeps
        its axes and takes the new ``pose_gain``). :meth:`Scenario.controller` does so
        with the scenario's pose task."""
        if name not in self._derived:
            raise ConfigError("<controller>", name, f"not made from the settings; one of "
                              f"{', '.join(self._derived)}")
        self._derived[name] = getattr(self, name)

    def _refuse_copy(self, how: str) -> TypeError:
        return TypeError(
            f"a Controller cannot be {how}: it holds Pinocchio data, coal requests and solver "
            "workspaces tied to this one (a shallow copy would share them and its ticks would "
            "disturb this controller's). Make another instead: Controller(c.robot, "
            "c.obstacles, c.target, c.method, c.settings, pose_task=c.pose_task, "
            "locked_joints=c.locked) (and any task you assigned), or "
            "scenario.controller(method=...)")

    def __copy__(self) -> Controller:
        raise self._refuse_copy("copied")

    def __deepcopy__(self, memo: dict[int, Any]) -> Controller:
        raise self._refuse_copy("copied")

    def __reduce_ex__(self, protocol: Any) -> Any:
        raise self._refuse_copy("pickled")

    @property
    def compiled_rows(self) -> bool:
        """Does :meth:`step` form its rows in one compiled call
        (:func:`hyperik_pin._kernels.stack_rows`)?

        With the default tasks: the tip position, no centering or posture level; for
        ``exact`` and ``successive`` stacked per-obstacle escape rows with the smooth
        activation and the guard's per-link rows of the same obstacles (or no guard), for
        ``hqp`` per-link dampers. The rows are those of :meth:`build_problem` (tested),
        formed without its task objects, and solved in the same call by the library's own
        solvers (``ExactSolver``, ``SuccessiveSolver``, ``HierarchicalQPSolver``; not a
        subclass, whose ``solve`` may differ). Any other setting or solver, or
        ``use_compiled_rows = False``, takes :meth:`build_problem` and ``solver.solve``.
        """
        s, task, guard = self.settings, self.obstacle_task, self.obstacle_guard_task
        common = (self.use_compiled_rows and type(self.pose_task) is PoseTask
                  and self.pose_task.orientation is None and type(task) is ObstacleAvoidanceTask
                  and type(self.joint_task) is JointLimitTask and task.activation == "smooth"
                  and s.joint_centering == "off" and s.posture_gain == 0.0)
        # the library's own solvers only: the compiled calls do what their solve does, and
        # a subclass may do something else
        if self.method in INEQUALITY_METHODS:  # hqp: the per-link dampers, the tip
            return (common and task.rows == "per_link"
                    and type(self.solver) is HierarchicalQPSolver)
        return (common and self.method in GUARDED_METHODS
                and type(self.solver) in (ExactSolver, SuccessiveSolver)
                and task.combine == "stack" and task.rows == "per_obstacle"
                and (not s.obstacle_guard or (
                    type(guard) is ObstacleAvoidanceTask and guard.rows == "per_link"
                    and guard.critical_distance is task.critical_distance
                    and guard.influence_distance is task.influence_distance
                    and guard.safety_distance is task.safety_distance
                    and guard.damper_gain == task.damper_gain)))

    def lock_joint(self, index: int) -> None:
        """Force joint ``index`` (0-based) to zero velocity from now on (a fault)."""
        if isinstance(index, bool) or not isinstance(index, int | np.integer) \
                or not 0 <= index < self.robot.nv:
            raise SolverError(f"lock_joint: no joint {index!r}; joints are 0..{self.robot.nv - 1} "
                              f"(0-based; 1..{self.robot.nv} in YAML)")
        self.locked = self.locked.copy()
        self.locked[index] = True
        made = self.joint_task is self._derived.get("joint_task")
        self.joint_task = dataclasses.replace(self.joint_task, locked=self.locked)
        if made:  # still the settings' task, with the lock: new settings keep the lock
            self._derived["joint_task"] = self.joint_task

    # ---------------------------------------------------------------- checking
    def check_start(self, q: FloatArray, *, allow_penetration: bool = False) -> ObstacleState:
        """Refuse a start outside the limits or inside an obstacle; returns the distances."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.robot.nv,) or not np.all(np.isfinite(q)):
            raise StartStateError(f"q0 must be {self.robot.nv} finite angles, got shape "
                                  f"{q.shape}")
        bad = np.flatnonzero((q < self.robot.lower) | (q > self.robot.upper))
        if bad.size:
            i = int(bad[0])
            raise StartStateError(
                f"q0[{i}] = {q[i]:.6g} rad is outside the limits of joint "
                f"{self.robot.joint_names[i]!r}: [{self.robot.lower[i]:.6g}, "
                f"{self.robot.upper[i]:.6g}]")
        self.kinematics.update(q)
        state = self.distances.state(self.kinematics.segment_start, self.kinematics.segment_end)
        inside = np.flatnonzero(state.clearance < 0)
        if inside.size and not allow_penetration:
            k = int(inside[0])
            raise StartStateError(
                f"the start penetrates obstacle {self.obstacles[k].name!r}: clearance "
                f"{state.clearance[k]:.4g} m at link {int(state.critical_link[k]) + 1} "
                "(move q0, or allow it explicitly with start.allow_penetration: true)")
        return state

    # -------------------------------------------------------------------- tick
    def build_problem(self, q: FloatArray, t: float) -> tuple[StackProblem, ObstacleState,
                                                              FloatArray, FloatArray]:
        """Kinematics, distances and all task matrices at (q, t), without solving."""
        kin = self.kinematics
        state, target_pos, target_vel = self._measure(_plain(q), t)
        bounds = self.joint_task.bounds(kin.q, self.settings.dt)
        # J_d of every near pair: the first-order clearance check after the solve, and the
        # per-link inequality rows (the same pairs in the same order)
        self._near = self._near_pairs(state)
        if self.uses_inequalities:
            obstacle_level = Level("obstacles", EqualityRows.empty(self.robot.nv),
                                   self.obstacle_task.inequality_rows(kin, state, self._near))
        else:
            guard = (self.obstacle_guard_task.inequality_rows(kin, state, self._near)
                     if self.settings.obstacle_guard and self.method in GUARDED_METHODS
                     else InequalityRows.empty(self.robot.nv))
            obstacle_level = Level("obstacles",
                                   self.obstacle_task.equality_rows(kin, state, self._near),
                                   guard)
        pose = self.pose_task.equality_rows(kin, target_pos, target_vel)
        pose_level = Level("pose", pose, InequalityRows.empty(self.robot.nv))
        mid = np.where(self.robot.limited, self._mid, kin.q)
        rest = -self.settings.joint_limit_gain * (kin.q - mid)
        levels = [obstacle_level, pose_level]
        if self.settings.joint_centering == "above_pose":
            # The thesis's H e_1 (3.1-3.2): rows of the identity weighted by the joint-limit
            # activation, pushing toward the centre, below the obstacles and above the tip.
            limited = np.flatnonzero(self.robot.limited & (bounds.activation > 0))
            rows = np.eye(self.robot.nv)[limited]
            target = -self.settings.joint_limit_gain * (kin.q - mid)[limited]
            levels.insert(1, Level.from_equalities("joint_centering", rows, target,
                                                   bounds.activation[limited]))
        if self.settings.posture_gain > 0:
            limited = np.flatnonzero(self.robot.limited)
            rows = np.eye(self.robot.nv)[limited]
            target = -self.settings.posture_gain * (kin.q - mid)[limited]
            levels.append(Level.from_equalities("posture", rows, target))
        problem = StackProblem(bounds.lower, bounds.upper, tuple(levels),
                               self.robot.joint_names, rest)
        return problem, state, target_pos, bounds.activation

    def _measure(self, q: FloatArray, t: float) -> tuple[ObstacleState, FloatArray, FloatArray]:
        """Check q (float64, :func:`_plain`), bring kinematics (``kinematics.q``) and
        distances to it, and the target at t: (distances, target position, target
        velocity)."""
        kin = self.kinematics
        landed, self._landed = self._landed, None
        code = (measured_state(q, _NO_LANDING if landed is None else landed[0])
                if q.shape == (self.robot.nv,) else Q_NOT_FINITE)
        if code == Q_NOT_FINITE:
            bad = (np.flatnonzero(~np.isfinite(q)) if q.shape == (self.robot.nv,)
                   else np.zeros(0, dtype=int))
            where = (f"q[{int(bad[0])}] (joint {self.robot.joint_names[int(bad[0])]!r}) is "
                     f"{q[int(bad[0])]}" if len(bad) else f"shape {q.shape}")
            raise StartStateError(f"measured q must be {self.robot.nv} finite angles: {where}")
        if code == Q_LANDED:
            assert landed is not None
            state = landed[1]  # the step check left the kinematics and distances here
            # our own Euler step under the settings' joint task lands past a limit only
            # on its way back to it; a subclass's integrate or another task may not
            joints = self.joint_task
            if (self._past_limit or not self._plain_integrate
                    or joints is not self._derived.get("joint_task")):
                self._past_limit = bool(past_limits(q, joints.lower, joints.upper))
        else:
            kin.update(q)
            state = self.distances.state(kin.segment_start, kin.segment_end)
            joints = self.joint_task
            past = bool(past_limits(q, joints.lower, joints.upper))
            if past and not self._past_limit:
                outside = np.flatnonzero((q < joints.lower) | (q > joints.upper))
                logger.warning("t=%.4f: measured q past a joint limit (%s); returning at up to "
                               "%g rad/s, joint_limits degraded", t,
                               ", ".join(f"{self.robot.joint_names[i]} {q[i]:.4f} not in "
                                         f"[{joints.lower[i]:.4f}, {joints.upper[i]:.4f}]"
                                         for i in outside[:4]), joints.max_velocity)
            self._past_limit = past
        target_pos, target_vel = self.target(t)
        target_pos, target_vel = _plain(target_pos), _plain(target_vel)
        if not (target_pos.shape == target_vel.shape == (3,)):
            raise TargetError(f"target at t={t} must be a position and a velocity of shape "
                              f"(3,), got shapes {target_pos.shape}, {target_vel.shape}")
        if not both_finite(target_pos, target_vel):
            raise TargetError(f"target at t={t} is not finite: {target_pos}, {target_vel}")
        return state, target_pos, target_vel

    def _compiled_solve(self, q: FloatArray, t: float, fixed: _FixedInputs
                        ) -> tuple[Solution, FloatArray, FloatArray, ObstacleState, FloatArray,
                                   FloatArray, FloatArray, bool | None, bool | None,
                                   float | None]:
        """:meth:`build_problem` + solve of ``hqp`` with the rows of one compiled call
        (:attr:`compiled_rows`): (solution, lower, upper, distances, target position,
        joint activations, obstacle activations, then what the call found if it did, else
        None: the first-order check of :meth:`_clearance_infeasible` on the solution,
        whether qdot is finite, the tip error [m]). ``exact`` and ``successive`` take
        :meth:`_recursive_step`."""
        state, target_pos, target_vel = self._measure(q, t)
        limits, near, tip = self._kernel_inputs(self.kinematics, state, target_pos, target_vel,
                                                fixed)
        obs, links = near[0], near[1]
        names = _LEVEL_NAMES
        start = time.perf_counter()
        qp = cast(HierarchicalQPSolver, self.solver)
        if qp.compiled and qp.use_active_set:
            qdot, bounds, alpha, saturated = self._outputs.take()
            work = self._workspace(obs.size)
            (code, figures, bound_counts, remembered, memory_q, memory_slack, ids, id_off,
             in_off, closing) = hqp_tick(  # type: ignore[call-arg]
                *limits, *near, *tip, qp.tolerance, qp.rank_tolerance, qp.active_tolerance,
                qp.dual_tolerance, qdot, bounds, alpha, saturated, work.near_clear,
                work.near_j)
            self._near = _NEAR_IN_WORKSPACE if obs.size else None
            self._near_of = (obs, links)
            if code == SOLVED:
                solution = qp.cascade_solution(qdot, figures, saturated, bound_counts,
                                               remembered, memory_q, memory_slack, ids, id_off,
                                               in_off, names, start)
                return (solution, bounds[0], bounds[1], state, target_pos, bounds[2], alpha,
                        bool(closing), None, None)
        else:
            bounds = joint_bounds(*limits)
        # the Python cascade (the compiled one handed over, or is switched off), on the
        # levels as build_problem makes them
        eq_a, eq_b, eq_w, _, in_c, in_lo, in_hi, _, near_clear, near_j, alpha = stack_rows(  # type: ignore[call-arg]
            *near, False, True, *tip)
        self._near = NearPairs(obs, links, near_clear, near_j) if obs.size else None
        solution = qp.solve_levels(self._hqp_problem(bounds[0], bounds[1],
                                                     InequalityRows(in_c, in_lo, in_hi),
                                                     EqualityRows(eq_a, eq_b, eq_w)))
        return (solution, bounds[0], bounds[1], state, target_pos, bounds[2], alpha, None, None,
                None)

    def _kernel_inputs(self, kin: Kinematics, state: ObstacleState, target_pos: FloatArray,
                       target_vel: FloatArray, fixed: _FixedInputs
                       ) -> tuple[tuple[Any, ...], tuple[Any, ...], tuple[Any, ...]]:
        """The compiled ``hqp`` tick's inputs at ``kin``'s state and ``state``: the joint
        bounds', the near pairs' and obstacles' (the near pairs first), the tip's."""
        pairs = state.pairs
        obs, links = self._near_list(pairs)
        limits: tuple[Any, ...] = (kin.q, *fixed.limits)
        near: tuple[Any, ...] = (
            obs, links, pairs.point_index, pairs.pair_link_points, pairs.pair_normals,
            pairs.clearance, state.clearance, state.critical_link, state.link_point,
            state.normal, kin.joint_jacobian, *fixed.obstacles)
        tip: tuple[Any, ...] = (kin.tip_support, fixed.axes, kin.tip_position, target_pos,
                                target_vel, fixed.pose_gain)
        return limits, near, tip

    def _near_list(self, pairs: PairDistances) -> tuple[np.ndarray, np.ndarray]:
        """The near pairs (obstacle, link) of the obstacle task's influence distances as they
        are now: the engine's list when they are the engine's values (then
        :meth:`PairDistances.within` takes it without comparing)."""
        influence, engine = self.obstacle_task.influence_distance, self.distances.influence
        return pairs.within(engine if influence.shape == engine.shape
                            and same_values(influence, engine) else influence)

    def _recursive_step(self, q: FloatArray, t: float, fixed: _FixedInputs,
                        start: float) -> tuple[FloatArray, TickReport]:
        """:meth:`step` of ``exact`` and ``successive`` with the compiled rows: the
        measurement, the solve in one compiled call
        (:func:`hyperik_pin._kernels.recursive_tick`: the joint bounds, the rows, the
        solve, the first-order check and the tip error), the step check's landing, and the
        report. The same results as :meth:`build_problem` and ``solver.solve`` (tested),
        in one method: each call between the compiled ones costs a control tick of 30 µs
        about a percent."""
        kin = self.kinematics
        state, target_pos, target_vel = self._measure(q, t)
        pairs = state.pairs
        obs, links = self._near_list(pairs)
        solver = cast(RecursiveSolver, self.solver)
        # fresh arrays for what the tick hands out, the workspace for the rest
        qdot, bounds, alpha, saturated = self._outputs.take()
        work = self._workspace(obs.size)
        solve_start = time.perf_counter()
        joint_values, joint_flags, support, obstacle_values, constants = fixed.packed
        recursive_tick(
            kin.q, joint_values, joint_flags, obs, links, pairs.point_index,
            pairs.pair_link_points, pairs.pair_normals, pairs.clearance, state.clearance,
            state.critical_link, state.link_point, state.normal, kin.joint_jacobian, support,
            obstacle_values, kin.tip_support, fixed.axes, kin.tip_position, target_pos,
            target_vel, constants, solver.variant == "exact", solver.weighted,
            solver.epsilon, solver.max_damping, solver.max_saturation_passes,
            solver.max_inequality_passes, solver.inequality_tolerance,
            solver.infeasible_tolerance, qdot, bounds, alpha, saturated, work.near_clear,
            work.near_j, work.reals, work.ints)
        self._near = _NEAR_IN_WORKSPACE if obs.size else None
        self._near_of = (obs, links)
        counts = work.counts.tolist()
        solution = solver.solution(qdot, work.figures, work.levels, saturated, counts,
                                   _LEVEL_NAMES, solve_start)
        closing, finite = counts[3:]
        return self._finish(q, t, start, qdot, solution, bool(finite), bool(closing), state,
                            bounds[0], bounds[1], target_pos, work.error.item(), bounds[2],
                            alpha)

    def _workspace(self, pairs: int) -> _Workspace:
        """The compiled tick's workspace, with room for ``pairs`` near pairs."""
        work = self._work
        if work is None or work.near_clear.shape[0] < pairs:
            room = max(pairs, 2 * (0 if work is None else work.near_clear.shape[0]), 16)
            reals, ints = np.empty(7), np.empty(13, dtype=np.int64)
            work = self._work = _Workspace(np.empty(room), np.empty((room, self.robot.nv)),
                                           reals, ints, reals[:6].reshape(2, 3),
                                           ints[:8].reshape(2, 4), ints[8:], reals[6:])
        return work

    def _predicted(self) -> NearPairs | None:
        """The near pairs of the last solve with their J_d (:meth:`_near_pairs`), for the
        first-order check; the compiled tick leaves them in its workspace."""
        if self._near is not _NEAR_IN_WORKSPACE:
            return self._near
        assert self._work is not None
        obs, links = self._near_of
        m = obs.shape[0]
        return NearPairs(obs, links, self._work.near_clear[:m].copy(),
                         self._work.near_j[:m].copy())

    def _fixed_inputs(self) -> _FixedInputs:
        """:attr:`compiled_rows` and the compiled tick's inputs that change only with the
        tasks, the settings or the solver (the tasks and settings are frozen dataclasses:
        all is formed again when one of them, the solver or the method is replaced)."""
        fixed = self._fixed
        if fixed is not None:  # the key compared in place (a tuple and map cost twice that)
            key = fixed.key
            if (key[0] is self.joint_task and key[1] is self.obstacle_task
                    and key[2] is self.obstacle_guard_task and key[3] is self.pose_task
                    and key[4] is self._settings and key[5] is self.solver
                    and key[6] is self.method and key[7] is self.use_compiled_rows):
                return fixed
        key = (self.joint_task, self.obstacle_task, self.obstacle_guard_task, self.pose_task,
               self.settings, self.solver, self.method, self.use_compiled_rows)
        joints, task, pose = self.joint_task, self.obstacle_task, self.pose_task
        compiled = self.compiled_rows
        limits: tuple[Any, ...] = ()
        obstacles: tuple[Any, ...] = ()
        packed: tuple[Any, ...] = ()
        if compiled:
            limited, lo_pos, hi_pos, mid, band, locked = joints._fixed
            limits = (lo_pos, hi_pos, mid, band, limited, locked, float(joints.max_velocity),
                      float(self.settings.dt), float(joints.gain), joints.activation == "smooth")
            obstacles = (self.robot.segments.support, task.critical_distance,
                         task.influence_distance, task.safety_distance, float(task.gain),
                         float(task.damper_gain))
            constants = np.array([joints.max_velocity, self.settings.dt, joints.gain,
                                  joints.activation == "smooth", task.gain, task.damper_gain,
                                  bool(self.settings.obstacle_guard), pose.gain], dtype=float)
            packed = (np.array([lo_pos, hi_pos, mid, band], dtype=float),
                      np.array([limited, locked], dtype=np.bool_), self.robot.segments.support,
                      np.array([task.critical_distance, task.influence_distance,
                                task.safety_distance], dtype=float), constants)
        fixed = self._fixed = _FixedInputs(
            key, compiled, limits, obstacles, np.array(pose.position_axes, dtype=np.int64),
            float(pose.gain), packed)
        return fixed

    def step(self, q: FloatArray, t: float) -> tuple[FloatArray, TickReport]:
        """One control tick: joint velocity [rad/s] and the tick's report."""
        start = time.perf_counter()
        q = _plain(q)  # what every compiled call of the tick takes it as
        checked: bool | None = None  # the first-order check, if the solve made it
        fixed = self._fixed_inputs()
        if fixed.compiled and not self.uses_inequalities:
            return self._recursive_step(q, t, fixed, start)
        finite: bool | None = None  # qdot is finite, and the tip error, if the solve said
        err: float | None = None
        if fixed.compiled:
            (solution, lower, upper, state, target_pos, h, alpha, checked, finite,
             err) = self._compiled_solve(q, t, fixed)
            qdot = solution.qdot
        else:
            problem, state, target_pos, h = self.build_problem(q, t)
            solution = self.solver.solve(problem)
            lower, upper = problem.lower, problem.upper
            alpha = self.obstacle_task.activations(state)
            qdot = self._solved_qdot(solution)
        if finite is None:
            finite = all_finite(qdot)
        if err is None:
            err = axes_distance(target_pos, self.kinematics.tip_position, fixed.axes)
        return self._finish(q, t, start, qdot, solution, finite, checked, state, lower, upper,
                            target_pos, err, h, alpha)

    def _solved_qdot(self, solution: Solution) -> FloatArray:
        """A solver's qdot as float64, checked to be one velocity per joint: the compiled
        solves make theirs so, any other solver (a subclass, a baseline) is checked here,
        where its qdot enters the tick."""
        qdot = np.asarray(solution.qdot, dtype=np.float64)
        if qdot.shape != (self.robot.nv,):
            raise SolverError(f"{self.method}: qdot must be {self.robot.nv} velocities, got "
                              f"shape {qdot.shape}")
        return qdot

    def _hold_still(self, qdot: FloatArray, statuses: dict[str, str], t: float
                    ) -> tuple[FloatArray, dict[str, str], None]:
        """A solve gave a non-finite qdot: never hand it to a robot. Hold still, and say so:
        (zero qdot, every level ``failed``, no first-order check)."""
        logger.warning("t=%.4f: %s returned a non-finite qdot; holding still", t, self.method)
        return np.zeros_like(qdot), {name: "failed" for name in statuses}, None

    def _finish(self, q: FloatArray, t: float, start: float, qdot: FloatArray,
                solution: Solution, finite: bool, checked: bool | None, state: ObstacleState,
                lower: FloatArray, upper: FloatArray, target_pos: FloatArray, err: float,
                h: FloatArray, alpha: FloatArray) -> tuple[FloatArray, TickReport]:
        """Every solve's end: a non-finite qdot held still (:meth:`_hold_still`), the step
        check (:meth:`_check_step`) of ``qdot`` from ``q`` (both float64 (n,): the solve's,
        :meth:`_solved_qdot`), and the tick's qdot and report:
        the obstacle level's status (``infeasible`` when a pair lands below its floor or,
        with no scaling, the first-order check ``checked`` fails; None:
        :meth:`_clearance_infeasible`), the levels below it ``degraded`` by a scaled step.
        ``err`` is the tip's error before the step check's landing moves the kinematics."""
        statuses = solution.level_statuses()
        if not finite:
            qdot, statuses, checked = self._hold_still(qdot, statuses, t)
        self.last_state = state
        # the landing replaces the kinematics' tip position, and every tick has its own
        # state: the report takes them as they are now
        tip = self.kinematics.tip_position
        scale, landed_clear = 1.0, True
        if self.obstacles and self._settings.step_check:  # the attribute: every tick
            qdot, scale, landed_clear = self._check_step(q, qdot, state, lower, upper)
        infeasible = not landed_clear or (
            checked if checked is not None and scale == 1.0
            else self._clearance_infeasible(self._predicted(), qdot))
        if scale < 1.0:
            below = list(statuses)
            for name in below[below.index("obstacles") + 1:] if "obstacles" in below else below:
                if statuses.get(name) == "ok":
                    statuses[name] = "degraded"
        if infeasible:
            statuses["obstacles"] = "infeasible"
        if self._past_limit and statuses.get("joint_limits") == "ok":
            statuses["joint_limits"] = "degraded"  # q was past a limit: not all of it kept
        elapsed = time.perf_counter() - start
        return qdot, record(TickReport, {
            "t": t, "tip_position": tip, "target_position": target_pos.copy(), "ee_error": err,
            "clearance": state.clearance, "critical_link": state.critical_link,
            "joint_activation": h, "obstacle_activation": alpha, "solution": solution,
            "solve_time_s": elapsed, "clearance_infeasible": infeasible,
            "level_status": statuses, "step_scale": scale})

    def _land(self, q: FloatArray, qdot: FloatArray, now: FloatArray | None = None,
              guard: FloatArray | None = None) -> tuple[FloatArray, ObstacleState, bool]:
        """Kinematics and distances where ``qdot`` takes ``q`` (both (n,) float64) in one
        tick, and whether a pair lands below ``min(now, guard)``
        (:meth:`DistanceEngine.landing`)."""
        robot, kin = self.robot, self.kinematics
        # the Euler step of integrate, with the kinematics in one compiled call unless a
        # subclass has its own step
        if self._plain_integrate:
            q_next = kin.advance(q, qdot, float(self._settings.dt), robot.lower, robot.upper)
        else:
            q_next = self.integrate(q, qdot)
            kin.update(q_next, copy=False)  # a fresh array of our own
        if now is None or guard is None:
            return q_next, self.distances.state(kin.segment_start, kin.segment_end), False
        state, below = self.distances.landing(kin.segment_start, kin.segment_end, now, guard)
        return q_next, state, below

    def _check_step(self, q: FloatArray, qdot: FloatArray, state: ObstacleState,
                    lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, float, bool]:
        """The step check (``ControllerSettings.step_check``): (qdot, scale, landed clear).

        A pair may not land below ``min(its clearance now, d_m / 2)``. ``qdot`` is scaled
        toward the point of the joint bounds nearest to zero (zero unless noise put q
        outside a limit), which always keeps the clearance of static obstacles. The scale
        is found by bisection on the pairs that failed, with forward kinematics only, and
        the landing is then checked on every pair. Methods that do not handle obstacles
        are only checked.
        """
        q_next, landed, below = self._land(q, qdot, state.pairs.clearance, self._guard_floor)
        if not below:
            self._landed = (q_next, landed)
            return qdot, 1.0, True
        floor = np.minimum(state.pairs.clearance, self._guard_floor[:, None]) - 1e-12
        failed = landed.pairs.clearance < floor
        if not self.scales_steps:
            self._landed = (q_next, landed)
            return qdot, 1.0, False
        rest = np.clip(0.0, lower, upper)
        watched = failed
        hi = 1.0
        for _ in range(STEP_CHECK_ROUNDS):
            obs, links = np.nonzero(watched)

            def clear(scale: float, obs: np.ndarray = obs, links: np.ndarray = links) -> bool:
                starts, ends = self.kinematics.segments_at(
                    self.integrate(q, rest + scale * (qdot - rest)))
                return all(self.distances.pair_clearance(int(k), int(i), starts[i], ends[i])
                           >= floor[k, i] for k, i in zip(obs, links, strict=True))

            if not clear(0.0):
                break
            lo = 0.0
            for _ in range(STEP_CHECK_BISECTIONS):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if clear(mid) else (lo, mid)
            scaled = rest + lo * (qdot - rest)
            q_next, landed, _ = self._land(q, scaled)
            self._landed = (q_next, landed)
            failed = landed.pairs.clearance < floor
            if not failed.any():
                logger.debug("step check: qdot scaled by %.4f", lo)
                return scaled, lo, True
            watched, hi = watched | failed, lo
        q_next, landed, _ = self._land(q, rest)
        self._landed = (q_next, landed)
        return rest, 0.0, not bool(np.any(landed.pairs.clearance < floor))

    def _near_pairs(self, state: ObstacleState) -> NearPairs | None:
        """Every near pair with its J_d, for the first-order check (and the guard rows)."""
        pairs = state.pairs
        obs, links = pairs.near_pairs()
        if obs.size == 0:
            return None
        points, _, normals = pairs.points(obs, links)
        return NearPairs(obs, links, pairs.clearance[obs, links],
                         self.kinematics.reduced_jacobians(points, links, normals))

    def _clearance_infeasible(self, predicted: NearPairs | None, qdot: FloatArray) -> bool:
        """True when the obstacle level is not being kept after the solve.

        That is, for a link within d_i of an obstacle: it is below d_m and still closing
        in, or the step is predicted to take it through the surface (d + ḋ dt < 0). Then
        the joint bounds forbid better, or the method does not enforce obstacles (the
        chapter-2 baselines). Every near link is checked, not only the critical one.
        """
        if predicted is None:
            return False
        return bool(closing_in(predicted.clearance, predicted.jacobians, predicted.obstacles,
                               self.obstacle_task.critical_distance,
                               np.ascontiguousarray(qdot, dtype=float), float(self.settings.dt)))

    def integrate(self, q: FloatArray, qdot: FloatArray) -> FloatArray:
        """Euler step (2.3), ``q + qdot dt``, kept inside the limits against rounding; a
        joint already past a limit (a measured ``q``) is kept from going further past it,
        not moved onto it (:func:`hyperik_pin._kernels.checked_euler_step`).

        Raises:
            StartStateError: ``q`` is not ``nv`` finite angles.
            VelocityError: ``qdot`` is not ``nv`` finite velocities.
        """
        q, qdot = _plain(q), _plain(qdot)
        lower, upper = self.robot.lower, self.robot.upper
        if q.shape == qdot.shape == lower.shape:  # one compiled loop, which checks finiteness
            try:
                return checked_euler_step(q, qdot, float(self._settings.dt), lower, upper)
            except ValueError:
                pass  # said below
        self._integrate_error(q, qdot)
        raise VelocityError(f"integrate: cannot step q (shape {q.shape}) with qdot (shape "
                            f"{qdot.shape})")

    def _integrate_error(self, q: FloatArray, qdot: FloatArray) -> None:
        """Raise the error that :meth:`integrate`'s ``q`` or ``qdot`` deserves."""
        n, names = self.robot.nv, self.robot.joint_names
        for value, what, error in ((q, "angles", StartStateError),
                                   (qdot, "velocities", VelocityError)):
            name = "q" if error is StartStateError else "qdot"
            if value.shape != (n,):
                raise error(f"integrate: {name} must be {n} finite {what}, got shape "
                            f"{value.shape}")
            bad = np.flatnonzero(~np.isfinite(value))
            if bad.size:
                i = int(bad[0])
                raise error(f"integrate: {name} must be {n} finite {what}: {name}[{i}] "
                            f"(joint {names[i]!r}) is {value[i]}")
