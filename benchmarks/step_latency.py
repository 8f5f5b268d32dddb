r"""Latency of one full control tick, ours against pink's ``solve_ik`` on the same robot.

For planar snakes of N joints (total length 6 m, links of 6/N m, joint 1 unlimited, the
others within ±π/3; ``--plane 3d``: the template's spatial snakes, odd joints pitching and
even ones yawing) and O repulsive spheres scattered along the body of a curled nominal
posture, this times the whole tick of :class:`hyperik_pin.Controller`,

.. math:: \text{tick} = \texttt{step}(q, t) + \texttt{integrate}(q, \dot q),

i.e. kinematics, distances, the three levels, the solve and the Euler step, while the tip
target moves on a small circle. In the same run, pink's ``solve_ik`` on the same URDF
(tip position task, posture task, pink's default configuration and velocity limits, no
obstacles) is timed the same way: the target's evaluation (which our ``step`` makes too) +
``set_target`` + ``solve_ik`` + ``integrate_inplace``.

Each configuration runs ``--warmup`` ticks that are not timed, then ``--ticks`` timed
ticks; the figures are the median and the 99th percentile of ``time.perf_counter`` around
each tick [µs]. The ratio is ours / pink (medians). The configurations of one joint count,
pink's included, run in turn in ``--rounds`` slices of their ticks, so that a slow spell of
the shared host falls on all of them and the ratios (ours / pink, 100 obstacles / 20)
compare like with like; each slice starts with one tick that is not timed (the first
after another runner's slice runs on cold caches, :meth:`Runner.run`). Beside each of our
rows: the medians of the obstacles and of the pairs within d_i (:meth:`OurRunner.near_counts`),
and after the table the tick's growth with the obstacle count (:func:`growth`). Progress
goes to stderr.

Examples::

    .venv/bin/python benchmarks/step_latency.py --joints 13 50 --obstacles 5 20 --ticks 200
    .venv/bin/python benchmarks/step_latency.py --json --plot /tmp/step_latency.png
"""

from __future__ import annotations

import os

# One BLAS thread unless the caller says otherwise (set before numpy is imported). On these
# 2-core machines a multi-threaded OpenBLAS makes matrix products of ~100 columns 20x slower
# under load (pink's tick at 100 joints: 0.7 ms with one thread, 16 ms with two).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import dataclasses
import gc
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import hyperik_pin as hk
from hyperik_pin.tasks import PoseTask

FloatArray = np.ndarray

#: Total length of every benchmark snake [m]: link length = TOTAL_LENGTH / N.
TOTAL_LENGTH = 6.0
#: Radius of every link's capsule [m].
LINK_RADIUS = 0.01
#: Limit of joints 2..N [rad] (joint 1 is unlimited, as on the torus robot).
JOINT_LIMIT = math.pi / 3
#: Total curl of the nominal posture [rad]: every joint at CURL / N, the body a half circle.
CURL = math.pi
#: d_m and d_i of every obstacle [m].
CRITICAL_DISTANCE = 0.05
INFLUENCE_DISTANCE = 0.1
#: Sphere radii are drawn in this range [m].
RADIUS_RANGE = (0.05, 0.2)
#: Share of the obstacles placed within d_i of the body (at least one).
NEAR_FRACTION = 0.1
#: Clearance at the start [m] of the near obstacles (between d_m and d_i) and of the others.
NEAR_CLEARANCE = (0.06, 0.09)
FAR_CLEARANCE = (0.13, 0.6)
#: Control period [s], and the target circle: radius [m] and period [s].
DT = 0.01
CIRCLE_RADIUS = 0.05
CIRCLE_PERIOD = 3.0

DEFAULT_JOINTS = (5, 13, 25, 50, 100, 200)
DEFAULT_OBSTACLES = (5, 20, 100)
METHODS = ("exact", "hqp", "successive")

TargetFunction = Callable[[float], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class Timing:
    """Tick times of one configuration, and two sanity figures of the run.

    Attributes:
        median_us, p99_us: Median and 99th percentile of the tick [µs].
        ee_error_max_m: Largest tip-to-target distance over the timed ticks [m].
        clearance_min_m: Smallest clearance over the timed ticks [m] (``inf``: none, pink).
        near_obstacles, near_pairs: Medians over the timed ticks of the obstacles within
            d_i of the body and of the (obstacle, link) pairs within d_i, at each tick's
            start (``nan`` for a runner without obstacles: pink).
    """

    median_us: float
    p99_us: float
    ee_error_max_m: float
    clearance_min_m: float
    near_obstacles: float
    near_pairs: float


@dataclass(frozen=True)
class Row:
    """One output row (the ``--json`` schema, plus pink's p99 and the near counts of
    :class:`Timing`)."""

    joints: int
    obstacles: int
    method: str
    median_us: float
    p99_us: float
    pink_median_us: float
    ratio: float
    pink_p99_us: float
    near_obstacles: float
    near_pairs: float


@dataclass(frozen=True)
class BenchRobot:
    """A benchmark snake: its URDF, our model, its nominal curled posture (N,) [rad], and
    there its segments (L, 3) and tip position (3,) [m], which place its worlds
    (:meth:`world`) and its target (:meth:`target`)."""

    joints: int
    urdf: Path
    robot: hk.RobotModel
    q_nominal: FloatArray
    segment_start: FloatArray
    segment_end: FloatArray
    tip: FloatArray

    def world(self, count: int, seed: int, near_count: int | None = None) -> tuple[hk.Obstacle, ...]:
        """:func:`scatter_obstacles` beside the nominal body."""
        return scatter_obstacles(count, self.segment_start, self.segment_end, seed, near_count)

    def target(self) -> TargetFunction:
        """:func:`circle_target` through the nominal tip."""
        return circle_target(self.tip)


# ------------------------------------------------------------------------ set-up
def make_robot(joints: int, plane: str = "xz") -> BenchRobot:
    """The snake of ``joints`` joints (``plane``: the template's ``xz``, planar, or ``3d``)
    and its nominal posture (every joint at one angle: a half circle when planar)."""
    spec = hk.SnakeSpec.uniform(joints, TOTAL_LENGTH / joints, (None,) + (JOINT_LIMIT,) * (joints - 1),
                                plane=plane, link_radius=LINK_RADIUS,  # type: ignore[arg-type]
                                name=f"bench_snake{joints}" + ("" if plane == "xz" else f"_{plane}"))
    urdf = hk.snake_urdf_path(spec)
    robot = hk.RobotModel.from_urdf(urdf)
    angle = CURL / joints
    if angle >= JOINT_LIMIT - 0.1:  # keep the nominal posture off the joint-limit band
        raise ValueError(f"{joints} joints: nominal angle {angle:.3f} rad is too close to the limit")
    q_nominal = np.full(joints, angle)
    kin = hk.Kinematics(robot)
    kin.update(q_nominal)
    return BenchRobot(joints, urdf, robot, q_nominal, kin.segment_start.copy(),
                      kin.segment_end.copy(), kin.tip_position.copy())


def add_plane_argument(parser: argparse.ArgumentParser) -> None:
    """``--plane``, the snakes' joints (:func:`make_robot`)."""
    parser.add_argument("--plane", default="xz", choices=("xz", "3d"),
                        help="the snakes' joints: all pitching (xz, default) or pitch and yaw (3d)")


def pair_clearance(centers: FloatArray, radii: FloatArray, starts: FloatArray, ends: FloatArray) -> FloatArray:
    """Clearance of every (sphere, capsule link) pair (eqs. 3.5-3.6), shape (O, L) [m]."""
    v = ends - starts  # (L, 3)
    w = centers[:, None, :] - starts[None]  # (O, L, 3)
    t = np.clip(np.einsum("olk,lk->ol", w, v) / np.einsum("lk,lk->l", v, v), 0.0, 1.0)
    closest = starts[None] + t[..., None] * v[None]
    return np.linalg.norm(centers[:, None, :] - closest, axis=2) - radii[:, None] - LINK_RADIUS


def body_clearance(centers: FloatArray, radii: FloatArray, starts: FloatArray, ends: FloatArray) -> FloatArray:
    """Clearance of spheres to the whole body: :func:`pair_clearance`'s minimum over links, (O,) [m]."""
    return np.min(pair_clearance(centers, radii, starts, ends), axis=1)


def scatter_obstacles(count: int, starts: FloatArray, ends: FloatArray, seed: int,
                      near_count: int | None = None) -> tuple[hk.Obstacle, ...]:
    """``count`` spheres beside the body, in its plane: a few within d_i (``near_count``,
    default :data:`NEAR_FRACTION` of them, at least one), the rest beyond.

    Each sphere sits beside a random point of the body, on a random side, its centre along
    the in-plane normal (of a spatial body, ``--plane 3d``: the part of the x-z normal at
    right angles to the link); a draw is kept only when its clearance to the *whole* body
    falls in the wanted range (no penetration, no sphere within d_m at the start).
    """
    rng = np.random.default_rng(seed)
    lengths = np.linalg.norm(ends - starts, axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    n_near = max(1, round(NEAR_FRACTION * count)) if near_count is None else min(near_count, count)
    obstacles: list[hk.Obstacle] = []
    attempts = 0
    while len(obstacles) < count:
        attempts += 1
        if attempts > 1000 * count:
            raise RuntimeError(f"could not place {count} obstacles beside the body")
        near = len(obstacles) < n_near
        low, high = NEAR_CLEARANCE if near else FAR_CLEARANCE
        s = rng.uniform(0.05, 1.0) * cumulative[-1]
        link = min(int(np.searchsorted(cumulative, s, side="right")) - 1, len(lengths) - 1)
        tangent = (ends[link] - starts[link]) / lengths[link]
        point = starts[link] + (s - cumulative[link]) * tangent
        normal = np.array([-tangent[2], 0.0, tangent[0]])
        if tangent[1] != 0.0:  # a spatial body (--plane 3d): the part normal to the link
            normal -= (normal @ tangent) * tangent
            normal /= np.linalg.norm(normal)
        normal *= rng.choice([-1.0, 1.0])
        radius = rng.uniform(*RADIUS_RANGE)
        wanted = rng.uniform(low, high)
        center = point + (wanted + radius + LINK_RADIUS) * normal
        clearance = float(body_clearance(center[None], np.array([radius]), starts, ends)[0])
        if not low <= clearance <= high:
            continue
        obstacles.append(hk.Obstacle(f"sphere_{len(obstacles)}", "repulsive_sphere", center,
                                     CRITICAL_DISTANCE, INFLUENCE_DISTANCE, radius=radius))
    return tuple(obstacles)


def world_seed(seed: int, joints: int, count: int, near_count: int | None) -> int:
    """Seed of the obstacle placement of one robot and obstacle count.

    With a fixed ``near_count`` the seed does not depend on ``count``, so the worlds of one
    robot are nested: the smaller one is the first spheres of the larger one (the near ones
    first, then far ones drawn in the same order), and more obstacles add only far ones to
    the same world. With the default share of near ones every count has a world of its own.
    """
    return seed + 1000 * joints + (0 if near_count is not None else count)


def circle_target(start: FloatArray) -> TargetFunction:
    """Tip target on a circle in the x-z plane through ``start`` (at t = 0) [m, m/s]."""
    omega = 2.0 * math.pi / CIRCLE_PERIOD
    center = start - np.array([CIRCLE_RADIUS, 0.0, 0.0])

    def target(t: float) -> tuple[FloatArray, FloatArray]:
        c, s = math.cos(omega * t), math.sin(omega * t)
        position = center + CIRCLE_RADIUS * np.array([c, 0.0, s])
        velocity = CIRCLE_RADIUS * omega * np.array([-s, 0.0, c])
        return position, velocity

    return target


def summarize(samples: list[float], errors: list[float], clearances: list[float],
              near: list[tuple[int, int]]) -> Timing:
    ticks = np.asarray(samples) * 1e6
    counts = np.asarray(near, dtype=float).reshape(-1, 2) if near else np.full((1, 2), math.nan)
    return Timing(float(np.median(ticks)), float(np.percentile(ticks, 99)),
                  float(max(errors)), float(min(clearances)), float(np.median(counts[:, 0])),
                  float(np.median(counts[:, 1])))


# ------------------------------------------------------------------------ timing
class Runner:
    """One timed loop that can be run in slices: its state (q, tick count) carries over,
    so slices of several runners interleave on one moving target each."""

    def __init__(self) -> None:
        self.k = 0
        self.samples: list[float] = []
        self.errors: list[float] = []
        self.clearances: list[float] = []
        self.near: list[tuple[int, int]] = []

    def tick(self) -> tuple[float, float, float]:
        """One tick: (elapsed [s], tip error [m], smallest clearance [m])."""
        raise NotImplementedError

    def near_counts(self) -> tuple[int, int] | None:
        """After a tick, outside its timing: (obstacles, pairs) within d_i at its start,
        or None (no obstacles)."""
        return None

    def run(self, ticks: int, timed: bool = True) -> None:
        """``ticks`` ticks, recorded if ``timed``. A timed slice starts with one more tick,
        not recorded: the first tick after the collection here and the other runners'
        slices runs on cold caches (about 300 µs for our 13-joint tick of 30 µs, 420 for
        pink's of 70, measured), and at one in 31 ticks (the defaults: 300 in 10 slices)
        it would be the p99, which would then time the switch between runners, not a
        control loop's tick. Its tip error and clearance are recorded (the run's sanity
        figures cover every tick of its slices); the near counts (:meth:`near_counts`) are
        those of the timed ticks."""
        gc.collect()
        for i in range(ticks + timed):
            elapsed, error, clearance = self.tick()
            self.k += 1
            if timed:
                if i:
                    self.samples.append(elapsed)
                    counts = self.near_counts()
                    if counts is not None:
                        self.near.append(counts)
                self.errors.append(error)
                self.clearances.append(clearance)

    def timing(self) -> Timing:
        return summarize(self.samples, self.errors, self.clearances, self.near)


class OurRunner(Runner):
    """``Controller.step`` + ``Controller.integrate`` with default settings (``dt`` =
    :data:`DT`), ``qp_backend`` overriding the default backend of ``hqp`` when given."""

    def __init__(self, bench: BenchRobot, obstacles: tuple[hk.Obstacle, ...], method: str,
                 target: TargetFunction, qp_backend: str | None = None) -> None:
        super().__init__()
        settings = hk.ControllerSettings(dt=DT)
        if qp_backend is not None:
            settings = dataclasses.replace(settings, qp_backend=qp_backend)
        self.controller = hk.Controller(bench.robot, obstacles, target, method, settings,
                                        PoseTask(position_axes=(0, 2), gain=10.0))
        self.q = bench.q_nominal.copy()
        self.controller.check_start(self.q)  # no penetration at the start
        #: The obstacles within d_i of the body at the start of any tick so far (timed or
        #: not), shape (O,): the others never had a row in any solve (:func:`far_cost`).
        self.ever_near = np.zeros(len(obstacles), dtype=bool)

    def tick(self) -> tuple[float, float, float]:
        controller = self.controller
        begin = time.perf_counter()
        qdot, report = controller.step(self.q, self.k * DT)
        self.q = controller.integrate(self.q, qdot)
        elapsed = time.perf_counter() - begin
        self.ever_near |= report.clearance < controller.distances.influence
        return elapsed, report.ee_error, float(np.min(report.clearance, initial=math.inf))

    def near_counts(self) -> tuple[int, int] | None:
        state = self.controller.last_state
        influence = self.controller.distances.influence  # what the engine's near pairs used
        if state is None or not influence.size:
            return None
        return (int(np.count_nonzero(state.clearance < influence)),
                int(state.pairs.near_pairs()[0].size))


class PinkRunner(Runner):
    """pink's target + ``set_target`` + ``solve_ik`` + ``integrate_inplace`` on the same URDF, loaded
    by Pinocchio; joint 1's ±1e6 rad URDF limits go to pink as they are (pink's
    ConfigurationLimit keeps the joint, with bounds it never reaches)."""

    def __init__(self, bench: BenchRobot, target: TargetFunction, solver: str) -> None:
        super().__init__()
        try:
            import pink
            import pinocchio as pin
            from pink.tasks import FrameTask, PostureTask
        except ImportError as error:
            raise SystemExit(f"pink is not installed ({error}): pip install -e '.[bench]'") from error
        self.pink = pink
        model = pin.buildModelFromUrdf(str(bench.urdf))
        self.configuration = pink.Configuration(model, model.createData(), bench.q_nominal.copy())
        self.tip_task = FrameTask("tip", position_cost=1.0, orientation_cost=0.0)
        posture_task = PostureTask(cost=1e-3)
        posture_task.set_target(bench.q_nominal.copy())
        self.tasks = [self.tip_task, posture_task]
        self.goal = self.configuration.get_transform_frame_to_world("tip").copy()
        self.target = target
        self.solver = solver

    def tick(self) -> tuple[float, float, float]:
        configuration = self.configuration
        # the tip error before the tick, outside the timing (a sanity figure, not pink's work)
        position, _ = self.target(self.k * DT)
        tip_error = float(np.linalg.norm(configuration.get_transform_frame_to_world("tip").translation
                                         - position))
        begin = time.perf_counter()
        # the target is evaluated inside the tick, as our Controller.step evaluates it
        position, _ = self.target(self.k * DT)
        self.goal.translation = position
        self.tip_task.set_target(self.goal)
        velocity = self.pink.solve_ik(configuration, self.tasks, DT, solver=self.solver)
        configuration.integrate_inplace(velocity, DT)
        elapsed = time.perf_counter() - begin
        return elapsed, tip_error, math.inf


def interleave(runners: Sequence[Runner], ticks: int, warmup: int, rounds: int) -> None:
    """Warm every runner up, then run them in turn, ``rounds`` slices of ``ticks / rounds``
    timed ticks each: a slow spell of the shared host lands on all of them, not on one."""
    for runner in runners:
        runner.run(warmup, timed=False)
    for r in range(rounds):
        share = ticks // rounds + (1 if r < ticks % rounds else 0)
        for runner in runners:
            runner.run(share)


@dataclass(frozen=True)
class FarCost:
    """What the obstacles that stay beyond d_i cost one configuration (:func:`far_cost`).

    Attributes:
        joints, obstacles, method: The configuration.
        far: Its obstacles that never came within d_i of the body in the main run.
        median_us: Median tick in the whole world [µs].
        near_only_median_us: Median tick in the same world without those [µs].
        same_q: The two runs ended at the same q to the bit (the far obstacles changed no
            solve: the comparison is like for like).
    """

    joints: int
    obstacles: int
    method: str
    far: int
    median_us: float
    near_only_median_us: float
    same_q: bool

    @property
    def ratio(self) -> float:
        """``median_us / near_only_median_us``: what the far obstacles cost."""
        return self.median_us / self.near_only_median_us


def far_cost(bench: BenchRobot, obstacles: tuple[hk.Obstacle, ...], method: str,
             target: TargetFunction, ever_near: np.ndarray, ticks: int, warmup: int, rounds: int,
             qp_backend: str | None = None) -> FarCost | None:
    """The cost of the obstacles that stay beyond d_i, in a world as it is: the world of a
    run, against the same world without the obstacles that run never had within d_i
    (``ever_near``, :attr:`OurRunner.ever_near`), each from the start, run in turn as
    :func:`interleave` runs them, for as many ticks as the first run. Those obstacles give
    no row to any solve, so the two runs make the same solves on the same trajectory
    (checked: ``same_q``) and differ only by what the far obstacles cost: the distances, the
    step check's landing, the arrays that grow with them. None if no obstacle is far."""
    kept = tuple(o for o, near in zip(obstacles, ever_near, strict=True) if near)
    if len(kept) == len(obstacles):
        return None
    whole = OurRunner(bench, obstacles, method, target, qp_backend)
    near_only = OurRunner(bench, kept, method, target, qp_backend)
    interleave([whole, near_only], ticks, warmup, rounds)
    a, b = whole.timing(), near_only.timing()
    return FarCost(bench.joints, len(obstacles), method, len(obstacles) - len(kept), a.median_us,
                   b.median_us, bool(np.array_equal(whole.q, near_only.q)))


def far_cost_line(cost: FarCost) -> str:
    """One line of :func:`far_cost`'s result."""
    same = "the same q to the bit" if cost.same_q else "q differs: NOT like for like"
    return (f"{cost.joints} joints, {cost.method}, {cost.obstacles} obstacles: without the {cost.far} "
            f"that never came within d_i {cost.near_only_median_us:.0f} µs, with them "
            f"{cost.median_us:.0f} µs: {cost.ratio:.2f}x ({same})")


# ------------------------------------------------------------------------ output
def print_table(rows: Sequence[Row], ticks: int, solver: str) -> None:
    print(f"tick = step + integrate, {ticks} ticks; pink: target + solve_ik ({solver}) + integrate_inplace; [µs]; "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}; near: medians of the "
          "obstacles and of the pairs within d_i")
    header = (f"{'joints':>6} {'obst':>5} {'method':>10} {'median':>9} {'p99':>9} "
              f"{'pink med':>9} {'pink p99':>9} {'ours/pink':>9} {'near obst':>9} {'near pairs':>10}")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r.joints:>6} {r.obstacles:>5} {r.method:>10} {r.median_us:>9.0f} {r.p99_us:>9.0f} "
              f"{r.pink_median_us:>9.0f} {r.pink_p99_us:>9.0f} {r.ratio:>9.2f} "
              f"{r.near_obstacles:>9g} {r.near_pairs:>10g}")


def growth(rows: Sequence[Row]) -> list[str]:
    """One line per joint count and method run with several obstacle counts: the median
    tick's growth from the fewest obstacles to each larger count, with the near counts
    beside it (the issue's target reads this growth with most obstacles beyond d_i)."""
    lines = []
    groups: dict[tuple[int, str], list[Row]] = {}
    for r in rows:
        groups.setdefault((r.joints, r.method), []).append(r)
    for (joints, method), group in groups.items():
        group = sorted(group, key=lambda r: r.obstacles)
        base = group[0]
        for r in group[1:]:
            lines.append(f"{joints} joints, {method}: {base.obstacles} -> {r.obstacles} obstacles, tick "
                         f"{r.median_us / base.median_us:.2f}x ({base.median_us:.0f} -> {r.median_us:.0f} µs); "
                         f"near obstacles {base.near_obstacles:g} -> {r.near_obstacles:g}, "
                         f"near pairs {base.near_pairs:g} -> {r.near_pairs:g}")
    return lines


def plot(rows: Sequence[Row], obstacles: int, path: Path, ticks: int, solver: str) -> None:
    """Median tick [µs] against joints, log-log: ours per method at ``obstacles``, and pink."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as error:
        raise SystemExit(f"--plot needs matplotlib ({error}): pip install matplotlib") from error
    chosen = [r for r in rows if r.obstacles == obstacles]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method in dict.fromkeys(r.method for r in chosen):
        mine = sorted((r for r in chosen if r.method == method), key=lambda r: r.joints)
        line, = ax.plot([r.joints for r in mine], [r.median_us for r in mine], "o-",
                        label=f"hyperik_pin {method} ({obstacles} obstacles)")
        ax.plot([r.joints for r in mine], [r.p99_us for r in mine], ":", color=line.get_color(), alpha=0.6)
    pink_rows = sorted({r.joints: r for r in rows}.values(), key=lambda r: r.joints)
    line, = ax.plot([r.joints for r in pink_rows], [r.pink_median_us for r in pink_rows], "s--", color="black",
                    label=f"pink solve_ik ({solver}, no obstacles)")
    ax.plot([r.joints for r in pink_rows], [r.pink_p99_us for r in pink_rows], ":", color="black", alpha=0.6)
    ax.axhline(1000.0, color="grey", lw=0.8)
    ax.annotate("1 kHz", xy=(0.99, 1000.0), xycoords=("axes fraction", "data"), xytext=(0, 2),
                textcoords="offset points", ha="right", color="grey", fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    joints = [r.joints for r in pink_rows]
    ax.set_xticks(joints, [str(j) for j in joints])
    ax.set_xticks([], minor=True)
    ax.set_xlabel("joints")
    ax.set_ylabel("tick time [µs] (median; dotted: p99)")
    ax.set_title(f"Control tick, planar snake, {ticks} ticks of a moving target")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--joints", type=int, nargs="+", default=list(DEFAULT_JOINTS))
    parser.add_argument("--obstacles", type=int, nargs="+", default=list(DEFAULT_OBSTACLES))
    parser.add_argument("--methods", nargs="+", default=["exact", "hqp"], choices=METHODS)
    parser.add_argument("--ticks", type=int, default=300, help="timed ticks per configuration (default 300)")
    parser.add_argument("--warmup", type=int, default=30, help="untimed ticks before them (default 30)")
    parser.add_argument("--rounds", type=int, default=10,
                        help="the configurations of one joint count (pink's included) run in turn, "
                             "in this many slices of their ticks (default 10)")
    add_plane_argument(parser)
    parser.add_argument("--pink-solver", default="daqp", choices=("daqp", "proxqp"))
    parser.add_argument("--qp-backend", help="backend of our hqp (default: ControllerSettings' default)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the obstacle placement")
    parser.add_argument("--near", type=int, default=None,
                        help="obstacles placed within d_i of the body, whatever their count "
                             f"(default: {round(100 * NEAR_FRACTION)}%% of them, at least one); with a "
                             "fixed count the worlds are nested: more obstacles add only far ones "
                             "to the same world")
    parser.add_argument("--far-cost", action="store_true",
                        help="after each joint count, run each of our configurations again from "
                             "the start, in turn with the same world without the obstacles that never "
                             "came within d_i, and print what those cost (far_cost)")
    parser.add_argument("--json", action="store_true", help="print one JSON list of rows")
    parser.add_argument("--plot", type=Path, help="write a log-scale plot of tick time against joints")
    parser.add_argument("--plot-obstacles", type=int, default=20,
                        help="obstacle count of our curves in the plot (default 20)")
    args = parser.parse_args(argv)
    if args.ticks < 1 or args.warmup < 0 or not 1 <= args.rounds <= args.ticks:
        parser.error("--ticks must be >= 1, --warmup >= 0 and 1 <= --rounds <= --ticks")
    if min(args.joints) < 2:
        parser.error("--joints: every snake needs at least 2 joints")
    if args.near is not None and args.near < 0:
        parser.error("--near must be >= 0")
    if min(args.obstacles) < 1:
        parser.error("--obstacles: every count must be >= 1")
    if args.plot is not None and args.plot_obstacles not in args.obstacles:
        parser.error(f"--plot-obstacles {args.plot_obstacles} is not among --obstacles {args.obstacles}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    rows: list[Row] = []
    far_costs: list[FarCost] = []
    total = len(args.joints) * (1 + len(args.obstacles) * len(args.methods) * (1 + args.far_cost))
    done = 0
    clock = time.perf_counter()

    def progress(text: str) -> None:
        nonlocal done
        done += 1
        print(f"[{done}/{total} {time.perf_counter() - clock:6.1f} s] {text}", file=sys.stderr, flush=True)

    for joints in args.joints:
        bench = make_robot(joints, args.plane)
        target = bench.target()
        pink_runner = PinkRunner(bench, target, args.pink_solver)
        ours: dict[tuple[int, str], OurRunner] = {}
        worlds: dict[int, tuple[hk.Obstacle, ...]] = {}
        for count in args.obstacles:
            worlds[count] = obstacles = bench.world(
                count, world_seed(args.seed, joints, count, args.near), args.near)
            for method in args.methods:
                ours[count, method] = OurRunner(bench, obstacles, method, target, args.qp_backend)
        interleave([pink_runner, *ours.values()], args.ticks, args.warmup, args.rounds)
        pink_timing = pink_runner.timing()
        progress(f"N={joints:3d} pink/{args.pink_solver}: median {pink_timing.median_us:.0f} µs, "
                 f"p99 {pink_timing.p99_us:.0f} µs, tip error max {pink_timing.ee_error_max_m * 1e3:.2f} mm")
        for (count, method), runner in ours.items():
            timing = runner.timing()
            rows.append(Row(joints, count, method, timing.median_us, timing.p99_us, pink_timing.median_us,
                            timing.median_us / pink_timing.median_us, pink_timing.p99_us,
                            timing.near_obstacles, timing.near_pairs))
            progress(f"N={joints:3d} O={count:3d} {method}: median {timing.median_us:.0f} µs, "
                     f"p99 {timing.p99_us:.0f} µs, ours/pink {rows[-1].ratio:.2f}, tip error max "
                     f"{timing.ee_error_max_m * 1e3:.2f} mm, clearance min {timing.clearance_min_m * 1e3:.1f} mm, "
                     f"near obstacles {timing.near_obstacles:g}, near pairs {timing.near_pairs:g}")
        if args.far_cost:
            for (count, method), runner in ours.items():
                cost = far_cost(bench, worlds[count], method, target, runner.ever_near,
                                args.ticks, args.warmup, args.rounds, args.qp_backend)
                if cost is not None:
                    far_costs.append(cost)
                progress(far_cost_line(cost) if cost is not None
                         else f"N={joints:3d} O={count:3d} {method}: every obstacle came within d_i")
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=1))
    else:
        print_table(rows, args.ticks, args.pink_solver)
    # the growth with the obstacle count: after the table, or on stderr beside the JSON
    for line in growth(rows) + [far_cost_line(cost) for cost in far_costs]:
        print(line, file=sys.stderr if args.json else sys.stdout)
    if args.plot is not None:
        plot(rows, args.plot_obstacles, args.plot, args.ticks, args.pink_solver)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
