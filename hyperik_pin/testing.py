r"""Random snakes, random worlds and a checked closed loop: the guarantees under random input.

Shared by the property tests (``tests/test_properties.py``) and the fuzz campaign
(``benchmarks/fuzz_campaign.py``), so that both draw the same worlds and judge runs by the
same rules. Everything is drawn from one ``numpy.random.Generator`` seeded by
:attr:`WorldParameters.seed`: equal parameters give the same world, byte for byte.

A world (:func:`random_world`):

* a planar (``xz``) or 3D snake of 3-40 joints with random link lengths [m], radius [m]
  and limits [rad], some joints unlimited (rendered from the xacro template, cached);
* a start inside the limits (some joints exactly on a limit);
* 0-30 obstacles of every kind: repulsive and attractive spheres, half-spaces, capsules,
  boxes, shells (an attractive sphere with an entrance zone the body passes through),
  spheres with entrance zones, spheres sitting on excluded links. Most are placed near
  the body (a random gap in ``[0, 2 d_i]`` from a random point of a link) so that they
  act during a short run. A candidate that penetrates the start is redrawn a few times,
  then dropped: the start is clear of every obstacle kept;
* a constant target: reachable, unreachable, behind the base, inside an obstacle, at the
  start tip or at the base;
* controller settings drawn around the defaults (dt, gains, velocity bound, options),
  except ``hqp_obstacle_rows`` and ``obstacle_guard``, which keep the defaults the
  clearance guarantee is claimed for (``per_link``, on).

The rules (:func:`run_checked`), after every step of the closed loop
``q <- Controller.integrate(q, qdot)``:

* each limited joint satisfies ``lower <= q <= upper`` exactly;
* ``q`` and ``qdot`` are finite and ``|qdot| <= max_joint_velocity + 1e-9``;
* a penetration (clearance ``< -1e-9``) is *declared* when the tick that computed the step
  into it reported the obstacle level infeasible (``TickReport.clearance_infeasible`` or
  ``level_status["obstacles"] == "infeasible"``): the run must say so *before* it loses
  the clearance, not after (the tick that measures a penetration may well find the way
  out infeasible, but that does not excuse the step in). A penetration that continues an
  earlier one inherits its classification. An undeclared penetration of a start that was
  clear is a broken guarantee. It is *unguarded* when every penetrating link was at least
  d_i from the obstacle (or inside one of its entrance zones) on the tick before: no row
  of the obstacle level could see it coming.

And one count shared by a test and a benchmark (``benchmarks/controller_making.py``):
:func:`pinocchio_data_made`, the Pinocchio ``Data`` objects a call creates.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .controller import Controller, ControllerSettings
from .exceptions import ConfigError
from .kinematics import Kinematics
from .model import RobotModel
from .obstacles import DistanceEngine, EntranceZone, Obstacle, ObstacleState
from .stack import FloatArray
from .tasks import PoseTask
from .urdf import SnakeSpec, snake_urdf_path

__all__ = [
    "PENETRATION_TOLERANCE",
    "RANDOM_OBSTACLE_KINDS",
    "TARGET_KINDS",
    "VELOCITY_TOLERANCE",
    "CheckedRun",
    "RandomWorld",
    "Violation",
    "WorldParameters",
    "pinocchio_data_made",
    "random_obstacle",
    "random_rotation",
    "random_snake_spec",
    "random_start",
    "random_world",
    "run_checked",
]

#: Where the target is put (see :func:`random_world`).
TARGET_KINDS: tuple[str, ...] = ("reachable", "unreachable", "behind_base", "inside_obstacle",
                                 "at_tip", "at_base")
#: Obstacle recipes (see :func:`random_obstacle`).
RANDOM_OBSTACLE_KINDS: tuple[str, ...] = (
    "repulsive_sphere", "attractive_sphere", "half_space", "repulsive_capsule",
    "repulsive_box", "shell", "zoned_sphere", "excluded_sphere")
#: A clearance below ``-PENETRATION_TOLERANCE`` [m] is a penetration.
PENETRATION_TOLERANCE = 1e-9
#: ``|qdot|`` may exceed the configured bound by this much [rad/s] (rounding).
VELOCITY_TOLERANCE = 1e-9

Plane = Literal["xz", "3d"]
TargetFunction = Callable[[float], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class WorldParameters:
    """What :func:`random_world` is asked for; everything else comes from ``seed``.

    Attributes:
        seed: Seed of the generator (>= 0).
        joints: Number of joints, 3..40.
        plane: ``"xz"`` (planar) or ``"3d"``.
        obstacles: Number of obstacles asked for, 0..30 (candidates that penetrate the
            start and cannot be redrawn are dropped, so a world may have fewer).
        target: One of :data:`TARGET_KINDS`.
        vary_settings: Draw the controller settings too (else the defaults).
    """

    seed: int
    joints: int
    plane: Plane
    obstacles: int
    target: str
    vary_settings: bool = True


@dataclass(frozen=True)
class RandomWorld:
    """A random robot, start, world and target.

    Attributes:
        parameters: What was asked for.
        spec: The snake's template arguments.
        robot: The loaded robot.
        q0: Start configuration [rad], shape (n,), inside the limits, clear of obstacles.
        obstacles: The world (every obstacle clear of the start).
        obstacle_recipes: Recipe of each obstacle, shape (O,) (see :data:`RANDOM_OBSTACLE_KINDS`).
        target_position: Constant target [m], shape (3,).
        pose_task: Tip task (x-z for planar snakes, x-y-z for 3D ones).
        settings: Controller settings.
    """

    parameters: WorldParameters
    spec: SnakeSpec
    robot: RobotModel
    q0: FloatArray
    obstacles: tuple[Obstacle, ...]
    obstacle_recipes: tuple[str, ...]
    target_position: FloatArray
    pose_task: PoseTask
    settings: ControllerSettings

    def target(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Constant target: ``(position (3,), zero velocity (3,))`` [m, m/s]."""
        return self.target_position.copy(), np.zeros(3)

    def controller(self, method: str) -> Controller:
        """A fresh controller of this world with solver ``method``."""
        return Controller(self.robot, self.obstacles, self.target, method, self.settings,
                          self.pose_task)

    def describe(self) -> str:
        """One line for failure messages."""
        p = self.parameters
        kinds: dict[str, int] = {}
        for recipe in self.obstacle_recipes:
            kinds[recipe] = kinds.get(recipe, 0) + 1
        return (f"{p} -> {self.robot.nv} joints, {len(self.obstacles)} obstacles {kinds}, "
                f"target {self.target_position.tolist()}")


@dataclass(frozen=True)
class Violation:
    """One broken rule: at which tick, which rule and what was seen."""

    step: int
    rule: str
    detail: str


@dataclass
class CheckedRun:
    """A closed-loop run and what it broke.

    Attributes:
        method: Solver name.
        q, qdot: (T + 1, n): state and command at each tick (``T`` integration steps).
        clearance: (T + 1, O) [m], measured at each tick.
        declared: (T + 1,) True where the tick declared the obstacle level infeasible.
        limit_violations, velocity_violations, nonfinite: Counts of (tick, joint) entries.
        penetrations_feasible: Ticks x obstacles penetrating without a declaration.
        penetrations_declared: Ticks x obstacles penetrating with a declaration.
        penetrations_unguarded: The part of ``penetrations_feasible`` that came from pairs
            without a row on the tick before (clearance >= d_i, or in an entrance zone).
        pair_clearance: (T + 1, O, L) [m], every (obstacle, link) pair at each tick.
        feasible_events: Each undeclared penetration that starts from a clear tick, as
            (tick, obstacle index, unguarded).
        violations: The first few broken rules, for messages.
        level_status: (T + 1, L) status strings of the levels.
        rank_deficient: Ticks where some level reported rank < rows or ``degraded``.
    """

    method: str
    q: FloatArray
    qdot: FloatArray
    clearance: FloatArray
    declared: np.ndarray
    limit_violations: int = 0
    velocity_violations: int = 0
    nonfinite: int = 0
    penetrations_feasible: int = 0
    penetrations_declared: int = 0
    penetrations_unguarded: int = 0
    pair_clearance: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    feasible_events: list[tuple[int, int, bool]] = field(default_factory=list)
    violations: list[Violation] = field(default_factory=list)
    level_status: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype="<U10"))
    rank_deficient: int = 0

    @property
    def guarantees_kept(self) -> bool:
        """No limit, velocity or finiteness violation and no undeclared penetration."""
        return not (self.limit_violations or self.velocity_violations or self.nonfinite
                    or self.penetrations_feasible)

    def same_as(self, other: CheckedRun, atol: float = 0.0) -> bool:
        """Same states, commands, clearances (bit-identical when ``atol`` is 0) and the
        same declarations and level statuses."""
        def close(a: np.ndarray, b: np.ndarray) -> bool:
            if atol == 0.0:
                return bool(np.array_equal(a, b, equal_nan=True))
            return a.shape == b.shape and bool(np.allclose(a, b, rtol=0.0, atol=atol,
                                                           equal_nan=True))

        return (close(self.q, other.q) and close(self.qdot, other.qdot)
                and close(self.clearance, other.clearance)
                and np.array_equal(self.declared, other.declared)
                and np.array_equal(self.level_status, other.level_status))


def pinocchio_data_made(make: Callable[[], object]) -> tuple[object, int]:
    """``make()``'s result and how many Pinocchio ``Data`` objects it created
    (``Model.createData`` calls). A ``Data`` holds tensors of nv³ entries: 0.36 s to make
    at 200 joints."""
    import pinocchio as pin

    made = 0
    original = pin.Model.createData

    def counted(model: object) -> object:
        nonlocal made
        made += 1
        return original(model)

    pin.Model.createData = counted
    try:
        return make(), made
    finally:
        pin.Model.createData = original


# ------------------------------------------------------------------------ generators
def random_rotation(rng: np.random.Generator) -> FloatArray:
    """A uniformly random rotation matrix (3, 3), from a normalised quaternion."""
    w, x, y, z = rng.normal(size=4)
    norm = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def random_snake_spec(rng: np.random.Generator, joints: int, plane: Plane) -> SnakeSpec:
    """Random link lengths in [0.05, 0.6] m, radius in [0, 0.04] m, limits in [0.2, 3] rad.

    About a quarter of the joints are unlimited (``None``); a few have narrow ranges.
    """
    lengths = tuple(float(v) for v in rng.uniform(0.05, 0.6, joints))
    limits: list[float | None] = []
    for _ in range(joints):
        u = rng.random()
        if u < 0.25:
            limits.append(None)
        elif u < 0.3:
            limits.append(float(rng.uniform(0.02, 0.2)))  # narrow range
        else:
            limits.append(float(rng.uniform(0.2, 3.0)))
    radius = 0.0 if rng.random() < 0.1 else float(rng.uniform(0.002, 0.04))
    return SnakeSpec(joints=joints, plane=plane, link_lengths=lengths, link_radius=radius,
                     limits=tuple(limits), name=f"fuzz{joints}{plane}")


def random_start(rng: np.random.Generator, robot: RobotModel) -> FloatArray:
    """A start inside the limits: uniform over a random fraction of each range.

    Unlimited joints are drawn in ``[-pi, pi]`` scaled the same way; about 5% of the
    limited joints start exactly on one of their limits.
    """
    scale = float(rng.choice([0.1, 0.3, 0.6, 1.0]))
    lo = np.where(robot.limited, robot.lower, -math.pi)
    hi = np.where(robot.limited, robot.upper, math.pi)
    mid = 0.5 * (lo + hi)
    q = mid + scale * rng.uniform(lo - mid, hi - mid)
    on_limit = robot.limited & (rng.random(robot.nv) < 0.05)
    q = np.where(on_limit, np.where(rng.random(robot.nv) < 0.5, robot.lower, robot.upper), q)
    return np.clip(q, robot.lower, robot.upper)


def _in_plane(rng: np.random.Generator, plane: Plane) -> FloatArray:
    """A random unit vector, in the x-z plane for a planar robot."""
    v = rng.normal(size=3)
    if plane == "xz":
        v[1] = 0.0
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])


def _link_point(rng: np.random.Generator, kin: Kinematics) -> tuple[int, FloatArray]:
    link = int(rng.integers(kin.segment_start.shape[0]))
    t = float(rng.random())
    return link, kin.segment_start[link] + t * (kin.segment_end[link] - kin.segment_start[link])


def random_obstacle(rng: np.random.Generator, recipe: str, name: str, kin: Kinematics,
                    plane: Plane) -> Obstacle:
    """One obstacle of ``recipe`` placed against the body at ``kin`` (it may penetrate it).

    Args:
        rng: Generator.
        recipe: One of :data:`RANDOM_OBSTACLE_KINDS`.
        name: Obstacle name.
        kin: Kinematics at the start (segments already updated).
        plane: The robot's plane: planar worlds keep centres near ``y = 0``.
    """
    dm = float(rng.uniform(0.01, 0.1))
    di = dm + float(rng.uniform(0.02, 0.2))
    gap = float(rng.uniform(0.0, 2.0 * di))
    link, p = _link_point(rng, kin)
    u = _in_plane(rng, plane)
    radius_link = float(np.max(kin.robot.segments.radius))
    points = np.vstack([kin.segment_start, kin.segment_end])
    if recipe in ("repulsive_sphere", "zoned_sphere", "excluded_sphere"):
        r = float(rng.uniform(0.03, 0.6))
        zones: tuple[EntranceZone, ...] = ()
        excluded: frozenset[int] = frozenset()
        centre = p + u * (r + radius_link + gap)
        if recipe == "zoned_sphere":
            zone_centre = centre + r * _in_plane(rng, plane)
            zones = (EntranceZone(zone_centre, float(rng.uniform(0.05, 0.5))),)
        if recipe == "excluded_sphere":
            # Sits on its link, which (with a few neighbours) it ignores: the thesis's drum.
            centre = p + u * float(rng.uniform(0.0, 0.5 * r))
            first = max(0, link - int(rng.integers(0, 3)))
            last = min(kin.robot.segments.count - 1, link + int(rng.integers(0, 3)))
            excluded = frozenset(range(first, last + 1))
        return Obstacle(name, "repulsive_sphere", centre, dm, di, radius=r,
                        excluded_links=excluded, entrance_zones=zones)
    if recipe == "attractive_sphere":
        centre = points.mean(axis=0) + 0.2 * rng.normal(size=3) * (0 if plane == "xz" else 1)
        far = float(np.max(np.linalg.norm(points - centre, axis=1)))
        return Obstacle(name, "attractive_sphere", centre, dm, di,
                        radius=far + radius_link + gap + 1e-6)
    if recipe == "shell":
        # A keep-in/keep-out wall through a point of the body, with a hole around that point.
        r = float(rng.uniform(0.3, 2.0))
        centre = p - u * r
        zone = EntranceZone(p, float(rng.uniform(0.1, 0.4)) + radius_link)
        return Obstacle(name, "attractive_sphere", centre, dm, di, radius=r,
                        entrance_zones=(zone,))
    if recipe == "half_space":
        normal = _in_plane(rng, plane) if rng.random() < 0.8 else _in_plane(rng, "3d")
        lowest = float(np.min(points @ normal))
        offset = lowest - radius_link - gap
        return Obstacle(name, "half_space", normal * offset, dm, di, normal=normal)
    if recipe == "repulsive_capsule":
        r = float(rng.uniform(0.02, 0.3))
        half = float(rng.uniform(0.05, 0.6))
        rot = random_rotation(rng)
        return Obstacle(name, "repulsive_capsule", p + u * (r + half + radius_link + gap), dm,
                        di, radius=r, half_extents=np.array([0.0, 0.0, half]), rotation=rot)
    if recipe == "repulsive_box":
        half_extents = rng.uniform(0.03, 0.4, 3)
        rot = random_rotation(rng)
        reach = float(np.linalg.norm(half_extents))
        return Obstacle(name, "repulsive_box", p + u * (reach + radius_link + gap), dm, di,
                        half_extents=half_extents, rotation=rot)
    raise ConfigError("<python>", "recipe", f"unknown recipe {recipe!r}; valid: "
                      f"{', '.join(RANDOM_OBSTACLE_KINDS)}")


def _clearance(obstacle: Obstacle, robot: RobotModel, kin: Kinematics) -> float:
    engine = DistanceEngine((obstacle,), robot.segments.radius)
    state = ObstacleState.from_pairs(engine.compute(kin.segment_start, kin.segment_end))
    return float(state.clearance[0])


def _random_settings(rng: np.random.Generator) -> ControllerSettings:
    return ControllerSettings(
        dt=float(rng.choice([0.005, 0.01, 0.02])),
        pose_gain=float(rng.uniform(1.0, 20.0)),
        joint_limit_band=float(rng.uniform(0.02, 0.3)),
        joint_limit_gain=float(rng.uniform(0.1, 0.5)),
        joint_limit_activation="binary" if rng.random() < 0.15 else "smooth",
        max_joint_velocity=float(rng.uniform(0.3, 4.0)),
        obstacle_gain=float(rng.uniform(0.5, 6.0)),
        obstacle_damper_gain=float(rng.uniform(0.1, 1.5)),
        obstacle_safety_fraction=float(rng.uniform(0.5, 1.0)),
        obstacle_combine="sum" if rng.random() < 0.2 else "stack",
        obstacle_rows="per_link" if rng.random() < 0.3 else "per_obstacle",
        # hqp_obstacle_rows and obstacle_guard keep their defaults (per_link, on): the
        # clearance guarantee is claimed for them; per_obstacle guards the critical link only.
        posture_gain=float(rng.uniform(0.0, 1.0)) if rng.random() < 0.3 else 0.0,
    )


def _target(rng: np.random.Generator, kind: str, kin: Kinematics, robot: RobotModel,
            spec: SnakeSpec, obstacles: Sequence[Obstacle], plane: Plane) -> FloatArray:
    reach = spec.total_length
    if kind == "reachable":
        probe = Kinematics(robot)
        probe.update(random_start(rng, robot))
        return probe.tip_position.copy()
    if kind == "unreachable":
        return _in_plane(rng, plane) * reach * float(rng.uniform(1.1, 2.0))
    if kind == "behind_base":
        return np.array([-reach * float(rng.uniform(0.05, 0.6)), 0.0, 0.0])
    if kind == "inside_obstacle":
        inside = [o.center for o in obstacles
                  if o.kind in ("repulsive_sphere", "repulsive_capsule", "repulsive_box")]
        if inside:
            return np.array(inside[int(rng.integers(len(inside)))], dtype=float)
        return _in_plane(rng, plane) * 0.5 * reach
    if kind == "at_tip":
        return kin.tip_position.copy()
    if kind == "at_base":
        return np.zeros(3)
    raise ConfigError("<python>", "target", f"unknown target kind {kind!r}; valid: "
                      f"{', '.join(TARGET_KINDS)}")


def random_world(parameters: WorldParameters, cache_dir: str | Path) -> RandomWorld:
    """Draw the world of ``parameters`` (deterministic); URDFs are cached in ``cache_dir``."""
    p = parameters
    if not 1 <= p.joints <= 200 or p.obstacles < 0 or p.target not in TARGET_KINDS:
        raise ConfigError("<python>", "WorldParameters", f"need 1 <= joints <= 200, "
                          f"obstacles >= 0 and a target in {', '.join(TARGET_KINDS)}; got {p}")
    rng = np.random.default_rng(p.seed)
    spec = random_snake_spec(rng, p.joints, p.plane)
    robot = RobotModel.from_urdf(snake_urdf_path(spec, cache_dir=cache_dir))
    q0 = random_start(rng, robot)
    kin = Kinematics(robot)
    kin.update(q0)
    obstacles: list[Obstacle] = []
    recipes: list[str] = []
    for k in range(p.obstacles):
        recipe = str(rng.choice(RANDOM_OBSTACLE_KINDS))
        for _attempt in range(4):
            candidate = random_obstacle(rng, recipe, f"{recipe}_{k}", kin, p.plane)
            if _clearance(candidate, robot, kin) >= 0.0:
                obstacles.append(candidate)
                recipes.append(recipe)
                break
    settings = _random_settings(rng) if p.vary_settings else ControllerSettings()
    if p.vary_settings:
        # A stream of its own, so that the worlds drawn before this setting existed
        # (campaign seeds, hypothesis examples) stay the same.
        extra = np.random.default_rng(np.random.SeedSequence([p.seed, 1]))
        settings = dataclasses.replace(
            settings, activation_projector="weighted" if extra.random() < 0.3 else "full")
    axes = (0, 2) if p.plane == "xz" else (0, 1, 2)
    pose_task = PoseTask(axes, settings.pose_gain)
    target = _target(rng, p.target, kin, robot, spec, obstacles, p.plane)
    return RandomWorld(p, spec, robot, q0, tuple(obstacles), tuple(recipes), target, pose_task,
                       settings)


# ------------------------------------------------------------------------ checked run
def run_checked(world: RandomWorld, method: str, steps: int, *,
                max_violations: int = 5) -> CheckedRun:
    """Run ``steps`` ticks of the closed loop from ``world.q0`` and apply the rules.

    ``steps + 1`` ticks are computed, so that the state after the last step is measured.
    """
    controller = world.controller(method)
    controller.check_start(world.q0)
    robot = world.robot
    n, n_obs = robot.nv, len(world.obstacles)
    q_rec = np.zeros((steps + 1, n))
    qdot_rec = np.zeros((steps + 1, n))
    clearance = np.zeros((steps + 1, n_obs))
    pair_clearance = np.zeros((steps + 1, n_obs, robot.segments.count))
    declared = np.zeros(steps + 1, dtype=bool)
    statuses: list[list[str]] = []
    rank_deficient = 0
    dt = world.settings.dt
    q = world.q0.copy()
    for k in range(steps + 1):
        qdot, report = controller.step(q, k * dt)
        q_rec[k], qdot_rec[k], clearance[k] = q, qdot, report.clearance
        if controller.last_state is not None and n_obs:
            pair_clearance[k] = controller.last_state.pairs.clearance
        declared[k] = (report.clearance_infeasible
                       or report.level_status.get("obstacles") == "infeasible")
        statuses.append([report.level_status.get(r.name, r.status)
                         for r in report.solution.levels])
        if any(r.rows and (r.rank < r.rows or r.status == "degraded")
               for r in report.solution.levels[1:]):
            rank_deficient += 1
        if k < steps:
            q = controller.integrate(q, qdot)
    run = CheckedRun(method, q_rec, qdot_rec, clearance, declared,
                     pair_clearance=pair_clearance, level_status=np.array(statuses, dtype="<U10"),
                     rank_deficient=rank_deficient)
    _apply_rules(run, world, max_violations)
    return run


def _apply_rules(run: CheckedRun, world: RandomWorld, max_violations: int) -> None:
    robot = world.robot
    vmax = world.settings.max_joint_velocity

    def note(step: int, rule: str, detail: str) -> None:
        if len(run.violations) < max_violations:
            run.violations.append(Violation(step, rule, detail))

    finite = np.isfinite(run.q) & np.isfinite(run.qdot)
    run.nonfinite = int(np.count_nonzero(~finite)) + int(np.count_nonzero(np.isnan(run.clearance)))
    for k, j in np.argwhere(~finite)[:max_violations]:
        note(int(k), "finite", f"q[{j}]={run.q[k, j]}, qdot[{j}]={run.qdot[k, j]}")
    limited = robot.limited
    outside = limited & ((run.q < robot.lower) | (run.q > robot.upper))
    run.limit_violations = int(np.count_nonzero(outside))
    for k, j in np.argwhere(outside)[:max_violations]:
        note(int(k), "limits", f"q[{j}]={run.q[k, j]!r} outside [{robot.lower[j]!r}, "
             f"{robot.upper[j]!r}]")
    fast = np.abs(np.nan_to_num(run.qdot, nan=np.inf)) > vmax + VELOCITY_TOLERANCE
    run.velocity_violations = int(np.count_nonzero(fast))
    for k, j in np.argwhere(fast)[:max_violations]:
        note(int(k), "velocity", f"|qdot[{j}]|={abs(run.qdot[k, j])!r} > {vmax!r}")
    # Penetrations, classified (see the module docstring).
    inside = run.clearance < -PENETRATION_TOLERANCE
    influence = np.array([o.influence_distance for o in world.obstacles])
    # 0 clear, 1 declared, 2 not declared, 3 not declared and unguarded
    state = np.zeros(len(world.obstacles), dtype=np.int8)
    for k in range(1, inside.shape[0]):
        for o in np.flatnonzero(inside[k]):
            if state[o] == 0:
                if run.declared[k - 1]:
                    state[o] = 1
                else:
                    links = np.flatnonzero(run.pair_clearance[k, o] < -PENETRATION_TOLERANCE)
                    before = run.pair_clearance[k - 1, o, links]
                    state[o] = 3 if links.size and np.all(before >= influence[o]) else 2
                    run.feasible_events.append((k, int(o), bool(state[o] == 3)))
                    note(k, "clearance", f"obstacle {world.obstacles[o].name!r} "
                         f"({world.obstacle_recipes[o]}): clearance {run.clearance[k, o]:.3g} m "
                         f"after {run.clearance[k - 1, o]:.3g} m (d_i {influence[o]:.3g} m; "
                         f"links {(links + 1).tolist()} were at {before.round(4).tolist()} m), "
                         "not declared infeasible")
            if state[o] == 1:
                run.penetrations_declared += 1
            else:
                run.penetrations_feasible += 1
                run.penetrations_unguarded += int(state[o] == 3)
        state[~inside[k]] = 0
