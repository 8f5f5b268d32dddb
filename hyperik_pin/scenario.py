"""Scenarios: a robot, a start, a world, a trajectory and controller settings, from YAML.

The schema is documented in ``docs/scenario-schema.md``; :func:`load_scenario` validates
every key and refuses unknown ones with the nearest valid name.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from .config import Reader, load_yaml
from .controller import SETTING_CHOICES, Controller, ControllerSettings
from .exceptions import ConfigError, HyperIKError, StartStateError, TargetError
from .model import RobotModel
from .obstacles import EntranceZone, Obstacle
from .solvers import available_solvers
from .stack import FloatArray
from .tasks import PoseTask
from .trajectory import CubicSplineTrajectory, Timing
from .urdf import SnakeSpec, snake_urdf_path

logger = logging.getLogger(__name__)

AXES = {"x": 0, "y": 1, "z": 2}
OBSTACLE_KINDS = ("repulsive_sphere", "attractive_sphere", "half_space",
                  "repulsive_capsule", "repulsive_box")


@dataclass(frozen=True)
class JointLock:
    """Fault: joint ``joint`` (0-based) is locked from time ``from_time`` [s] on."""

    joint: int
    from_time: float


@dataclass
class Scenario:
    """A loaded scenario. Build controllers with :meth:`controller`.

    Attributes:
        name, path: Scenario name and the file it came from.
        robot: The robot model. q0: Start configuration [rad], (n,).
        obstacles: The world. trajectory: Tip trajectory in the tracked axes.
        pose_task: Tip task. settings: Controller settings. method: Default solver.
        joint_locks: Scheduled joint faults. q_noise_std: Std of noise on measured q [rad].
        seed: Seed of that noise.
    """

    name: str
    path: Path
    robot: RobotModel
    q0: FloatArray
    obstacles: tuple[Obstacle, ...]
    trajectory: CubicSplineTrajectory
    pose_task: PoseTask
    settings: ControllerSettings
    method: str = "exact"
    joint_locks: tuple[JointLock, ...] = ()
    q_noise_std: float = 0.0
    seed: int = 0
    allow_start_penetration: bool = False
    description: str = ""
    via_points: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def dt(self) -> float:
        return self.settings.dt

    def times(self) -> FloatArray:
        """Tick times [s] from 0 to the end of the trajectory's hold."""
        steps = round(self.trajectory.end_time / self.dt) + 1
        return np.arange(steps, dtype=np.float64) * self.dt

    def target(self, t: float) -> tuple[FloatArray, FloatArray]:
        """World target position and velocity at ``t`` [m, m/s], shapes (3,)."""
        sample = self.trajectory.sample(t)
        pos, vel = np.zeros(3), np.zeros(3)
        axes = list(self.pose_task.position_axes)
        pos[axes], vel[axes] = sample.position, sample.velocity
        return pos, vel

    def controller(self, method: str | None = None, **overrides: Any) -> Controller:
        """A fresh controller on this scenario (``overrides``: ControllerSettings fields)."""
        settings = dataclasses.replace(self.settings, **overrides) if overrides else self.settings
        pose_task = dataclasses.replace(self.pose_task, gain=settings.pose_gain)
        ctl = Controller(self.robot, self.obstacles, self.target, method or self.method,
                         settings, pose_task)
        ctl.follow_settings("pose_task")  # new settings give it their pose gain
        ctl.check_start(self.q0, allow_penetration=self.allow_start_penetration)
        return ctl


# ------------------------------------------------------------------------ loading
def _read_robot(r: Reader, base: Path) -> RobotModel:
    sources = [k for k in ("urdf", "snake", "example_robot_data") if r.has(k)]
    if len(sources) != 1:
        raise r.fail("urdf", "give exactly one of urdf, snake, example_robot_data "
                     f"(got {sources or 'none'})")
    tip = r.str("tip_frame", "tip")
    radius = r.float("link_radius", minimum=0.0) if r.has("link_radius") else None
    try:
        if sources[0] == "urdf":
            path = Path(r.str("urdf"))
            path = path if path.is_absolute() else (base / path)
            if not path.is_file():
                raise r.fail("urdf", f"file not found: {path}")
            robot = RobotModel.from_urdf(path, tip, link_radius=radius)
        elif sources[0] == "snake":
            s = r.sub("snake")
            joints = s.int("joints", minimum=1)
            lengths = (s.vector("link_lengths", joints) if s.has("link_lengths")
                       else np.full(joints, s.float("link_length", 0.5, exclusive_minimum=0.0)))
            limits_raw = (s.vector("limits", joints, allow_none=True) if s.has("limits")
                          else np.full(joints, np.nan))
            spec = SnakeSpec(joints=joints, plane=s.str("plane", "xz", ("xz", "3d")),  # type: ignore[arg-type]
                             link_lengths=tuple(float(v) for v in lengths),
                             link_radius=s.float("radius", 0.01, minimum=0.0),
                             limits=tuple(None if np.isnan(v) else float(v) for v in limits_raw),
                             name=s.str("name", "snake"))
            s.finish({"joints", "plane", "link_lengths", "link_length", "limits", "radius", "name"})
            robot = RobotModel.from_urdf(snake_urdf_path(spec), tip, link_radius=radius)
        else:
            robot = RobotModel.from_example_robot_data(r.str("example_robot_data"), tip,
                                                       link_radius=radius or 0.02)
    except ConfigError:
        raise
    except HyperIKError as exc:
        key = "tip_frame" if "no frame named" in str(exc) else sources[0]
        raise r.fail(key, str(exc)) from None
    if r.has("limits"):
        lim = r.vector("limits", robot.nv, allow_none=True)
        bad = np.flatnonzero(~np.isnan(lim) & ~(lim > 0))
        if bad.size:
            i = int(bad[0])
            raise r.fail(f"limits[{i}]", f"each limit L means [-L, L] and must be > 0 (or "
                         f"null: unlimited); got {lim[i]:g} for joint "
                         f"{robot.joint_names[i]!r}")
        robot.with_limits(np.where(np.isnan(lim), -np.inf, -lim), np.where(np.isnan(lim), np.inf, lim))
    r.finish({"urdf", "snake", "example_robot_data", "tip_frame", "link_radius", "limits"})
    return robot


def _read_obstacle(o: Reader, n_links: int, names: set[str]) -> Obstacle:
    name = o.str("name")
    if name in names:
        raise o.fail("name", f"duplicate obstacle name {name!r}")
    kind = o.str("kind", choices=OBSTACLE_KINDS)
    dm = o.float("critical_distance", minimum=0.0)
    di = o.float("influence_distance", exclusive_minimum=0.0)
    if di <= dm:
        raise o.fail("influence_distance", f"must be > critical_distance ({dm}), got {di}")
    kwargs: dict[str, Any] = {}
    valid = {"name", "kind", "critical_distance", "influence_distance", "exclude_links",
             "entrance_zones", "center"}
    center = o.vector("center", 3)
    if kind in ("repulsive_sphere", "attractive_sphere", "repulsive_capsule"):
        kwargs["radius"] = o.float("radius", exclusive_minimum=0.0)
        valid.add("radius")
    if kind == "half_space":
        kwargs["normal"] = o.vector("normal", 3)
        if np.linalg.norm(kwargs["normal"]) < 1e-9:
            raise o.fail("normal", "must be a non-zero vector (pointing into the free side)")
        valid.add("normal")
    if kind == "repulsive_capsule":
        kwargs["half_extents"] = np.array([0.0, 0.0, o.float("half_length",
                                                             exclusive_minimum=0.0)])
        valid.add("half_length")
    if kind == "repulsive_box":
        he = o.vector("half_extents", 3)
        if np.any(he <= 0):
            raise o.fail("half_extents", f"must be > 0, got {he.tolist()}")
        kwargs["half_extents"] = he
        valid.add("half_extents")
    excluded = o.raw("exclude_links", [])
    if not isinstance(excluded, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                                 for i in excluded):
        raise o.fail("exclude_links", f"expected a list of link numbers 1..{n_links}")
    bad = [i for i in excluded if not 1 <= i <= n_links]
    if bad:
        raise o.fail("exclude_links", f"link {bad[0]} does not exist; links are 1..{n_links}")
    zones = []
    for z in o.items("entrance_zones"):
        zones.append(EntranceZone(z.vector("center", 3), z.float("radius", exclusive_minimum=0.0)))
        z.finish({"center", "radius"})
    o.finish(valid)
    return Obstacle(name, kind, center, dm, di,  # type: ignore[arg-type]
                    excluded_links=frozenset(i - 1 for i in excluded),
                    entrance_zones=tuple(zones), **kwargs)


def _read_settings(c: Reader) -> tuple[ControllerSettings, str]:
    method = c.str("method", "exact", available_solvers())
    values: dict[str, Any] = {}
    for f in dataclasses.fields(ControllerSettings):
        if not c.has(f.name):
            continue
        default = f.default
        if isinstance(default, bool):
            values[f.name] = c.bool(f.name, default)
        elif isinstance(default, str):
            values[f.name] = c.str(f.name, default, SETTING_CHOICES.get(f.name))
        else:
            values[f.name] = c.float(f.name, float(default))  # type: ignore[arg-type]
    c.finish({f.name for f in dataclasses.fields(ControllerSettings)} | {"method"})
    try:
        return ControllerSettings(**values), method
    except ConfigError as exc:
        raise ConfigError(c.path, exc.key, exc.reason) from None


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file; raises ConfigError naming the file and key."""
    path = Path(path)
    data = load_yaml(path)
    r = Reader(str(path), data)
    name = r.str("name", path.stem)
    description = r.str("description", "")
    robot = _read_robot(r.sub("robot"), path.parent)

    start = r.sub("start")
    q0 = start.vector("q", robot.nv)
    allow_pen = start.bool("allow_penetration", False)
    locks = []
    for lk in start.items("locked_joints"):
        joint = lk.int("joint", minimum=1)
        if joint > robot.nv:
            raise lk.fail("joint", f"joint {joint} does not exist; joints are 1..{robot.nv}")
        locks.append(JointLock(joint - 1, lk.float("from_time", 0.0, minimum=0.0)))
        lk.finish({"joint", "from_time"})
    noise = start.float("q_noise_std", 0.0, minimum=0.0)
    seed = start.int("seed", 0, minimum=0)
    start.finish({"q", "allow_penetration", "locked_joints", "q_noise_std", "seed"})
    bad = np.flatnonzero((q0 < robot.lower) | (q0 > robot.upper))
    if bad.size:
        i = int(bad[0])
        raise start.fail(f"q[{i}]", f"{q0[i]:.6g} rad is outside the limits of joint "
                         f"{i + 1} [{robot.lower[i]:.6g}, {robot.upper[i]:.6g}]")

    names: set[str] = set()
    obstacles = []
    for o in r.items("obstacles"):
        try:
            obs = _read_obstacle(o, robot.segments.count, names)
        except ConfigError:
            raise
        except HyperIKError as exc:
            raise ConfigError(str(path), o.key, str(exc)) from None
        names.add(obs.name)
        obstacles.append(obs)

    task = r.sub("task", {})
    axes_names = task.raw("axes", ["x", "z"])
    if not isinstance(axes_names, list) or not axes_names or \
            any(a not in AXES for a in axes_names) or len(set(axes_names)) != len(axes_names):
        raise task.fail("axes", f"expected a list of distinct axes from x, y, z, got {axes_names!r}")
    axes = tuple(AXES[a] for a in axes_names)
    orientation = task.raw("orientation", None)
    if orientation not in (None, "heading"):
        raise task.fail("orientation", f"expected null or 'heading', got {orientation!r}")
    heading = task.float("heading", 0.0) if orientation == "heading" else None
    task.finish({"axes", "orientation", "heading"})

    settings, method = _read_settings(r.sub("controller", {}))
    pose_task = PoseTask(axes, settings.pose_gain, orientation, heading)

    # The tip at q0 resolves the "start" via point.
    probe = Controller(robot, tuple(obstacles), lambda t: (np.zeros(3), np.zeros(3)), "exact",
                       settings, pose_task)
    try:
        probe.check_start(q0, allow_penetration=allow_pen)
    except StartStateError as exc:
        raise ConfigError(str(path), "start.q", str(exc)) from None
    tip0 = probe.kinematics.tip_position[list(axes)]

    tr = r.sub("trajectory")
    raw_points = tr.require("via_points")
    if not isinstance(raw_points, list) or len(raw_points) < 2:
        raise tr.fail("via_points", "expected a list of at least 2 points ('start' allowed)")
    points = []
    for i, p in enumerate(raw_points):
        if p == "start":
            points.append(tip0)
        else:
            points.append(tr.vector(f"via_points[{i}]", len(axes), value=p))
    via = np.array(points)
    reach = float(np.sum(np.linalg.norm(robot.segments.end_local - robot.segments.start_local,
                                        axis=1)))
    base = np.zeros(len(axes))
    far = np.flatnonzero(np.linalg.norm(via - base, axis=1) > reach + 1e-9)
    if far.size:
        i = int(far[0])
        raise tr.fail(f"via_points[{i}]", f"{via[i].tolist()} is out of reach: "
                      f"{np.linalg.norm(via[i]):.3f} m from the base, the robot is {reach:.3f} m long")
    try:
        trajectory = CubicSplineTrajectory(
            via, duration=tr.float("duration", exclusive_minimum=0.0),
            timing=cast(Timing, tr.str("timing", "chord", ("chord", "uniform"))),
            hold=tr.float("hold", 0.0, minimum=0.0))
    except TargetError as exc:
        raise tr.fail("via_points", str(exc)) from None
    tr.finish({"via_points", "duration", "timing", "hold"})
    r.finish({"name", "description", "robot", "start", "obstacles", "task", "trajectory",
              "controller"})
    logger.info("loaded scenario %s from %s", name, path)
    return Scenario(name, path, robot, q0, tuple(obstacles), trajectory, pose_task, settings,
                    method, tuple(locks), noise, seed, allow_pen, description, via)
