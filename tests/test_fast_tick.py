"""The fast tick against a straightforward reference tick (issue 5).

The controller's hot path batches the forward kinematics (``SerialChainFK``,
``PlanarSegments``), computes the reduced Jacobians of all critical points in two matrix
products, gets every sphere distance from one compiled kernel and every half-space
distance from one vectorised pass, and runs the recursive solvers' levels in one compiled
pass. Here each of those is replaced by the plain version written out below (Pinocchio's
joint placements and one joint Jacobian per critical point, a loop over every (obstacle,
link) pair with the point-segment formula, the levels in numpy with ``np.linalg.svd``),
and the joint velocities must agree to 1e-9 over short closed-loop runs on random snakes
and worlds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin._kernels import SATURATION_CAP, SATURATION_TOLERANCE
from hyperik_pin.exceptions import SolverError
from hyperik_pin.kinematics import Kinematics
from hyperik_pin.obstacles import DistanceEngine, Obstacle, PairDistances
from hyperik_pin.solvers.base import LevelReport, Solution
from hyperik_pin.solvers.linalg import ABSOLUTE_RANK_TOLERANCE, DampedInverse
from hyperik_pin.solvers.recursive import (
    ExactSolver,
    RecursiveSolver,
    SuccessiveSolver,
    level_status,
)
from hyperik_pin.stack import StackProblem
from hyperik_pin.tasks import PoseTask

PROTOTYPE_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "prototype5.yaml"


def truncated_pinv(a: np.ndarray) -> np.ndarray:
    """The truncated pseudo-inverse in numpy (the library's is compiled)."""
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros((n, m))
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    tiny = max(1e-7 * float(s[0]), ABSOLUTE_RANK_TOLERANCE)
    inv_s = np.where(s > tiny, 1.0 / np.where(s > tiny, s, 1.0), 0.0)
    return (vt.T * inv_s) @ u.T


def damped_pinv(a: np.ndarray, epsilon: float, max_damping: float) -> DampedInverse:
    """The damped pseudo-inverse in numpy (the library's is compiled)."""
    m, n = a.shape
    if m == 0 or n == 0:
        return DampedInverse(np.zeros((n, m)), 0, 0.0, 0.0, np.zeros((0, n)))
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    sigma_min = float(s[-1])
    lam2 = max_damping ** 2 * (1.0 - (sigma_min / epsilon) ** 2) if sigma_min < epsilon else 0.0
    rank = int(np.count_nonzero(s > max(1e-7 * float(s[0]), ABSOLUTE_RANK_TOLERANCE)))
    inv_s = np.zeros_like(s)
    inv_s[:rank] = s[:rank] / (s[:rank] ** 2 + lam2)
    return DampedInverse((vt.T * inv_s) @ u.T, rank, sigma_min, float(np.sqrt(lam2)), vt[:rank])


class ReferenceKinematics(Kinematics):
    """Pinocchio's own placements and one joint Jacobian per point: no batching."""

    def __init__(self, robot: hk.RobotModel) -> None:
        super().__init__(robot)
        self._chain = self._planar = None  # the oMi path of Kinematics.update

    def segments_at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import pinocchio as pin

        data = self.robot.model.createData()
        pin.forwardKinematics(self.robot.model, data, q)
        segs = self.robot.segments
        starts, ends = np.zeros((segs.count, 3)), np.zeros((segs.count, 3))
        for row, joint in enumerate(segs.joint_ids):
            placement = data.oMi[int(joint)]
            starts[row] = placement.rotation @ segs.start_local[row] + placement.translation
            ends[row] = placement.rotation @ segs.end_local[row] + placement.translation
        return starts, ends

    def reduced_jacobians(self, points: np.ndarray, links: np.ndarray,
                          directions: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        model, data = self.robot.model, self.data
        out = np.zeros((points.shape[0], model.nv))
        for row, (point, link, direction) in enumerate(zip(points, links, directions,
                                                           strict=True)):
            joint = int(self.robot.segments.joint_ids[link])
            jac = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            origin = data.oMi[joint].translation
            linear = jac[:3] - np.cross(point - origin, jac[3:].T).T  # v_p = v_o + w x (p - o)
            out[row] = direction @ linear
        return out


class ReferenceDistances(DistanceEngine):
    """Every (obstacle, link) pair in a loop, spheres and half-spaces by formula."""

    def compute(self, starts: np.ndarray, ends: np.ndarray) -> PairDistances:
        n_obs, n_links = len(self.obstacles), starts.shape[0]
        clearance = np.full((n_obs, n_links), np.inf)
        link_pts, obs_pts = np.zeros((n_obs, n_links, 3)), np.zeros((n_obs, n_links, 3))
        normals = np.zeros((n_obs, n_links, 3))
        for k, obs in enumerate(self.obstacles):
            for link in range(n_links):
                if self.excluded[k, link]:
                    continue
                a, b, r = starts[link], ends[link], self.link_radius[link]
                if obs.kind == "repulsive_sphere":
                    v = b - a
                    t = min(max(float((obs.center - a) @ v / (v @ v)), 0.0), 1.0)
                    closest = a + t * v
                    n = (closest - obs.center) / np.linalg.norm(closest - obs.center)
                    clearance[k, link] = np.linalg.norm(closest - obs.center) - obs.radius - r
                    link_pts[k, link] = closest - r * n
                    obs_pts[k, link] = obs.center + obs.radius * n
                else:  # half_space
                    ha = float((a - obs.center) @ obs.normal)
                    hb = float((b - obs.center) @ obs.normal)
                    low, h = (b, hb) if hb < ha else (a, ha)
                    n = obs.normal
                    clearance[k, link] = h - r
                    link_pts[k, link] = low - r * n
                    obs_pts[k, link] = low - h * n
                normals[k, link] = n
        influence = np.array([o.influence_distance for o in self.obstacles])[:, None]
        return PairDistances.from_dense(clearance, link_pts, obs_pts, normals, clearance < influence)


class ReferenceLevels(RecursiveSolver):
    """The recursive solvers in plain numpy, level by level, and their report (the code
    the compiled ``_kernels.solve_recursive`` replaced)."""

    def solve(self, problem: StackProblem) -> Solution:
        levels = problem.levels
        weighted = [(lv.equalities.activation[:, None] * lv.equalities.matrix,
                     lv.equalities.activation * lv.equalities.target) for lv in levels]
        active = [np.zeros(lv.inequalities.rows, dtype=bool) for lv in levels]
        values = [np.zeros(lv.inequalities.rows) for lv in levels]
        passes = 0
        for _ in range(self.max_inequality_passes):
            qdot, diags, used = self._solve_stack(problem, weighted, active, values)
            passes += used
            added = False
            for k, level in enumerate(levels):
                ineq = level.inequalities
                if ineq.rows == 0:
                    continue
                rate = ineq.matrix @ qdot
                below, above = ineq.lower - rate, rate - ineq.upper
                new = np.where(active[k], -np.inf, np.maximum(below, above)) > self.inequality_tolerance
                if new.any():
                    active[k] |= new
                    values[k] = np.where(new, np.where(below > above, ineq.lower, ineq.upper),
                                         values[k])
                    added = True
                    break
            if not added:
                break
        qdot = np.minimum(np.maximum(qdot, problem.lower), problem.upper)
        saturated = (qdot >= problem.upper - 1e-9) | (qdot <= problem.lower + 1e-9)
        finite = int(np.isfinite(problem.lower).sum() + np.isfinite(problem.upper).sum())
        reports = [LevelReport("joint_limits", finite, int(saturated.sum()),
                               problem.nv - int(saturated.sum()), 0.0, 0.0, 0.0, "ok", passes)]
        for k, (level, (rank, smin, damp), (a, b)) in enumerate(
                zip(levels, diags, weighted, strict=True)):
            eq, ineq = level.equalities, level.inequalities
            residual = float(np.linalg.norm(a @ qdot - b)) if eq.rows else 0.0
            status = level_status(residual, float(np.linalg.norm(b)), eq.rows + ineq.rows)
            if ineq.rows:
                rate = ineq.matrix @ qdot
                slack = float(np.linalg.norm(np.maximum(0.0, np.maximum(ineq.lower - rate,
                                                                         rate - ineq.upper))))
                if slack > self.infeasible_tolerance:
                    status = "infeasible"
                elif slack > self.inequality_tolerance and status == "ok":
                    status = "degraded"
                residual = max(residual, slack)
            acted = int(np.count_nonzero(eq.activation > 0)) + int(np.count_nonzero(active[k]))
            reports.append(LevelReport(level.name, eq.rows + ineq.rows, acted, rank, smin, damp,
                                       residual, status, passes))
        return Solution(qdot, tuple(reports), saturated)

    def _solve_stack(self, problem: StackProblem, weighted: list, active: list,
                     values: list) -> tuple[np.ndarray, list, int]:
        n = problem.nv
        lower, upper = problem.lower, problem.upper
        qdot = np.minimum(np.maximum(np.zeros(n), lower), upper)
        proj = np.diag((qdot == 0.0).astype(float))
        passes = 0
        diags = []
        for k, level in enumerate(problem.levels):
            a, b = weighted[k]
            weights = level.equalities.activation
            if active[k].any():
                a = np.vstack([a, level.inequalities.matrix[active[k]]])
                b = np.concatenate([b, values[k][active[k]]])
                weights = np.concatenate([weights, np.ones(int(np.count_nonzero(active[k])))])
            if a.shape[0] == 0:
                diags.append((0, 0.0, 0.0))
                continue
            qdot, proj, diag, used = self._level(a, b, qdot, proj, lower, upper, weights)
            passes += used
            diags.append(diag)
        return qdot, diags, passes

    def _step(self, a, b, qdot, proj, weights):  # type: ignore[no-untyped-def]
        n = qdot.shape[0]
        share = weights ** 2 / (weights ** 2 + self.epsilon ** 2)
        partial = self.weighted and bool(np.any((weights > 0.0) & (share < 1.0 - 1e-3)))
        if self.variant == "exact":
            ap = a @ proj
            inv = damped_pinv(ap, self.epsilon, self.max_damping)
            removed = (self._weighted_projector(a, weights, share, proj) if partial
                       else inv.row_projector @ proj)
            return inv.matrix @ (b - a @ qdot), proj - removed, (
                inv.rank, inv.sigma_min, inv.damping)
        inv = damped_pinv(a, self.epsilon, self.max_damping)
        if partial:
            new_proj = proj @ (np.eye(n) - self._weighted_projector(a, weights, share, np.eye(n)))
        else:
            new_proj = proj @ (np.eye(n) - inv.row_projector)
        return proj @ (inv.matrix @ b), new_proj, (inv.rank, inv.sigma_min, inv.damping)

    @staticmethod
    def _weighted_projector(a, weights, share, proj):  # type: ignore[no-untyped-def]
        on = np.flatnonzero(weights > 0.0)
        rows = (a[on] / weights[on, None]) @ proj
        removed = np.zeros((proj.shape[1], proj.shape[1]))
        basis: list[np.ndarray] = []
        for i in np.argsort(-share[on], kind="stable"):
            u = rows[i].copy()
            for e in basis:
                u -= (e @ u) * e
            norm = float(np.linalg.norm(u))
            if norm <= max(1e-7 * float(np.linalg.norm(rows[i])), ABSOLUTE_RANK_TOLERANCE):
                continue
            u /= norm
            basis.append(u)
            removed += share[on][i] * np.outer(u, u)
        return removed @ proj

    def _level(self, a, b, qdot, proj, lower, upper, weights):  # type: ignore[no-untyped-def]
        sat_rows: list[int] = []
        sat_values: list[float] = []
        used = 0
        while True:
            used += 1
            p, start = proj, qdot
            if sat_rows:
                sp = np.eye(qdot.shape[0])[sat_rows] @ p
                sat_inv = truncated_pinv(sp)
                start = qdot + sat_inv @ (np.array(sat_values) - qdot[sat_rows])
                p = p - sat_inv @ sp
            delta, new_proj, diag = self._step(a, b, start, p, weights)
            candidate = start + delta
            over = np.maximum(candidate - upper, lower - candidate)
            over[sat_rows] = -np.inf
            worst = int(np.argmax(over))
            size = max(1.0, float(np.max(np.abs(candidate), initial=0.0)))
            tolerance = min(SATURATION_TOLERANCE * size, SATURATION_CAP)
            if over[worst] <= tolerance or used > self.max_saturation_passes:
                break
            sat_rows.append(worst)
            sat_values.append(float(upper[worst] if candidate[worst] > upper[worst]
                                    else lower[worst]))
        step = candidate - qdot
        scale = 1.0
        for i in range(qdot.shape[0]):
            if candidate[i] > upper[i] + 1e-9 and step[i] > 1e-9:
                scale = min(scale, max(upper[i] - qdot[i], 0.0) / step[i])
            if candidate[i] < lower[i] - 1e-9 and step[i] < -1e-9:
                scale = min(scale, min(lower[i] - qdot[i], 0.0) / step[i])
        return qdot + scale * step, new_proj, diag, used


class ReferenceExact(ReferenceLevels, ExactSolver):
    pass


class ReferenceSuccessive(ReferenceLevels, SuccessiveSolver):
    pass


REFERENCE_SOLVERS = {"exact": ReferenceExact, "successive": ReferenceSuccessive}


def _world(rng: np.random.Generator, robot: hk.RobotModel, q: np.ndarray, count: int,
           planar: bool, floor: bool = True) -> tuple[Obstacle, ...]:
    """Spheres 0-0.3 m off random points of the body (many within d_i), and a plane
    (``floor``)."""
    kin = Kinematics(robot)
    kin.update(q)
    obstacles: list[Obstacle] = []
    while len(obstacles) < count:
        link = int(rng.integers(robot.segments.count))
        point = kin.segment_start[link] + rng.random() * (kin.segment_end[link]
                                                           - kin.segment_start[link])
        radius = float(rng.uniform(0.05, 0.3))
        direction = rng.normal(size=3)
        if planar:  # stay in the x-z plane
            direction[1] = 0.0
        direction /= np.linalg.norm(direction)
        gap = float(rng.uniform(0.02, 0.3))
        candidate = Obstacle(f"s{len(obstacles)}", "repulsive_sphere",
                             point + direction * (radius + 0.02 + gap), 0.05, 0.15, radius=radius)
        engine = DistanceEngine((candidate,), robot.segments.radius)
        if np.min(engine.compute(kin.segment_start, kin.segment_end).clearance) > 0.0:
            obstacles.append(candidate)
    if not floor:
        return tuple(obstacles)
    lowest = float(np.min(kin.segment_start[:, 2])) - 0.12
    obstacles.append(Obstacle("floor", "half_space", np.array([0.0, 0.0, lowest]), 0.05, 0.15,
                              normal=np.array([0.0, 0.0, 1.0])))
    return tuple(obstacles)


@pytest.mark.parametrize("method", ["exact", "successive", "hqp"])
@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("seed", range(4))
def test_fast_tick_equals_the_reference_tick(make_random_snake, random_q, method: str,
                                             plane: str, seed: int) -> None:
    rng = np.random.default_rng(90_000 + seed + 10 * (plane == "3d"))
    robot = make_random_snake(rng, plane)
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, int(rng.integers(1, 8)), plane == "xz")
    kin = Kinematics(robot)
    kin.update(q0)
    goal = kin.tip_position + rng.normal(scale=0.3, size=3)
    target = lambda t: (goal, np.zeros(3))  # noqa: E731
    settings = hk.ControllerSettings(obstacle_rows="per_link")
    fast = hk.Controller(robot, obstacles, target, method, settings)
    slow = hk.Controller(robot, obstacles, target, method, settings)
    slow.kinematics = ReferenceKinematics(robot)
    slow.distances = ReferenceDistances(obstacles, robot.segments.radius)
    if method in REFERENCE_SOLVERS:
        slow.solver = REFERENCE_SOLVERS[method]()
        slow.solver.__dict__.update(fast.solver.__dict__)  # epsilon, damping, projector
    # hqp: the QP is solved to 1e-10, so inputs equal to rounding agree to about that.
    tolerance = 1e-7 if method == "hqp" else 1e-9
    q = q0.copy()
    near = 0
    for k in range(6):
        qdot_fast, _ = fast.step(q, k * settings.dt)
        qdot_slow, _ = slow.step(q, k * settings.dt)
        near += int(np.count_nonzero(fast.last_state.pairs.near))
        scale = max(1.0, float(np.linalg.norm(qdot_slow)))
        np.testing.assert_allclose(qdot_fast, qdot_slow, rtol=0, atol=tolerance * scale)
        q = fast.integrate(q, qdot_fast)
    assert near > 0, "no obstacle row was exercised"


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("projector", ["full", "weighted"])
@pytest.mark.parametrize("seed", range(12))
def test_compiled_levels_equal_the_numpy_levels(method: str, projector: str, seed: int) -> None:
    """Random stacks with tight bounds (many saturated joints), partly active rows,
    rank-deficient and empty levels and inequality rows: the compiled pass gives the
    numpy pass's qdot and per-level reports, to 1e-9."""
    from hyperik_pin import Level, get_solver
    from hyperik_pin.stack import EqualityRows, InequalityRows

    rng = np.random.default_rng(70_000 + seed)
    n = int(rng.integers(3, 25))
    levels = []
    for k in range(int(rng.integers(1, 4))):
        m = int(rng.integers(0, 5))
        rows = rng.normal(size=(m, n))
        if m >= 2 and k == 0:
            rows[1] = 3.0 * rows[0]  # rank-deficient
        activation = np.where(rng.random(m) < 0.3, rng.uniform(0.0, 0.05, m), 1.0)
        equalities = EqualityRows(rows, 5.0 * rng.normal(size=m), activation)
        p = int(rng.integers(0, 4)) if k == 0 else 0
        matrix = rng.normal(size=(p, n))
        inequalities = InequalityRows(matrix, np.full(p, 0.2), np.full(p, np.inf))
        levels.append(Level(f"level{k}", equalities, inequalities))
    # last, a fully active task far beyond the bounds: joints saturate
    levels.append(Level.from_equalities("tip", rng.normal(size=(2, n)), 10.0 * rng.normal(size=2)))
    bound = rng.uniform(0.05, 1.0, n)
    lower, upper = -bound, bound
    lower[0] = 0.1 * bound[0]  # zero outside the bounds: a joint fixed at the start
    problem = StackProblem(lower, upper, tuple(levels), tuple(f"j{i}" for i in range(n)),
                           np.zeros(n))
    fast = get_solver(method, activation_projector=projector)
    slow = REFERENCE_SOLVERS[method](activation_projector=projector)
    got, want = fast.solve(problem), slow.solve(problem)
    np.testing.assert_allclose(got.qdot, want.qdot, rtol=0, atol=1e-9)
    solved = sum(1 for level in levels if level.equalities.rows or level.inequalities.rows)
    assert got.levels[0].iterations > solved  # joints were saturated and levels solved again
    np.testing.assert_array_equal(got.saturated, want.saturated)
    for a, b in zip(got.levels, want.levels, strict=True):
        assert (a.name, a.rows, a.active, a.rank, a.status) == (
            b.name, b.rows, b.active, b.rank, b.status)
        # the pass count may differ by one where a joint ends within rounding of its bound
        # (the SVDs differ in the last bits: Jacobi rotations or another LAPACK build)
        assert abs(a.iterations - b.iterations) <= 1
        assert a.residual == pytest.approx(b.residual, abs=1e-9)
        # σ_min to 1e-12 of its size: after some 50 saturation passes, the rotations' and
        # LAPACK's rounding part by 1e-12 on a σ_min of 2.6 (seed 1, weighted exact)
        assert a.sigma_min == pytest.approx(b.sigma_min, rel=1e-12, abs=1e-12)
        assert a.damping == pytest.approx(b.damping, abs=1e-12)


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("projector", ["full", "weighted"])
@pytest.mark.parametrize("seed", range(4))
def test_many_joints_saturated_below_a_level_equal_the_numpy_levels(method: str, projector: str,
                                                                    seed: int) -> None:
    """A 50-joint stack as the latency benchmark's at 100 spheres: a top level of a dozen
    rows, then a tip task far beyond tight bounds that saturates 25-50 joints in the top
    level's null space, to the end of its rank (the dense saturation, one basis row a
    pass): the compiled pass gives the numpy pass's qdot (the truncated inverse of all
    the saturated rows every pass) and reports, to 1e-9."""
    from hyperik_pin import Level, get_solver

    rng = np.random.default_rng(71_000 + seed)
    n = 50
    top = rng.normal(size=(12, n)) * rng.uniform(0.1, 1.0, (12, 1))
    activation = np.where(rng.random(12) < 0.3, rng.uniform(0.0, 0.05, 12), 1.0)
    levels = (Level.from_equalities("escape", top, 0.2 * rng.normal(size=12), activation),
              Level.from_equalities("tip", rng.normal(size=(2, n)), 100.0 * rng.normal(size=2)))
    bound = rng.uniform(0.05, 0.5, n)
    problem = StackProblem(-bound, bound, levels, tuple(f"j{i}" for i in range(n)),
                           np.zeros(n))
    got = get_solver(method, activation_projector=projector).solve(problem)
    want = REFERENCE_SOLVERS[method](activation_projector=projector).solve(problem)
    assert got.levels[0].iterations >= 20  # a score of joints saturated or more
    np.testing.assert_allclose(got.qdot, want.qdot, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.saturated, want.saturated)
    for a, b in zip(got.levels, want.levels, strict=True):
        assert (a.rank, a.status, a.iterations) == (b.rank, b.status, b.iterations)
        assert a.residual == pytest.approx(b.residual, abs=1e-9)


@pytest.mark.parametrize("case", ["two directions left", "lapack rows"])
def test_a_level_in_a_factored_projector_equals_the_numpy_levels(case: str) -> None:
    """``exact`` passes the last level the projector of the level above it factored
    (diagonal less V_rᵀᵀ V_r, never formed: ``_level``). Stacks where that matters: a top
    level that leaves two directions (a third saturated joint of the tip then lies in the
    span of the first two, and the level takes the dense projector for the truncated
    inverse), and one of 50 rows on 56 joints (LAPACK's SVD above 48 rows); both with a
    joint fixed by its bounds, so the diagonal has a zero. The compiled solve gives the
    numpy levels' qdot (the dense projector every pass) and reports, to 1e-9."""
    from hyperik_pin import Level, get_solver

    past_rank = 0
    for seed in range(30 if case == "two directions left" else 4):
        rng = np.random.default_rng(73_000 + seed)
        n = int(rng.integers(6, 11)) if case == "two directions left" else 56
        m = n - 3 if case == "two directions left" else 50  # n - 1 free joints
        top = rng.normal(size=(m, n))
        levels = (Level.from_equalities("escape", top, 0.2 * rng.normal(size=m)),
                  Level.from_equalities("tip", rng.normal(size=(2, n)),
                                        100.0 * rng.normal(size=2)))
        bound = rng.uniform(0.05, 0.5, n)
        lower, upper = -bound, bound.copy()
        lower[1] = 0.1 * bound[1]  # joint 1 held at its lower bound: the diagonal's zero
        problem = StackProblem(lower, upper, levels, tuple(f"j{i}" for i in range(n)),
                               np.zeros(n))
        got = get_solver("exact").solve(problem)
        want = REFERENCE_SOLVERS["exact"]().solve(problem)
        np.testing.assert_allclose(got.qdot, want.qdot, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got.saturated, want.saturated)
        for a, b in zip(got.levels, want.levels, strict=True):
            assert (a.rank, a.status) == (b.rank, b.status)
            assert abs(a.iterations - b.iterations) <= 1
            assert a.residual == pytest.approx(b.residual, abs=1e-9)
        past_rank += got.levels[0].iterations >= 5  # the tip saturated three joints or more
    assert case != "two directions left" or past_rank >= 5


def test_a_factored_projector_comes_back_as_one_projector() -> None:
    """``_level`` returns the projector it was solved in, (diagonal, factors) or dense:
    after the truncated inverse's passes formed the dense one, it comes back with no
    factors (the pair would read as the dense one less the factors' part once more)."""
    from hyperik_pin._kernels import _less_basis, _level

    fell_back = 0
    for seed in range(60):
        rng = np.random.default_rng(74_000 + seed)
        n = int(rng.integers(6, 11))
        m = n - 3  # three directions left: the tip's fourth saturated joint falls back
        top = rng.normal(size=(m, n))
        upper = rng.uniform(0.05, 0.5, n)
        first = _level(top, 0.2 * rng.normal(size=m), np.zeros(n), np.eye(n),
                       np.zeros((0, n)), -upper, upper, np.ones(m), True, False, 0.02, 0.02,
                       64, True, True, True)
        assert first[2].shape[0] > 0  # passed factored
        want = _less_basis(first[1], first[2], True)
        last = _level(rng.normal(size=(2, n)), 100.0 * rng.normal(size=2), first[0],
                      first[1], first[2], -upper, upper, np.ones(2), True, False, 0.02, 0.02,
                      64, False, False, False)
        dense = last[2].shape[0] == 0
        fell_back += dense
        got = last[1] if dense else _less_basis(last[1], last[2], True)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert fell_back >= 10


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_saturated_rows_dependent_on_earlier_ones_equal_the_numpy_level(method: str) -> None:
    """A level solved in a dense projector of rank 2 (a level above took all but two
    directions): from the third saturated joint on, its row of the projector lies in the
    span of the earlier ones, the orthonormal basis cannot take it, and the level falls
    back to the truncated inverse of all of them. Random such levels give the numpy
    level's qdot, projector and pass count."""
    from hyperik_pin._kernels import _level

    reference = REFERENCE_SOLVERS[method]()
    dependent = 0
    for seed in range(40):
        rng = np.random.default_rng(72_000 + seed)
        n = int(rng.integers(4, 9))
        basis = np.linalg.qr(rng.normal(size=(n, 2)))[0]
        proj = basis @ basis.T
        a = rng.normal(size=(3, n))
        b = 20.0 * rng.normal(size=3)
        bound = rng.uniform(0.05, 1.0, n)
        qdot = rng.uniform(-0.5, 0.5, n) * bound
        weights = np.ones(3)
        got = _level(a, b, qdot, proj, np.zeros((0, n)), -bound, bound, weights,
                     method == "exact", False, reference.epsilon, reference.max_damping, 64,
                     True, False, False)
        want_qdot, want_proj, _, used = reference._level(a, b, qdot, proj, -bound, bound,
                                                         weights)
        dependent += used > 3  # a third joint saturated
        assert got[6] == used
        np.testing.assert_allclose(got[0], want_qdot, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got[1], want_proj, rtol=0, atol=1e-9)
    assert dependent >= 5


def _reference_bounds(task, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """JointLimitTask.bounds in plain numpy, the code the compiled loop replaced."""
    from hyperik_pin.tasks.activation import binary_activation, cosine_activation

    def cap(limit: np.ndarray, toward: float) -> np.ndarray:
        out = (limit - q) / dt
        for _ in range(4):
            past = (q + out * dt > limit) if toward < 0 else (q + out * dt < limit)
            out = np.where(past, np.nextafter(out, toward), out)
        return out

    limited = np.isfinite(task.lower)
    lo_pos, hi_pos = np.where(limited, task.lower, 0.0), np.where(limited, task.upper, 0.0)
    band = np.where(limited, np.minimum(task.band, 0.5 * (hi_pos - lo_pos)), 1.0)
    act = cosine_activation if task.activation == "smooth" else binary_activation
    h_up = act(hi_pos - q, 0.0, band) * limited
    h_lo = act(q - lo_pos, 0.0, band) * limited
    upper = (1.0 - h_up) * task.max_velocity
    lower = (h_lo - 1.0) * task.max_velocity
    upper = np.where(limited, np.minimum(upper, cap(hi_pos, -np.inf)), upper)
    lower = np.where(limited, np.maximum(lower, cap(lo_pos, np.inf)), lower)
    crossed = lower > upper
    meet = np.clip(-task.gain * (q - 0.5 * (lo_pos + hi_pos)), (lo_pos - q) / dt, (hi_pos - q) / dt)
    meet = np.clip(meet, -task.max_velocity, task.max_velocity)  # a q past a limit
    lower, upper = np.where(crossed, meet, lower), np.where(crossed, meet, upper)
    if task.locked is not None:
        lower, upper = np.where(task.locked, 0.0, lower), np.where(task.locked, 0.0, upper)
    return lower, upper, np.maximum(h_up, h_lo)


@pytest.mark.parametrize("activation", ["smooth", "binary"])
@pytest.mark.parametrize("seed", range(6))
def test_compiled_joint_bounds_equal_the_numpy_bounds(activation: str, seed: int) -> None:
    """Joints inside, in the band, on and past a limit, unlimited, with ranges narrower
    than one step, locked: the compiled bounds equal the plain numpy ones."""
    from hyperik_pin.tasks import JointLimitTask

    rng = np.random.default_rng(80_000 + seed)
    n = 40
    half = rng.uniform(0.001, 1.5, n)
    centre = rng.uniform(-1.0, 1.0, n)
    lower, upper = centre - half, centre + half
    lower[:5], upper[:5] = -np.inf, np.inf
    q = centre + half * rng.uniform(-1.2, 1.2, n)
    q[5], q[6] = upper[5], lower[6]  # exactly on a limit
    q[:5] = rng.uniform(-10, 10, 5)
    locked = rng.random(n) < 0.1
    task = JointLimitTask(lower, upper, band=float(rng.uniform(0.0, 0.3)), gain=0.3,
                          max_velocity=float(rng.uniform(0.5, 3.0)), activation=activation,
                          locked=locked)
    dt = float(rng.choice([1e-3, 1e-2, 0.05]))
    got = task.bounds(q, dt)
    want = _reference_bounds(task, q, dt)
    for a, b in zip((got.lower, got.upper, got.activation), want, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    # every bound within the velocity bound, also for a q past a limit
    vmax = task.max_velocity
    assert np.all(np.abs(got.lower) <= vmax) and np.all(np.abs(got.upper) <= vmax)
    limited = np.isfinite(lower) & ~locked
    inside = limited & (q >= lower) & (q <= upper)  # no step passes a limit
    assert np.all(q[inside] + got.upper[inside] * dt <= upper[inside] + 1e-12)
    assert np.all(q[inside] + got.lower[inside] * dt >= lower[inside] - 1e-12)
    below, above = limited & (q < lower), limited & (q > upper)  # back toward the range
    assert below.any() and above.any()
    # in one step if the velocity bound allows it, else at the velocity bound
    assert np.all(got.lower[below] >= np.minimum((lower[below] - q[below]) / dt, vmax) - 1e-12)
    assert np.all(got.upper[above] <= np.maximum((upper[above] - q[above]) / dt, -vmax) + 1e-12)
    assert np.all(q[below] + got.upper[below] * dt <= upper[below])
    assert np.all(q[above] + got.lower[above] * dt >= lower[above])


def test_raised_cosine_skips_the_cosine_with_the_same_bits() -> None:
    """The activations' 0.5 (1 + cos(pi s)) of the compiled bounds and rows: 1 at s = 0
    (and -0), 0 at s = 1, the formula's own bits everywhere between, NaN for NaN."""
    import math

    from hyperik_pin._kernels import _raised_cosine

    values = np.concatenate([[0.0, -0.0, 1.0, 5e-324, 1e-300, 0.5, np.nextafter(1.0, 0.0)],
                             np.random.default_rng(7).random(1000)])
    for s in values:
        assert _raised_cosine.py_func(s) == 0.5 * (1.0 + math.cos(math.pi * s))
        assert _raised_cosine(s) == 0.5 * (1.0 + math.cos(math.pi * s))
    assert _raised_cosine(0.0) == 1.0 and _raised_cosine(1.0) == 0.0
    assert math.isnan(_raised_cosine(math.nan))


def _controller_at_random_state(make_random_snake, random_q, rng: np.random.Generator):
    """An ``exact`` controller of a random 8-joint planar snake among six spheres and a
    floor, its kinematics and distances at a random q: (controller, kinematics, state)."""
    from hyperik_pin.obstacles import ObstacleState

    robot = make_random_snake(rng, "xz", joints=8)
    q = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q, 6, True)
    controller = hk.Controller(robot, obstacles, lambda t: (np.zeros(3), np.zeros(3)), "exact")
    kin = controller.kinematics
    kin.update(q)
    state = ObstacleState.from_pairs(controller.distances.compute(kin.segment_start,
                                                                  kin.segment_end))
    return controller, kin, state


def test_guard_rows_reuse_jacobians_only_of_the_same_pairs(make_random_snake, random_q) -> None:
    """The controller hands its near pairs' J_d to the guard rows: they are reused when the
    pairs are the guard's own, and recomputed (not misassigned) when they are not."""
    from hyperik_pin.tasks.obstacle_avoidance import NearPairs

    rng = np.random.default_rng(91_000)
    controller, kin, state = _controller_at_random_state(make_random_snake, random_q, rng)
    task = controller.obstacle_guard_task
    plain = task.inequality_rows(kin, state)
    assert plain.rows >= 2
    near = controller._near_pairs(state)
    assert near is not None
    reused = task.inequality_rows(kin, state, near)
    assert reused.matrix is near.jacobians
    marked = NearPairs(near.obstacles, near.links[::-1].copy(), near.clearance,
                       np.full_like(near.jacobians, np.nan))  # same size, other pairs
    assert not np.array_equal(marked.links, near.links)
    for rows in (reused, task.inequality_rows(kin, state, marked)):
        np.testing.assert_allclose(rows.matrix, plain.matrix, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(rows.lower, plain.lower)


def test_escape_rows_take_known_jacobians_only_of_their_own_pairs(make_random_snake,
                                                                  random_q) -> None:
    """The per-obstacle escape rows take the J_d of their critical pairs from the near
    pairs the controller hands over, found by pair (not by position), and compute them
    for pairs that are not there."""
    from hyperik_pin.tasks.obstacle_avoidance import NearPairs

    rng = np.random.default_rng(92_000)
    controller, kin, state = _controller_at_random_state(make_random_snake, random_q, rng)
    robot = controller.robot
    task = controller.obstacle_task
    plain = task.equality_rows(kin, state)
    near = controller._near_pairs(state)
    assert near is not None and plain.rows >= 2 and near.obstacles.size > plain.rows
    order = rng.permutation(near.obstacles.size)  # the same pairs in another order
    shuffled = NearPairs(near.obstacles[order], near.links[order], near.clearance[order],
                         near.jacobians[order])
    crit = state.critical_link
    other = np.array([(k, (crit[k] + 1) % robot.segments.count) for k in near.obstacles])
    foreign = NearPairs(other[:, 0], other[:, 1], near.clearance,  # none of the rows' pairs
                        np.full_like(near.jacobians, np.nan))
    for known in (near, shuffled, foreign):
        rows = task.equality_rows(kin, state, known)
        np.testing.assert_array_equal(rows.matrix, plain.matrix)
        np.testing.assert_array_equal(rows.target, plain.target)
        np.testing.assert_array_equal(rows.activation, plain.activation)


@pytest.mark.parametrize("seed", range(4))
def test_step_check_floor_test_equals_the_numpy_table(seed: int) -> None:
    """The compiled step-check test (any pair landing below min(clearance now, d_m / 2))
    against the table the numpy version formed, with NaN, inf and exact ties."""
    from hyperik_pin._kernels import any_below_floor

    rng = np.random.default_rng(40 + seed)
    for _ in range(200):
        shape = (int(rng.integers(1, 6)), int(rng.integers(1, 8)))
        now = np.round(rng.uniform(-0.05, 0.2, shape), 2)
        guard = np.round(rng.uniform(0.0, 0.05, shape[0]), 2)
        landed = now + np.round(rng.normal(0.0, 0.02, shape), 2) * (rng.uniform(size=shape) < 0.3)
        for table in (now, landed):
            table[rng.uniform(size=shape) < 0.05] = np.nan
            table[rng.uniform(size=shape) < 0.05] = np.inf
        want = bool(np.any(landed < np.minimum(now, guard[:, None]) - 1e-12))
        assert any_below_floor(landed, now, guard) == want


def test_small_checks_equal_numpy() -> None:
    """The tick's compiled checks against the numpy expressions they replace, with NaN,
    inf, -0.0 and empty vectors."""
    from hyperik_pin._kernels import all_finite, axes_distance, euler_step, same_values

    rng = np.random.default_rng(42)
    specials = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0])
    for _ in range(500):
        n = int(rng.integers(0, 6))
        x = rng.normal(size=n)
        y = x.copy()
        for v in (x, y):
            if n and rng.random() < 0.5:
                v[rng.integers(n)] = rng.choice(specials)
        assert all_finite(x) == bool(np.isfinite(x).all())
        lower, upper = np.minimum(x, y) - rng.random(n), np.maximum(x, y) + rng.random(n)
        lower[rng.random(n) < 0.3], upper[rng.random(n) < 0.3] = -np.inf, np.inf
        qdot = rng.normal(scale=50.0, size=n)
        for v in (x, qdot):
            if n and rng.random() < 0.3:
                v[rng.integers(n)] = rng.choice(specials)
        if n and rng.random() < 0.3:  # a joint past a limit: not moved onto it
            k = int(rng.integers(n))
            lower[k], upper[k] = (x[k] + 0.5, x[k] + 1.0) if rng.random() < 0.5 else \
                (x[k] - 1.0, x[k] - 0.5)
        with np.errstate(invalid="ignore"):  # inf - inf: NaN, as the kernel gives it
            want = np.minimum(np.maximum(x + qdot * 0.01, np.minimum(lower, x)),
                              np.maximum(upper, x))
        np.testing.assert_array_equal(euler_step(x, qdot, 0.01, lower, upper), want)
        assert same_values(x, y) == bool((x == y).all())
        a, b = rng.normal(size=3), rng.normal(size=3)
        axes = np.flatnonzero(rng.random(3) < 0.6).astype(np.int64)
        assert axes_distance(a, b, axes) == pytest.approx(
            float(np.linalg.norm(a[axes] - b[axes])), rel=1e-15, abs=0.0)


def test_a_target_of_the_wrong_shape_is_named(make_random_snake, random_q) -> None:
    """A target function that returns vectors of another shape gets a TargetError that
    says which shapes it must return."""
    rng = np.random.default_rng(43)
    robot = make_random_snake(rng, "xz", joints=5)
    q = random_q(rng, robot, margin=0.05)
    for method in ("exact", "hqp"):
        controller = hk.Controller(robot, (), lambda t: (np.zeros(2), np.zeros(3)), method)
        with pytest.raises(hk.TargetError, match=r"shape \(3,\), got shapes \(2,\), \(3,\)"):
            controller.step(q, 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_closing_in_equals_the_numpy_check(seed: int) -> None:
    """The compiled first-order check (a near pair below d_m closing in, or a step through
    the surface) against the numpy formula it replaced, with rates at the -1e-9 threshold
    and landings exactly on the surface."""
    from hyperik_pin._kernels import closing_in

    rng = np.random.default_rng(41 + seed)
    seen = set()
    for _ in range(300):
        m, n, n_obs = int(rng.integers(0, 6)), int(rng.integers(1, 9)), int(rng.integers(1, 4))
        obstacles = rng.integers(0, n_obs, m)
        critical = np.round(rng.uniform(0.0, 0.1, n_obs), 2)
        clearance = np.round(rng.uniform(-0.02, 0.15, m), 2)
        jacobians = np.round(rng.normal(size=(m, n)), 1)
        qdot = np.round(rng.normal(size=n), 1)
        dt = float(rng.choice([0.01, 0.1, 1.0]))
        rate = jacobians @ qdot
        if m and rng.random() < 0.3:  # a rate on the threshold, or a landing on the surface
            rate_row = rng.integers(m)
            qdot = np.zeros(n)
            jacobians[rate_row] = 0.0
            jacobians[rate_row, 0], qdot[0] = 1.0, float(rng.choice([-1e-9, -2e-9, 0.0]))
            rate = jacobians @ qdot
        want = bool(np.any(((clearance < critical[obstacles]) & (rate < -1e-9))
                           | (clearance + rate * dt < 0.0)))
        assert closing_in(clearance, jacobians, obstacles, critical, qdot, dt) == want
        seen.add(want)
    assert seen == {True, False}


COMPILED_CASES = [
    ("exact", {}),
    ("successive", {}),
    ("exact", {"activation_projector": "weighted"}),
    ("exact", {"obstacle_guard": False}),
    ("exact", {"joint_limit_activation": "binary", "obstacle_safety_fraction": 0.5}),
    ("exact", {"step_check": False, "pose_gain": 3.0}),
    ("hqp", {}),
    ("hqp", {"qp_backend": "daqp", "obstacle_damper_gain": 1.0}),
]


def _tip_at(robot: hk.RobotModel, q: np.ndarray) -> np.ndarray:
    """The tip position [m] at ``q`` (a copy), where a test's moving target starts."""
    kin = Kinematics(robot)
    kin.update(q)
    return kin.tip_position.copy()


def controller_spheres_only(robot: hk.RobotModel, obstacles: tuple[Obstacle, ...]) -> bool:
    """Does the distance engine take its one-call sphere path (``DistanceEngine.state``)?"""
    return DistanceEngine(obstacles, robot.segments.radius)._all_spheres


@pytest.mark.parametrize(("method", "options"), COMPILED_CASES)
@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("floor", [True, False])
def test_compiled_rows_tick_equals_the_build_problem_tick(make_random_snake, random_q,
                                                          method: str, options: dict,
                                                          seed: int, floor: bool) -> None:
    """Controller.step with its rows from the one compiled call (compiled_rows; for
    ``exact`` and ``successive`` the solve too) against the same controller taking
    build_problem's tasks and levels, over closed-loop runs on random snakes and worlds
    (spheres near the body, with and without a floor, a locked joint): the same qdot and
    the same report, level by level."""
    rng = np.random.default_rng(95_000 + seed)
    robot = make_random_snake(rng, "xz" if seed % 2 == 0 else "3d")
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, 5, seed % 2 == 0, floor)
    assert controller_spheres_only(robot, obstacles) is not floor
    start = _tip_at(robot, q0)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return start + np.array([0.1 * np.sin(t), 0.0, -0.1 * t]), np.array([0.1, 0.0, -0.1])

    settings = hk.ControllerSettings(**options)
    axes = (0, 2) if seed % 2 == 0 else (0, 1, 2)
    runs = []
    for compiled in (True, False):
        controller = hk.Controller(robot, obstacles, target, method, settings,
                                   PoseTask(position_axes=axes, gain=settings.pose_gain))
        controller.lock_joint(1)
        controller.use_compiled_rows = compiled
        assert controller.compiled_rows is compiled
        q, reports = q0.copy(), []
        for k in range(40):
            qdot, report = controller.step(q, 0.01 * k)
            reports.append((qdot, report))
            q = controller.integrate(q, qdot)
        runs.append(reports)
    near = 0
    for (qa, ra), (qb, rb) in zip(*runs, strict=True):
        np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(ra.clearance, rb.clearance)
        np.testing.assert_allclose(ra.obstacle_activation, rb.obstacle_activation, atol=1e-15)
        np.testing.assert_array_equal(ra.joint_activation, rb.joint_activation)
        assert ra.level_status == rb.level_status and ra.step_scale == rb.step_scale
        assert ra.clearance_infeasible == rb.clearance_infeasible
        for la, lb in zip(ra.solution.levels, rb.solution.levels, strict=True):
            assert (la.name, la.rows, la.active, la.rank, la.status, la.iterations) == \
                (lb.name, lb.rows, lb.active, lb.rank, lb.status, lb.iterations)
            assert la.residual == pytest.approx(lb.residual, abs=1e-12)
            assert la.sigma_min == pytest.approx(lb.sigma_min, abs=1e-12)
        near += int(np.count_nonzero(ra.clearance < 0.15))
    assert near > 0  # obstacles were within d_i: their rows were formed


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_a_non_finite_solve_holds_still_on_both_paths(make_random_snake, random_q,
                                                      caplog: pytest.LogCaptureFixture,
                                                      method: str) -> None:
    """A finite target so far away that the tip row's target overflows (K (x_d - x) =
    inf): the compiled tick and build_problem's hand out zero qdot, every level
    ``failed``, with a warning, and the step check lands the zero step (the next tick
    starts from the landing)."""
    rng = np.random.default_rng(96_500)
    robot = make_random_snake(rng, "xz", joints=8)
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, 4, True, False)
    far = np.array([1e308, 0.0, 1e308])
    for compiled in (True, False):
        controller = hk.Controller(robot, obstacles, lambda t: (far, np.zeros(3)), method)
        controller.use_compiled_rows = compiled
        assert controller.compiled_rows is compiled
        caplog.clear()
        with np.errstate(over="ignore", invalid="ignore"):  # build_problem's rows overflow
            qdot, report = controller.step(q0, 0.0)
        assert np.array_equal(qdot, np.zeros(robot.nv))
        assert set(report.level_status.values()) == {"failed"}
        assert report.step_scale == 1.0 and not report.clearance_infeasible
        assert "non-finite qdot; holding still" in caplog.text
        assert controller._landed is not None  # the zero step's landing, for the next tick
        np.testing.assert_array_equal(controller._landed[0], q0)
    # a start inside a sphere: holding still there keeps the obstacle level infeasible
    # (the first-order check of the zero step, not the solve's check of its NaN qdot)
    kin = Kinematics(robot)
    kin.update(q0)
    inside = Obstacle("inside", "repulsive_sphere", kin.segment_end[3], 0.05, 0.1, radius=0.05)
    for compiled in (True, False):
        controller = hk.Controller(robot, (inside,), lambda t: (far, np.zeros(3)), method)
        controller.use_compiled_rows = compiled
        controller.check_start(q0, allow_penetration=True)
        with np.errstate(over="ignore", invalid="ignore"):
            qdot, report = controller.step(q0, 0.0)
        assert np.array_equal(qdot, np.zeros(robot.nv)) and report.clearance[0] < 0
        assert report.clearance_infeasible and report.level_status["obstacles"] == "infeasible"


@pytest.mark.parametrize("seed", range(5))
def test_hqp_compiled_cascade_tick_equals_the_python_cascade(make_random_snake, random_q,
                                                             monkeypatch: pytest.MonkeyPatch,
                                                             seed: int) -> None:
    """Closed-loop hqp runs with the cascade in one compiled call against the same runs
    with the Python cascade (HierarchicalQPSolver(compiled=False)), planar and 3D, with and
    without a floor, and crowded (more damper rows than the active set takes, so that
    ticks are handed over): the same qdot and the same level statuses every tick."""
    from hyperik_pin.solvers.hqp import HierarchicalQPSolver

    rng = np.random.default_rng(98_000 + seed)
    crowded = seed == 4
    robot = make_random_snake(rng, "xz" if seed % 2 == 0 else "3d", 20 if crowded else None)
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, 30 if crowded else 6, seed % 2 == 0, seed < 2)
    handed = []
    plain_levels = HierarchicalQPSolver.solve_levels
    monkeypatch.setattr(HierarchicalQPSolver, "solve_levels", lambda self, problem: (
        handed.append(self.compiled), plain_levels(self, problem))[1])
    start = _tip_at(robot, q0)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return start + np.array([0.2 * np.sin(t), 0.0, -0.2 * t]), np.array([0.2, 0.0, -0.2])

    runs = []
    for compiled in (True, False):
        controller = hk.Controller(robot, obstacles, target, "hqp")
        controller.solver.compiled = compiled
        q, reports = q0.copy(), []
        for k in range(60):
            qdot, report = controller.step(q, 0.01 * k)
            reports.append((qdot, report.level_status, report.clearance_infeasible))
            q = controller.integrate(q, qdot)
        runs.append(reports)
    for (qa, sa, ia), (qb, sb, ib) in zip(*runs, strict=True):
        np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-9)
        assert sa == sb and ia == ib
    assert handed.count(False) == 60  # the reference: the Python cascade every tick
    if crowded:
        assert handed.count(True) > 0  # the compiled run handed ticks over
    else:
        assert handed.count(True) < 30  # and compiled most of them


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_compiled_tick_follows_a_replaced_obstacle_task(make_random_snake, random_q,
                                                        method: str) -> None:
    """An obstacle task replaced after construction (a smaller influence distance than the
    obstacles'): the compiled tick takes its near pairs from the task as it is now, the
    same qdot as build_problem's tick."""
    rng = np.random.default_rng(99_000)
    robot = make_random_snake(rng, "xz", joints=10)
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, 6, True, False)
    start = _tip_at(robot, q0)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return start + np.array([0.2 * t, 0.0, -0.2 * t]), np.array([0.2, 0.0, -0.2])

    runs = []
    for compiled in (True, False):
        controller = hk.Controller(robot, obstacles, target, method)
        task = controller.obstacle_task
        smaller = dataclasses.replace(task, influence_distance=0.5 * (task.influence_distance
                                                                      + task.critical_distance))
        controller.obstacle_task = smaller
        controller.obstacle_guard_task = dataclasses.replace(
            controller.obstacle_guard_task, influence_distance=smaller.influence_distance)
        controller.use_compiled_rows = compiled
        assert controller.compiled_rows is compiled
        q, qdots = q0.copy(), []
        for k in range(30):
            qdot, _ = controller.step(q, 0.01 * k)
            qdots.append(qdot)
            q = controller.integrate(q, qdot)
        runs.append(qdots)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_a_solver_subclass_is_called(make_random_snake, random_q) -> None:
    """A subclass of the library's solvers may solve differently: the controller calls its
    solve instead of the compiled call."""
    from hyperik_pin.solvers.hqp import HierarchicalQPSolver
    from hyperik_pin.solvers.recursive import ExactSolver

    rng = np.random.default_rng(99_100)
    robot = make_random_snake(rng, "xz", joints=6)
    q = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q, 2, True)
    calls: list[str] = []
    for method, base in (("exact", ExactSolver), ("hqp", HierarchicalQPSolver)):

        class Counting(base):  # type: ignore[valid-type, misc]
            def solve(self, problem):  # type: ignore[no-untyped-def]
                calls.append(self.name)
                return super().solve(problem)

        controller = hk.Controller(robot, obstacles, lambda t: (np.zeros(3), np.zeros(3)),
                                   method)
        controller.step(q, 0.0)  # a compiled tick first: its fixed inputs are kept
        assert calls.count(method) == 0, method
        controller.solver = Counting()
        assert not controller.compiled_rows
        controller.step(q, 0.0)
        assert calls.count(method) == 1, method


@pytest.mark.parametrize("spheres", [0, 2])
def test_a_solvers_qdot_of_the_wrong_length_is_refused(make_random_snake, random_q,
                                                       spheres: int) -> None:
    """A solver (here a subclass) whose qdot is not one velocity per joint: SolverError
    naming the method and the shape, with obstacles (and the step check) or without."""
    from hyperik_pin.solvers.recursive import ExactSolver

    class Short(ExactSolver):
        def solve(self, problem):  # type: ignore[no-untyped-def]
            solution = super().solve(problem)
            return Solution(solution.qdot[:-1], solution.levels, solution.saturated)

    rng = np.random.default_rng(99_120)
    robot = make_random_snake(rng, "xz", joints=6)
    q = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q, spheres, True) if spheres else ()
    controller = hk.Controller(robot, obstacles, lambda t: (np.zeros(3), np.zeros(3)), "exact")
    controller.solver = Short()
    with pytest.raises(SolverError, match=r"exact: qdot must be 6 velocities, got shape \(5,\)"):
        controller.step(q, 0.0)


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_switching_the_compiled_rows_off_after_a_tick(make_random_snake, random_q,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      method: str) -> None:
    """``use_compiled_rows`` set to False after compiled ticks: the next tick takes
    build_problem (the kept fixed inputs are formed again), and True again the compiled
    call."""
    rng = np.random.default_rng(99_150)
    robot = make_random_snake(rng, "xz", joints=6)
    q = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q, 2, True)
    built: list[float] = []
    plain = hk.Controller.build_problem
    monkeypatch.setattr(hk.Controller, "build_problem",
                        lambda self, q, t: (built.append(t), plain(self, q, t))[1])
    controller = hk.Controller(robot, obstacles, lambda t: (np.zeros(3), np.zeros(3)), method)
    for k, compiled in enumerate((True, True, False, False, True)):
        controller.use_compiled_rows = compiled
        controller.step(q, 0.01 * k)
        assert (0.01 * k in built) is not compiled, (k, compiled)


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_step_check_off_lands_nothing(make_random_snake, random_q, method: str) -> None:
    """With ``step_check`` off the compiled tick takes no landing (no scaled step, nothing
    left for the next tick) and gives build_problem's qdot, over a closed loop that closes
    in on the spheres (a step the check would scale: the same world with it on does)."""
    rng = np.random.default_rng(99_170)
    robot = make_random_snake(rng, "xz", joints=8)
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, 5, True, False)
    start = _tip_at(robot, q0)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:  # fast, to be scaled
        return start + np.array([3.0 * t, 0.0, -3.0 * t]), np.array([3.0, 0.0, -3.0])

    scaled = {}
    for check in (True, False):
        settings = hk.ControllerSettings(step_check=check, dt=0.05, max_joint_velocity=6.0)
        runs = []
        for compiled in (True, False):
            controller = hk.Controller(robot, obstacles, target, method, settings)
            controller.use_compiled_rows = compiled
            q, qdots, scales = q0.copy(), [], []
            for k in range(30):
                qdot, report = controller.step(q, 0.05 * k)
                if not check:
                    assert controller._landed is None and report.step_scale == 1.0
                qdots.append(qdot)
                scales.append(report.step_scale)
                q = controller.integrate(q, qdot)
            runs.append(qdots)
            scaled[check] = min(scales)
        for a, b in zip(*runs, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert scaled[True] < 1.0 and scaled[False] == 1.0


def test_compiled_rows_only_for_the_default_tasks(make_random_snake, random_q) -> None:
    """Settings the compiled rows do not form take build_problem."""
    rng = np.random.default_rng(96_000)
    robot = make_random_snake(rng, "xz", joints=6)
    obstacles = _world(rng, robot, random_q(rng, robot, margin=0.05), 2, True)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(3), np.zeros(3)

    for method in ("exact", "successive", "hqp"):
        assert hk.Controller(robot, obstacles, target, method).compiled_rows
    for method, options, pose in [
            ("hqp", {"hqp_obstacle_rows": "per_obstacle"}, None), ("pinv", {}, None),
            ("exact", {"obstacle_combine": "sum"}, None),
            ("exact", {"obstacle_rows": "per_link"}, None),
            ("exact", {"hqp_obstacle_rows": "per_obstacle"}, None),
            ("exact", {"joint_centering": "above_pose"}, None),
            ("exact", {"posture_gain": 1.0}, None),
            ("exact", {}, PoseTask(orientation="heading"))]:
        controller = hk.Controller(robot, obstacles, target, method,
                                   hk.ControllerSettings(**options), pose)
        assert not controller.compiled_rows, (method, options, pose)


@pytest.mark.parametrize("seed", range(4))
def test_symmetric_eigen_diagonalises_gram_matrices(seed: int) -> None:
    """The turned SVD's eigen-solver (tridiagonal reduction, then implicit QL) on the
    Gram matrices it is given: graded, rank-deficient, with zero rows, and rows of the
    identity among others (saturated joints), 1 to 36 rows. Its rows are orthonormal
    eigenvectors and its values LAPACK's, to rounding; a NaN entry is reported as not
    converged (the SVD then falls back to LAPACK)."""
    from hyperik_pin._kernels import _gram, symmetric_eigen

    rng = np.random.default_rng(98_000 + seed)
    for trial in range(150):
        m = int(rng.integers(1, 37))
        a = rng.normal(size=(m, 50)) * np.logspace(0, -rng.uniform(0, 8), m)[:, None]
        kind = trial % 4
        if kind == 1:
            a = rng.normal(size=(m, max(1, m // 2))) @ rng.normal(size=(max(1, m // 2), 50))
        elif kind == 2:
            a[rng.random(m) < 0.3] = 0.0
        elif kind == 3:
            a[: m // 2] = np.eye(50)[rng.choice(50, m // 2, replace=False)]
        g = _gram(a)
        np.testing.assert_allclose(g, a @ a.T, rtol=0, atol=1e-14 * max(np.abs(g).max(), 1.0))
        values, vectors, converged = symmetric_eigen(g)
        assert converged, (trial, m)
        size = np.abs(g).max()
        np.testing.assert_allclose(vectors @ vectors.T, np.eye(m), rtol=0, atol=1e-14 * m)
        np.testing.assert_allclose(vectors @ g @ vectors.T, np.diag(values), rtol=0,
                                   atol=1e-15 * m * size)
        np.testing.assert_allclose(np.sort(values), np.linalg.eigvalsh(g), rtol=0,
                                   atol=1e-15 * m * size)
    bad = np.eye(4)
    bad[1, 2] = bad[2, 1] = np.nan
    assert not symmetric_eigen(bad)[2]


@pytest.mark.parametrize("scale", [1e-150, 1e-90, 1e90, 1e150])
def test_turned_svd_at_extreme_scales(scale: float) -> None:
    """Rows of 1e-150 to 1e150: the turned rotations still settle on LAPACK's singular
    values (their Gram matrix is formed from the rows scaled by a power of two: without
    it, rows of 1e-90 underflow in the eigen-solver, which then reports convergence on
    eigenvalues 12 % off, and rows of 1e90 overflow)."""
    from hyperik_pin._kernels import _jacobi_svd

    rng = np.random.default_rng(99_000)
    for _ in range(20):
        m = int(rng.integers(9, 29))
        a = rng.normal(size=(m, 50)) * np.logspace(0, -4, m)[:, None] * scale
        u, s, vt, settled = _jacobi_svd(a, True)
        assert settled
        s_ref = np.linalg.svd(a, compute_uv=False)
        np.testing.assert_allclose(s / scale, s_ref / scale, rtol=0, atol=1e-13 * s_ref[0] / scale)
        np.testing.assert_allclose(u.T @ u, np.eye(m), atol=1e-13)
        np.testing.assert_allclose(((u * s) @ vt) / scale, a / scale, rtol=0,
                                   atol=1e-13 * s_ref[0] / scale)


@pytest.mark.parametrize("which", ["thin_svd", "turned"])
@pytest.mark.parametrize("seed", range(4))
def test_small_svd_equals_lapack(seed: int, which: str) -> None:
    """The Jacobi SVDs of the small levels against LAPACK's: ``thin_svd`` (plain rows up
    to JACOBI_ROWS, turned rows up to TURNED_ROWS, then LAPACK), and the rotations of
    rows turned by their Gram matrix's eigenvectors first at every size (never handed to
    LAPACK: they must settle), which ``thin_svd`` returns from JACOBI_ROWS to TURNED_ROWS
    rows. Singular values, and the factors as a reconstruction with orthonormal U and V
    rows, on full-rank, rank-deficient (dependent and zero rows) and badly scaled
    matrices."""
    from hyperik_pin._kernels import JACOBI_ROWS, TURNED_ROWS, _jacobi_svd, thin_svd

    rng = np.random.default_rng(97_000 + seed)
    for _ in range(100):
        m = int(rng.integers(1, TURNED_ROWS + 9))
        n = int(rng.integers(m, 60))
        a = rng.normal(size=(m, n)) * np.logspace(0, -rng.uniform(0, 8), m)[:, None]
        kind = rng.integers(3)
        if kind == 1 and m > 2:
            a[1] = 0.5 * a[0] - 2.0 * a[2]  # dependent
        elif kind == 2:
            a[-1] = 0.0  # a zero row
        if which == "turned":
            u, s, vt, settled = _jacobi_svd(a, True)
            assert settled, (m, n)
            if JACOBI_ROWS < m <= TURNED_ROWS:  # what thin_svd returns
                for mine, theirs in zip(thin_svd(a), (u, s, vt), strict=True):
                    np.testing.assert_array_equal(mine, theirs)
        else:
            u, s, vt = thin_svd(a)
        s_ref = np.linalg.svd(a, compute_uv=False)
        np.testing.assert_allclose(s, s_ref, rtol=0, atol=1e-13 * s_ref[0])
        assert np.all(np.diff(s) <= 0.0)
        np.testing.assert_allclose((u * s) @ vt, a, rtol=0, atol=1e-13 * s_ref[0])
        np.testing.assert_allclose(u.T @ u, np.eye(m), atol=1e-13)
        rank = int(np.count_nonzero(s > 1e-10 * s[0]))
        np.testing.assert_allclose(vt[:rank] @ vt[:rank].T, np.eye(rank), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_small_damped_solve_in_place_is_damped_solve_to_the_bit(seed: int) -> None:
    """``exact``'s levels of a few rows solve in the level's own arrays
    (``_small_damped_solve_into``): the same x, rank, σ_min, λ and V_rᵀ as ``damped_solve``,
    to the bit, on rows up to JACOBI_ROWS (graded, dependent, zero, near the damping zone and
    the rank tolerance), whatever the work arrays held before; rows of 1e±250 (which the
    rotations scale), non-finite rows and more rows than columns (where thin_svd calls
    LAPACK, whose thin SVD has min(m, n) values) are not solved there: the caller takes
    ``damped_solve``."""
    from hyperik_pin._kernels import JACOBI_ROWS, _small_damped_solve_into, damped_solve

    rng = np.random.default_rng(98_000 + seed)
    epsilon, max_damping = 0.05, 0.1
    for trial in range(200):
        m = int(rng.integers(1, JACOBI_ROWS + 1))
        n = int(rng.integers(m, 60))
        a = rng.normal(size=(m, n)) * np.logspace(0, -rng.uniform(0, 9), m)[:, None]
        kind = trial % 4
        if kind == 1 and m > 1:
            a[-1] = -2.0 * a[0]  # dependent
        elif kind == 2:
            a[-1] = 0.0
        elif kind == 3:
            a *= rng.choice([1e-2, 0.03, 0.05])  # σ_min near or inside the damping zone
        rhs = rng.normal(size=m)
        want = damped_solve(a, rhs, epsilon, max_damping)
        b, ut, norms, x = (rng.normal(size=(m, n)), rng.normal(size=(m, m)), rng.normal(size=m),
                           rng.normal(size=n))
        vt = rng.normal(size=(m if trial % 2 else 0, n))  # V_rᵀ wanted, or not
        rank, sigma_min, damping, solved = _small_damped_solve_into(a, rhs, epsilon, max_damping,
                                                                    b, ut, norms, x, vt)
        assert solved
        np.testing.assert_array_equal(x, want[0])
        assert (rank, sigma_min, damping) == want[1:4]
        if vt.shape[0]:
            np.testing.assert_array_equal(vt[:rank], want[4])
    a = rng.normal(size=(2, 10))
    for bad in (1e250 * a, np.where(np.arange(10) == 3, np.nan, a), a[:1] * np.nan,
                np.array([[1.0], [2.0]]), np.eye(3)[:, :2]):  # more rows than columns
        m, n = bad.shape
        assert not _small_damped_solve_into(bad, np.ones(m), epsilon, max_damping,
                                            np.empty((m, n)), np.empty((m, m)), np.empty(m),
                                            np.empty(n), np.empty((m, n)))[3]


def test_measured_state_codes() -> None:
    """``Controller._measure``'s one call: a non-finite q anywhere, the landed posture
    (equal values, not the same array), another posture, no landing to compare with."""
    from hyperik_pin._kernels import Q_FINITE, Q_LANDED, Q_NOT_FINITE, both_finite, measured_state

    q = np.linspace(-1.0, 1.0, 7)
    for bad in (np.nan, np.inf, -np.inf):
        for i in (0, 3, 6):
            broken = q.copy()
            broken[i] = bad
            assert measured_state(broken, q) == Q_NOT_FINITE
            assert not both_finite(q, broken) and not both_finite(broken, q)
    assert measured_state(q, q.copy()) == Q_LANDED
    moved = q.copy()
    moved[6] = np.nextafter(moved[6], 2.0)
    assert measured_state(moved, q) == Q_FINITE
    assert measured_state(q, np.zeros(0)) == Q_FINITE
    assert measured_state(q, q[:3].copy()) == Q_FINITE  # another length is another posture
    assert both_finite(q, moved)


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_settings_assigned_between_ticks_act_as_a_fresh_controllers(method: str) -> None:
    """New settings assigned mid-run (a lower velocity bound, gains, the band): the ticks
    that follow are those of a controller built with them from the same q (before, the
    tasks and the solver kept the old values: |qdot| reached 2 rad/s under a 0.3 bound)."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    running = scenario.controller(method)
    q = scenario.q0.copy()
    times = scenario.times()
    for t in times[:1000]:
        qdot, _ = running.step(q, float(t))
        q = running.integrate(q, qdot)
    new = dataclasses.replace(running.settings, max_joint_velocity=0.3, pose_gain=3.0,
                              joint_limit_band=0.2, obstacle_gain=2.0)
    running.settings = new
    fresh = scenario.controller(method, max_joint_velocity=0.3, pose_gain=3.0,
                                joint_limit_band=0.2, obstacle_gain=2.0)
    assert running.joint_task.max_velocity == 0.3 and running.joint_task.band == 0.2
    assert running.obstacle_task.gain == 2.0 and running.pose_task == fresh.pose_task
    assert running.pose_task.gain == 3.0 and running.pose_task.position_axes == (0, 2)
    qa, qb, fastest = q.copy(), q.copy(), 0.0
    for t in times[1000:1200]:
        qdot_a, report_a = running.step(qa, float(t))
        qdot_b, report_b = fresh.step(qb, float(t))
        np.testing.assert_allclose(qdot_a, qdot_b, rtol=0, atol=1e-12)
        assert report_a.level_status == report_b.level_status
        fastest = max(fastest, float(np.max(np.abs(qdot_a))))
        qa, qb = running.integrate(qa, qdot_a), fresh.integrate(qb, qdot_b)
    assert 0.25 < fastest <= 0.3


def test_settings_keep_the_tasks_and_locks_you_gave() -> None:
    """A pose task given to the constructor or assigned, and a locked joint, survive new
    settings; the tasks made from the settings do not."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    mine = PoseTask(position_axes=(0, 2), gain=7.0)
    controller = hk.Controller(scenario.robot, scenario.obstacles, scenario.target, "exact",
                               scenario.settings, mine)
    controller.lock_joint(2)
    solver = controller.solver
    controller.settings = dataclasses.replace(scenario.settings, pose_gain=1.0,
                                              max_joint_velocity=0.5, damping_epsilon=0.05)
    assert controller.pose_task is mine
    assert controller.joint_task.max_velocity == 0.5 and controller.joint_task.locked[2]
    assert controller.solver is not solver and controller.solver.epsilon == 0.05
    assigned = PoseTask(position_axes=(0, 2), gain=9.0)
    controller.pose_task = assigned
    controller.settings = scenario.settings
    assert controller.pose_task is assigned and controller.joint_task.locked[2]
    with pytest.raises(hk.ConfigError, match="expected ControllerSettings"):
        controller.settings = {"dt": 0.01}  # type: ignore[assignment]


def test_settings_that_fail_to_apply_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """New settings whose solver cannot be made (a backend not installed) leave the old
    settings, tasks and solver in place; the same settings again rebuild nothing. On a
    machine with every known backend installed, one of qpsolvers' is hidden from it."""
    import qpsolvers

    from hyperik_pin.exceptions import BackendNotInstalledError
    from hyperik_pin.solvers.qp_backends import PROXSUITE, available_backends, known_backends

    missing = [name for name in known_backends() if name not in available_backends()]
    if not missing:
        hidden = next(name for name in known_backends() if name != PROXSUITE)
        monkeypatch.setattr(qpsolvers, "available_solvers",
                            [name for name in qpsolvers.available_solvers if name != hidden])
        missing = [hidden]
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    controller = scenario.controller("hqp")
    before = (controller.settings, controller.joint_task, controller.solver,
              controller.pose_task)
    with pytest.raises(BackendNotInstalledError):
        controller.settings = dataclasses.replace(controller.settings, max_joint_velocity=0.3,
                                                  qp_backend=missing[0])
    after = (controller.settings, controller.joint_task, controller.solver,
             controller.pose_task)
    assert all(a is b for a, b in zip(before, after, strict=True))
    controller.settings = controller.settings
    assert controller.solver is before[2]  # its warm starts kept


@pytest.mark.parametrize("early", ["other", "same"])
def test_a_subclass_may_set_settings_before_init(early: str) -> None:
    """As with a plain attribute: stored, then the constructor's settings apply, also
    when they are the very object set early (nothing derived yet: no shortcut)."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    first = (scenario.settings if early == "same"
             else dataclasses.replace(scenario.settings, max_joint_velocity=0.1))

    class Early(hk.Controller):
        def __init__(self, *args: object, **kwargs: object) -> None:
            self.settings = first
            super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    controller = Early(scenario.robot, scenario.obstacles, scenario.target, "exact",
                       scenario.settings)
    assert controller.settings is scenario.settings
    assert controller.joint_task.max_velocity == scenario.settings.max_joint_velocity
    qdot, report = controller.step(scenario.q0, 0.0)
    assert np.all(np.isfinite(qdot)) and report.level_status["joint_limits"] == "ok"


#: The modules whose compiled functions the tick calls from Python (the spies' list).
TICK_MODULES = ("hyperik_pin.controller", "hyperik_pin.kinematics", "hyperik_pin.obstacles",
                "hyperik_pin.solvers.hqp", "hyperik_pin.solvers.linalg",
                "hyperik_pin.solvers.recursive", "hyperik_pin.tasks.joint_limits")


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_each_compiled_call_sees_one_signature_whatever_the_near_pairs(
        make_random_snake, random_q, monkeypatch: pytest.MonkeyPatch, method: str,
        plane: str) -> None:
    """Every compiled function the tick calls from Python (controller, distances,
    kinematics, solvers, tasks) gets the same argument types on every tick, for a planar
    snake and a spatial one (their kinematics are two kernels): in a world
    with no near pair and in worlds with many, with a plane (near pairs from the table's
    mask) and spheres only (the engine's list). numpy's ``nonzero`` of a 2-D mask returns
    strided views for two or more pairs and contiguous arrays for fewer; numba types the
    two apart, so a run would compile (or load from the cache) its tick again, mid-run,
    when a second near pair first appears. The same with a read-only or strided measured
    q and target (the controller takes them as plain arrays)."""
    import importlib

    import numba
    from numba.core.registry import CPUDispatcher

    seen: dict[str, set[tuple[object, ...]]] = {}
    for module in map(importlib.import_module, TICK_MODULES):
        for name, value in list(vars(module).items()):
            if not isinstance(value, CPUDispatcher):
                continue

            def spy(*args: object, _f: CPUDispatcher = value, _name: str = name) -> object:
                seen.setdefault(_name, set()).add(tuple(numba.typeof(a) for a in args))
                return _f(*args)

            monkeypatch.setattr(module, name, spy)
    rng = np.random.default_rng(96_000)
    robot = make_random_snake(rng, plane, joints=8)
    q0 = random_q(rng, robot, margin=0.05)
    kin = Kinematics(robot)
    kin.update(q0)
    far_floor = Obstacle("floor", "half_space",
                         np.array([0.0, 0.0, float(np.min(kin.segment_start[:, 2])) - 2.0]),
                         0.05, 0.15, normal=np.array([0.0, 0.0, 1.0]))
    worlds = ((far_floor,), _world(rng, robot, q0, 6, True), _world(rng, robot, q0, 6, True,
                                                                     floor=False))
    start = _tip_at(robot, q0)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return start + np.array([0.1 * np.sin(t), 0.0, -0.1 * t]), np.array([0.1, 0.0, -0.1])

    def awkward_target(t: float) -> tuple[np.ndarray, np.ndarray]:
        # a strided, read-only position and a read-only velocity, as a caller's views may be
        position, velocity = target(t)
        every_other = np.repeat(position, 2)[::2]
        every_other.setflags(write=False)
        return every_other, np.broadcast_to(velocity, (3,))

    pair_counts = []
    for obstacles, goal, awkward in [(w, target, False) for w in worlds] + [
            (worlds[1], awkward_target, True)]:
        controller = hk.Controller(robot, obstacles, goal, method,
                                   hk.ControllerSettings(dt=0.01),
                                   PoseTask(position_axes=(0, 2), gain=5.0))
        assert controller.compiled_rows
        q = q0.copy()
        for k in range(15):
            if awkward:  # the measured q read-only, every other tick strided too
                q = np.repeat(q, 2)[::2] if k % 2 else q.copy()
                q.setflags(write=False)
            qdot, _ = controller.step(q, 0.01 * k)
            assert controller.last_state is not None
            pair_counts.append(controller.last_state.pairs.near_pairs()[0].size)
            q = controller.integrate(q, np.repeat(qdot, 2)[::2] if awkward else qdot)
    assert min(pair_counts) == 0 and max(pair_counts) >= 2
    tick = "recursive_tick" if method == "exact" else "hqp_tick"
    assert tick in seen
    assert ("planar_kinematics" if plane == "xz" else "chain_kinematics") in seen
    several = {name: len(types) for name, types in seen.items() if len(types) > 1}
    assert not several, f"compiled calls with more than one signature: {several}"


_NO_LOAD_AFTER_THE_FIRST_TICK = r"""
import importlib, json, sys
import numba
import numpy as np
from numba.core.registry import CPUDispatcher
import hyperik_pin as hk
import hyperik_pin.solvers.hqp

tick, loads, hand_overs = [0], [], []
for module in map(importlib.import_module, sys.argv[1].split(",")):
    for name, value in list(vars(module).items()):
        if isinstance(value, CPUDispatcher):
            def spy(*args, _f=value, _name=name):
                if tuple(numba.typeof(a) for a in args) not in _f.signatures:
                    loads.append((_name, tick[0]))  # this call loads or compiles
                return _f(*args)
            setattr(module, name, spy)
solver_class = hyperik_pin.solvers.hqp.HierarchicalQPSolver
python_cascade = solver_class.solve_levels
def counted(self, problem):
    hand_overs.append(tick[0])
    return python_cascade(self, problem)
solver_class.solve_levels = counted

if sys.argv[2] == "scenario":  # a scenario's controller, to its first scaled step
    scenario = hk.load_scenario(sys.argv[3])
    controller = scenario.controller(method=sys.argv[4])
    q, times = scenario.q0, scenario.times()
else:  # the latency benchmark's robot and world, under hqp, a given number of ticks
    sys.path.insert(0, sys.argv[3])
    import step_latency as sl
    from hyperik_pin.tasks import PoseTask
    joints, count, ticks = (int(a) for a in sys.argv[4:7])
    bench = sl.make_robot(joints)
    world = bench.world(count, sl.world_seed(0, joints, count, None))
    controller = hk.Controller(bench.robot, world, bench.target(),
                               "hqp", hk.ControllerSettings(dt=sl.DT),
                               PoseTask(position_axes=(0, 2), gain=10.0))
    q, times = bench.q_nominal.copy(), sl.DT * np.arange(ticks)
hand_overs.clear()  # those of the controller's making
first_scaled = None
for k, t in enumerate(times):
    tick[0] = k
    qdot, report = controller.step(q, t)
    q = controller.integrate(q, qdot)
    if report.step_scale < 1.0 and first_scaled is None:
        first_scaled = k
    if sys.argv[2] == "scenario" and first_scaled is not None and k > first_scaled + 20:
        break
print(json.dumps({"loads": [(n, k) for n, k in loads if k > 0], "first_scaled": first_scaled,
                  "hand_overs": hand_overs}))
"""


def _loads_after_the_first_tick(tmp_path: Path, *args: str) -> dict:
    import json
    import subprocess
    import sys

    script = tmp_path / "loads.py"
    script.write_text(_NO_LOAD_AFTER_THE_FIRST_TICK, encoding="utf-8")
    done = subprocess.run([sys.executable, str(script), ",".join(TICK_MODULES), *args],
                          capture_output=True, text=True, check=False, timeout=900)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_no_tick_after_the_first_loads_a_kernel(tmp_path: Path) -> None:
    """In a fresh process, nothing the tick calls is compiled or loaded from the cache after
    the first tick (and its integration), through the first scaled step of the prototype
    under ``successive`` (tick 1326): the step check's scaling and the first-order check
    after it load their kernels when the controller is made (the first scaled tick took
    15.8 ms, the next ones 1.0-1.4)."""
    config = Path(__file__).resolve().parents[1] / "configs" / "prototype5.yaml"
    result = _loads_after_the_first_tick(tmp_path, "scenario", str(config), "successive")
    assert result["first_scaled"] is not None and result["first_scaled"] > 1
    assert result["loads"] == []


def test_no_tick_after_the_first_loads_a_kernel_when_hqp_hands_over(tmp_path: Path) -> None:
    """The same for ``hqp``'s hand-over to the Python cascade and its backend, which the
    latency benchmark's 200-joint, 100-sphere world first needs at tick 94 (an obstacle
    level of more than 40 rows): the controller loads its kernels when it is made (that
    tick took 121 ms)."""
    benchmarks = Path(__file__).resolve().parents[1] / "benchmarks"
    result = _loads_after_the_first_tick(tmp_path, "latency", str(benchmarks), "200", "100",
                                         "150")
    assert result["hand_overs"] and min(result["hand_overs"]) > 1
    assert result["loads"] == []


def test_the_preload_leaves_a_solver_of_the_users_alone(make_random_snake, random_q) -> None:
    """The hand-over's kernels are loaded with a solver of the preload's own: a controller
    whose subclass brings its own ``hqp`` solver (here one that could not solve the preload's
    problems: one backend iteration, strict) is made without an error, and that solver is
    the controller's, untouched (no warm start). The kinematics, which the preload takes to
    the middle of the limits (0.25 rad here, asymmetric limits), are back at their q."""
    from hyperik_pin.solvers.hqp import HierarchicalQPSolver

    rng = np.random.default_rng(97_000)
    robot = make_random_snake(rng, "xz", joints=6)
    robot.with_limits(np.full(robot.nv, -0.5), np.full(robot.nv, 1.0))
    q0 = random_q(rng, robot, margin=0.05)
    obstacles = _world(rng, robot, q0, 3, True)
    mine = HierarchicalQPSolver(backend_options={"max_iter": 1}, strict=True)

    class Mine(hk.Controller):
        def __init__(self) -> None:
            self.solver = mine
            super().__init__(robot, obstacles, lambda t: (np.zeros(3), np.zeros(3)), "hqp")

    controller = Mine()
    assert controller.solver is mine and not mine._memory
    np.testing.assert_array_equal(controller.kinematics.q, np.zeros(robot.nv))
