"""Tests of the ``hqp`` solver (hyperik_pin/solvers/hqp.py, qp_backends.py).

The lexicographic optimum is checked against an independent reference written here: a
level-by-level QP in the original variables (no null-space elimination), the higher
levels' achievements imposed as explicit constraints, non-negative two-sided slacks
(``hqp`` uses one signed slack per row), solved by a different backend. What is compared
is what each level achieves (equality residual, inequality slack), which is unique, not
``qdot``, which is not unique before the minimum-norm level.

Hypothesis runs derandomized so that the suite is reproducible in CI.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest
import qpsolvers
from hypothesis import given, settings
from hypothesis import strategies as st

import hyperik_pin.solvers.hqp as hqp_module
from hyperik_pin._kernels import ACTIVE_SET_ROWS
from hyperik_pin.exceptions import BackendNotInstalledError, SolverError, UnknownBackendError
from hyperik_pin.solvers.hqp import HierarchicalQPSolver
from hyperik_pin.solvers.qp_backends import (
    QPSOLVERS_INSTALL_LINES,
    QPResult,
    known_backends,
    make_backend,
)
from hyperik_pin.solvers.registry import get_solver
from hyperik_pin.stack import EqualityRows, InequalityRows, Level, StackProblem

FloatArray = np.ndarray

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)


@pytest.fixture(autouse=True)
def _numpy_errors_are_failures():
    with np.errstate(all="raise"):
        yield


# ----------------------------------------------------------------- problems


def random_stack(seed: int, n: int, *, conflicts: bool = True, push: float = 3.0,
                 parallel: bool = True) -> StackProblem:
    """Three levels mixing equality and inequality rows; bounds contain 0.

    Some targets are large (``push``) so that lower levels want to go past the bounds;
    with ``conflicts`` some inequality rows contradict higher rows or the bounds, exactly
    opposite to a higher row if ``parallel`` (a degenerate vertex: both bind), else
    opposite up to a perturbation.
    """
    rng = np.random.default_rng(seed)
    lower = -rng.uniform(0.05, 1.0, n)
    upper = rng.uniform(0.05, 1.0, n)
    free = rng.random(n)
    lower[free < 0.1] = -np.inf
    upper[(free > 0.1) & (free < 0.15)] = np.inf
    kinds = rng.choice(["eq", "in", "mixed"], size=3)
    eq_budget = n - 2
    higher_rows: list[FloatArray] = []
    levels = []
    for k, kind in enumerate(kinds):
        m = min(int(rng.integers(1, 4)), eq_budget) if kind in ("eq", "mixed") else 0
        eq_budget -= m
        matrix = rng.standard_normal((m, n))
        target = rng.standard_normal(m) * rng.choice([0.1, push])
        p = int(rng.integers(1, 5)) if kind in ("in", "mixed") else 0
        c = rng.standard_normal((p, n))
        centre = rng.standard_normal(p) * rng.choice([0.2, push])
        width = rng.uniform(0.0, 0.5, p)
        side = rng.integers(0, 3, p)
        low = np.where(side == 1, -np.inf, centre - width)
        high = np.where(side == 0, np.inf, centre + width)
        if conflicts and p and higher_rows and rng.random() < 0.6:
            # Contradict a higher row: it is pushed one way, this one the other way.
            c[0] = -higher_rows[int(rng.integers(len(higher_rows)))]
            if not parallel:
                c[0] += 0.3 * rng.standard_normal(n)
            low[0], high[0] = 0.5, np.inf
        higher_rows.extend(list(matrix) + list(c))
        levels.append(Level(f"level{k}", EqualityRows(matrix, target, np.ones(m)),
                            InequalityRows(c, low, high)))
    return StackProblem(lower, upper, tuple(levels))


def violation(values: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    return np.maximum(np.maximum(low - values, values - high), 0.0)


@dataclass(frozen=True)
class Achieved:
    residual: FloatArray  # A q - b, (m,)
    slack: FloatArray  # violation of the level's inequality rows, (p,)


def achieved(problem: StackProblem, qdot: FloatArray) -> list[Achieved]:
    out = []
    for level in problem.levels:
        eq, ineq = level.equalities, level.inequalities
        keep = eq.activation > 0
        out.append(Achieved(eq.matrix[keep] @ qdot - eq.target[keep],
                            violation(ineq.matrix @ qdot, ineq.lower, ineq.upper)))
    return out


MARGIN = 1e-9


def reference_qp(backend: str, hess: FloatArray, grad: FloatArray, g_mat: FloatArray,
                 h_vec: FloatArray, lb: FloatArray, ub: FloatArray,
                 margin: float) -> FloatArray | None:
    """min ½xᵀPx + qᵀx s.t. G x <= h, lb <= x <= ub, by ``backend``; None if it fails.

    ``daqp`` goes through qpsolvers. ``proxqp`` calls proxsuite directly: through
    qpsolvers its primal-infeasibility threshold cannot be set, and the default reports
    false infeasibility on the degenerate vertices these stacks produce.
    """
    if backend == "daqp":
        problem = qpsolvers.Problem(hess, grad, g_mat if g_mat.shape[0] else None,
                                    h_vec if h_vec.shape[0] else None, None, None, lb, ub)
        solution = qpsolvers.solve_problem(problem, solver="daqp", primal_tol=1e-10)
        return solution.x if solution.found else None
    from proxsuite import proxqp

    nvar = grad.shape[0]
    c_mat = np.vstack((g_mat, np.eye(nvar)))
    low = np.concatenate((np.full(h_vec.shape, -np.inf), lb))
    high = np.concatenate((h_vec, ub))
    qp = proxqp.dense.QP(nvar, 0, c_mat.shape[0])
    qp.settings.eps_abs = 1e-11
    qp.settings.eps_rel = 0.0
    qp.settings.eps_primal_inf = 0.0
    qp.settings.eps_dual_inf = 0.0
    qp.settings.check_duality_gap = True
    qp.settings.eps_duality_gap_abs = 1e-11
    qp.settings.eps_duality_gap_rel = 0.0
    qp.settings.max_iter = 1500
    qp.settings.max_iter_in = 50
    qp.init(hess, grad, None, None, c_mat, low, high)
    qp.solve()
    info = qp.results.info
    solved = info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
    # On a (nearly) point-like feasible set ProxQP can stall just short of eps_abs: accept
    # a point feasible to the margin whose duality gap certifies its objective to 1e-7
    # relative (the compared norms then agree to ~1e-8).
    stalled = (info.status == proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED
               and info.pri_res <= margin and info.dua_res <= 1e-9
               and abs(info.duality_gap) <= 1e-7 * max(1.0, abs(info.objValue)))
    return np.array(qp.results.x) if solved or stalled else None


@dataclass
class ReferenceLog:
    fallbacks: int = 0
    levels: int = 0


def reference_levels(problem: StackProblem, backends: tuple[str, ...],
                     log: ReferenceLog | None = None) -> list[tuple[float, float]]:
    """(equality residual, slack norm) of each level by a plain level-by-level solve.

    Level k: variables (q, w), w >= 0, in the original coordinates;
    min ||A q - b||^2 + ||w||^2 s.t. lower <= q <= upper, l - w <= C q <= u + w, and for
    every j < k: A_j q = A_j q*_j, l_j - v_j <= C_j q <= u_j + v_j (v_j: achieved slack).
    Every constraint is widened by ``MARGIN`` so that the reference's own inexact q*_j
    (backend accuracy ~1e-10) stays feasible for the levels below. The first backend
    that solves a level is used (an active-set method may report false infeasibility at
    a degenerate vertex, and ProxQP may stall there); if none does, the level is solved
    again with a 10x, then a 100x margin. ``log`` counts how often either had to step in.
    """
    n = problem.nv
    fixed_eq: list[tuple[FloatArray, FloatArray]] = []
    fixed_in: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    results = []
    for level in problem.levels:
        keep = level.equalities.activation > 0
        a, b = level.equalities.matrix[keep], level.equalities.target[keep]
        c, lo, up = level.inequalities.matrix, level.inequalities.lower, level.inequalities.upper
        m, p = a.shape[0], c.shape[0]
        nvar = n + p
        hess = np.zeros((nvar, nvar))
        hess[:n, :n] = 2 * a.T @ a
        hess[n:, n:] = 2 * np.eye(p)
        grad = np.zeros(nvar)
        grad[:n] = -2 * a.T @ b
        x = None
        attempts = [(margin, backend) for margin in (MARGIN, 10 * MARGIN, 100 * MARGIN)
                    for backend in backends]
        for i, (margin, backend) in enumerate(attempts):
            g_rows, h_rows = [np.zeros((0, nvar))], [np.zeros(0)]
            widened = [(aj, vj - margin, vj + margin) for aj, vj in fixed_eq]
            widened += [(cj, lj - margin, uj + margin) for cj, lj, uj in fixed_in]
            for cj, lj, uj in [*widened, (c, lo, up)]:
                own = cj is c
                for sign, bound in ((1.0, uj), (-1.0, -lj)):
                    finite = np.isfinite(bound)
                    block = np.zeros((int(finite.sum()), nvar))
                    block[:, :n] = sign * cj[finite]
                    if own:
                        block[:, n:] = -np.eye(p)[finite]
                    g_rows.append(block)
                    h_rows.append(bound[finite])
            g_mat, h_vec = np.vstack(g_rows), np.concatenate(h_rows)
            lb = np.concatenate((problem.lower - margin, np.zeros(p)))
            ub = np.concatenate((problem.upper + margin, np.full(p, np.inf)))
            x = reference_qp(backend, hess, grad, g_mat, h_vec, lb, ub, margin)
            if x is not None:
                if log is not None:
                    log.levels += 1
                    log.fallbacks += int(i > 0)
                break
        assert x is not None, f"no reference backend of {backends} solved level {level.name}"
        q = x[:n]
        slack = violation(c @ q, lo, up)
        results.append((float(np.linalg.norm(a @ q - b)), float(np.linalg.norm(slack))))
        if m:
            fixed_eq.append((a, a @ q))
        if p:
            fixed_in.append((c, lo - slack, up + slack))
    return results


def assert_lexicographic(problem: StackProblem, solver: HierarchicalQPSolver,
                         reference_backends: tuple[str, ...]) -> None:
    solution = solver.solve(problem)
    reference = reference_levels(problem, reference_backends)
    for level, got, (ref_eq, ref_slack) in zip(problem.levels, achieved(problem, solution.qdot),
                                               reference, strict=True):
        eq_norm, slack_norm = np.linalg.norm(got.residual), np.linalg.norm(got.slack)
        assert eq_norm == pytest.approx(ref_eq, abs=2e-6, rel=2e-6), level.name
        assert slack_norm == pytest.approx(ref_slack, abs=2e-6, rel=2e-6), level.name
        report = solution.level(level.name)
        assert report.residual == pytest.approx(np.hypot(eq_norm, slack_norm), abs=1e-12)
        assert report.status != "failed"


# ------------------------------------------------------------- optimality

LEXICOGRAPHIC_SEEDS = range(40)


SOLVER_MODES = {"compiled cascade": {}, "python cascade": {"compiled": False},
                "backend only": {"active_set": False}}


@pytest.mark.parametrize("mode", list(SOLVER_MODES))
@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("seed", LEXICOGRAPHIC_SEEDS)
def test_lexicographic_optimum_matches_daqp_reference(seed: int, parallel: bool,
                                                      mode: str) -> None:
    """The compiled cascade (the Python cascade where it hands over), the Python cascade
    with the compiled active set (proxsuite where it does not settle), and proxsuite
    alone, under test; reference by daqp (proxqp only where daqp reports failure)."""
    n = 5 + seed % 36
    assert_lexicographic(random_stack(seed, n, parallel=parallel),
                         HierarchicalQPSolver(**SOLVER_MODES[mode]), ("daqp", "proxqp"))


def _memory_of(solver: HierarchicalQPSolver) -> dict[int, tuple[list, list, list]]:
    return {slot: (m.q.tolist(), m.slack.tolist(), m.active_ids.tolist())
            for slot, m in solver._memory.items()}


def test_compiled_cascade_equals_the_python_cascade() -> None:
    """The one-call cascade against the Python cascade it replaces, on the random stacks
    (with and without conflicts, pushed past the bounds) and on each again after a drift
    (the second solve starts from the first's memory): where it finishes, the same qdot,
    the same report level by level and the same warm-start memory; where it hands over,
    the Python cascade's result. Both outcomes occur."""
    outcomes = {"solved": 0, "handed over": 0, "other path": 0}
    for seed in range(130):
        problem = random_stack(seed, 5 + seed % 36, conflicts=seed % 3 != 0,
                               push=[3.0, 0.3][seed % 2], parallel=seed % 4 < 2)
        if seed >= 120:  # a level of violated rows, more than the active set takes
            rng = np.random.default_rng(seed)
            many = ACTIVE_SET_ROWS + 4
            rows = rng.standard_normal((many, problem.nv))
            problem = dataclasses.replace(problem, levels=(Level.from_inequalities(
                "many", rows, np.full(many, 0.5), np.full(many, np.inf)), *problem.levels))
        fast, plain = HierarchicalQPSolver(), HierarchicalQPSolver(compiled=False)
        drift = dataclasses.replace(problem, upper=problem.upper * 0.9)
        for tick in (problem, drift):
            stacked = fast.solve_stacked(*tick.stacked("hqp"), 0.0)
            outcomes["solved" if stacked is not None else "handed over"] += 1
            got, want = fast.solve(tick), plain.solve(tick)
            np.testing.assert_allclose(got.qdot, want.qdot, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(got.saturated, want.saturated)
            # not the iteration counts: at a degenerate vertex the active set's path (not
            # its point) changes with the last bit of its inputs (numpy's and numba's BLAS)
            for a, b in zip(got.levels, want.levels, strict=True):
                assert (a.name, a.rows, a.active, a.rank, a.status) == \
                    (b.name, b.rows, b.active, b.rank, b.status), seed
                assert a.residual == pytest.approx(b.residual, abs=1e-12)
                assert a.sigma_min == pytest.approx(b.sigma_min, abs=1e-12)
            if stacked is not None:
                mine, theirs = _memory_of(fast), _memory_of(plain)
                assert mine.keys() == theirs.keys()
                # a level whose active set took another path may stop at another point of
                # its (not unique) optimal set: the levels below then agree, its memory not
                other_path = {slot for slot in mine if slot + 1 < len(got.levels)
                              and got.levels[slot + 1].iterations
                              != want.levels[slot + 1].iterations}
                outcomes["other path"] += len(other_path)
                for slot in mine.keys() - other_path:
                    np.testing.assert_allclose(mine[slot][0], theirs[slot][0], atol=1e-12)
                    np.testing.assert_allclose(mine[slot][1], theirs[slot][1], atol=1e-12)
                    assert mine[slot][2] == theirs[slot][2], (seed, slot)
    assert outcomes["solved"] > 50 and outcomes["handed over"] > 5, outcomes
    assert outcomes["other path"] <= 3, outcomes


def test_a_level_of_many_violated_rows_settles_compiled_as_the_backend_solves_it() -> None:
    """A level of 30 inequality rows, feasible, many violated at 0 (fewer than
    ``ACTIVE_SET_ROWS``; the benchmark's obstacle levels that need their QP have 17-21
    dampers at 50 joints and 100 spheres, 20-38 at 100 joints), settles in the one-call
    cascade with the backend's status for the level and its qdot (ProxQP, to its
    accuracy); with more rows than the limit the tick goes to the backend."""
    agreed = 0
    for seed in range(8):
        problem = random_stack(seed, 12 + 3 * seed, conflicts=False)
        rng = np.random.default_rng(9100 + seed)
        for many, compiled in ((30, True), (ACTIVE_SET_ROWS + 1, False)):
            rows = rng.standard_normal((many, problem.nv))
            inside = 0.5 * np.clip(rng.uniform(-1, 1, problem.nv), problem.lower, problem.upper)
            low = rows @ inside - 0.05  # feasible (at inside), violated at 0 where > 0
            tick = dataclasses.replace(problem, levels=(Level.from_inequalities(
                "many", rows, low, np.full(many, np.inf)), *problem.levels))
            fast = HierarchicalQPSolver()
            assert (fast.solve_stacked(*tick.stacked("hqp"), 0.0) is not None) == compiled
            got = fast.solve(tick)
            want = HierarchicalQPSolver(active_set=False).solve(tick)
            assert got.levels[1].status == want.levels[1].status
            if got.levels[1].status != "ok":
                continue
            agreed += 1
            assert (low > 0).sum() >= 5
            assert (rows @ got.qdot >= low - 1e-9).all()
            np.testing.assert_allclose(got.qdot, want.qdot, rtol=0, atol=1e-5)
    assert agreed >= 12


def test_compiled_cascade_hands_over_what_python_must_judge() -> None:
    """Rows hqp drops (zero activation, free rows), bad rows and inconsistent bounds go to
    the Python cascade, which gives its errors and reports unchanged."""
    problem = random_stack(3, 8)
    solver = HierarchicalQPSolver()
    level = problem.levels[0]
    dropped = dataclasses.replace(problem, levels=(Level("free", EqualityRows.empty(8),
                                                        InequalityRows(np.ones((1, 8)),
                                                                       np.array([-np.inf]),
                                                                       np.array([np.inf]))),
                                                   *problem.levels[1:]))
    crossed = dataclasses.replace(problem, lower=np.where(np.arange(8) == 2, 1.0, problem.lower),
                                  upper=np.where(np.arange(8) == 2, 0.5, problem.upper))
    for tick in (dropped, crossed):
        assert solver.solve_stacked(*tick.stacked("hqp"), 0.0) is None
        want = HierarchicalQPSolver(compiled=False).solve(tick)
        np.testing.assert_allclose(solver.solve(tick).qdot, want.qdot, atol=1e-12)
    assert HierarchicalQPSolver(compiled=False).solve(crossed).levels[0].status == "infeasible"
    bad = dataclasses.replace(problem, levels=(dataclasses.replace(
        level, equalities=EqualityRows(level.equalities.matrix * np.nan,
                                       level.equalities.target,
                                       level.equalities.activation)), *problem.levels[1:]))
    assert level.equalities.rows  # so that the NaN rows are there
    with pytest.raises(SolverError, match="non-finite"):
        solver.solve(bad)


@pytest.mark.parametrize("backends", [("daqp", "proxqp"), ("proxqp", "daqp")])
def test_reference_rarely_needs_its_fallback(backends: tuple[str, str]) -> None:
    log = ReferenceLog()
    for seed in LEXICOGRAPHIC_SEEDS:
        for parallel in (True, False):
            reference_levels(random_stack(seed, 5 + seed % 36, parallel=parallel), backends, log)
    assert log.levels == 3 * 2 * len(LEXICOGRAPHIC_SEEDS)
    assert log.fallbacks <= 0.05 * log.levels


@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("seed", LEXICOGRAPHIC_SEEDS)
def test_daqp_backend_matches_proxqp_reference(seed: int, parallel: bool) -> None:
    """daqp under test; reference by ProxQP (daqp only where ProxQP stalls)."""
    n = 5 + seed % 36
    assert_lexicographic(random_stack(seed, n, parallel=parallel),
                         HierarchicalQPSolver(backend="daqp", active_set=False),
                         ("proxqp", "daqp"))


def test_random_stacks_exercise_conflicts() -> None:
    """The random stacks do contain infeasible and degraded levels and binding bounds."""
    statuses: set[str] = set()
    saturated = 0
    for seed in range(40):
        solution = HierarchicalQPSolver().solve(random_stack(seed, 5 + seed % 36))
        statuses.update(r.status for r in solution.levels[1:])
        saturated += int(solution.saturated.sum())
    assert {"ok", "infeasible", "degraded"} <= statuses
    assert saturated > 0


def recursive_min_norm(levels: list[tuple[FloatArray, FloatArray]], n: int) -> FloatArray:
    """qdot_k = qdot_{k-1} + pinv(A_k N_{k-1})(b_k - A_k qdot_{k-1}), N_k likewise."""
    qdot = np.zeros(n)
    null = np.eye(n)
    for a, b in levels:
        projected_pinv = np.linalg.pinv(a @ null)
        qdot = qdot + projected_pinv @ (b - a @ qdot)
        null = null - projected_pinv @ a @ null
    return qdot


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 40), bounded=st.booleans())
@PROPERTY
def test_equality_stack_equals_recursive_pinv(seed: int, n: int, bounded: bool) -> None:
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, max(2, n // 3), size=3)  # sum(sizes) < n: no conflict
    mats = [(rng.standard_normal((int(m), n)), rng.standard_normal(int(m))) for m in sizes]
    expected = recursive_min_norm(mats, n)
    limit = 10.0 * (1.0 + np.abs(expected).max())  # far from binding
    bound = np.full(n, limit) if bounded else np.full(n, np.inf)
    levels = tuple(Level.from_equalities(f"l{k}", a, b) for k, (a, b) in enumerate(mats))
    solution = HierarchicalQPSolver().solve(StackProblem(-bound, bound, levels))
    np.testing.assert_allclose(solution.qdot, expected, rtol=1e-6,
                               atol=1e-6 * np.abs(expected).max())
    assert all(r.iterations == 0 for r in solution.levels)  # closed form, no QP
    assert not solution.saturated.any()


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 40))
@PROPERTY
def test_lower_levels_never_change_higher_achievements(seed: int, n: int) -> None:
    problem = random_stack(seed, n)
    full = achieved(problem, HierarchicalQPSolver().solve(problem).qdot)
    for keep in (1, 2):
        truncated = StackProblem(problem.lower, problem.upper, problem.levels[:keep])
        partial = achieved(truncated, HierarchicalQPSolver().solve(truncated).qdot)
        for got, ref in zip(full[:keep], partial, strict=True):
            np.testing.assert_allclose(got.residual, ref.residual, atol=1e-7)
            np.testing.assert_allclose(got.slack, ref.slack, atol=1e-7)


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 40), push=st.sampled_from([1.0, 30.0]),
       backend=st.sampled_from(["proxsuite", "daqp"]))
@PROPERTY
def test_hard_bounds_always_hold(seed: int, n: int, push: float, backend: str) -> None:
    problem = random_stack(seed, n, push=push)
    solution = HierarchicalQPSolver(backend=backend).solve(problem)
    assert np.all(solution.qdot >= problem.lower - 1e-9)
    assert np.all(solution.qdot <= problem.upper + 1e-9)
    assert solution.levels[0].name == "joint_limits"
    assert solution.levels[0].status == "ok"
    assert solution.levels[0].active == int(solution.saturated.sum())
    assert all(r.status != "failed" for r in solution.levels)


# ------------------------------------------------------------ infeasibility


def test_inequality_infeasible_given_bounds_reports_slack() -> None:
    n = 8
    c = np.linspace(0.5, 1.5, n)[None, :] * np.where(np.arange(n) % 2, 1.0, -1.0)
    bound = np.full(n, 0.1)
    pose = Level.from_equalities("pose", np.eye(2, n), np.array([1.0, 1.0]))
    problem = StackProblem(-bound, bound, (
        Level.from_inequalities("obstacles", c, np.array([10.0]), np.array([np.inf])), pose))
    solution = HierarchicalQPSolver().solve(problem)
    report = solution.level("obstacles")
    best = 0.1 * np.abs(c).sum()  # max of c.q over the box
    assert report.status == "infeasible"
    assert report.residual == pytest.approx(10.0 - best, abs=1e-8)
    np.testing.assert_allclose(solution.qdot, 0.1 * np.sign(c[0]), atol=1e-8)
    assert solution.saturated.all()
    assert solution.level("joint_limits").active == n
    assert solution.level("pose").status == "degraded"  # nothing left for it


def test_inequality_infeasible_given_higher_level_keeps_it() -> None:
    n = 6
    bound = np.ones(n)
    first = Level.from_equalities("first", np.eye(1, n), np.array([0.5]))
    second = Level.from_inequalities("second", np.eye(1, n), np.array([-np.inf]), np.array([0.2]))
    third = Level.from_equalities("third", np.ones((1, n)), np.array([2.0]))
    solver = HierarchicalQPSolver()
    solution = solver.solve(StackProblem(-bound, bound, (first, second, third)))
    assert solution.level("first").status == "ok"
    assert solution.level("first").residual < 1e-12
    assert solution.level("second").status == "infeasible"
    assert solution.level("second").residual == pytest.approx(0.3, abs=1e-9)
    assert solution.level("third").status == "ok"
    assert solution.qdot[0] == pytest.approx(0.5, abs=1e-12)
    alone = solver.solve(StackProblem(-bound, bound, (first,)))
    assert alone.qdot[0] == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize(("miss", "threshold", "status"), [
    (3e-4, None, "infeasible"), (3e-9, None, "ok"), (3e-9, 1e-9, "infeasible")])
def test_infeasible_means_a_miss_above_the_noise_floor(compiled: bool, miss: float,
                                                       threshold: float | None,
                                                       status: str) -> None:
    """``infeasible`` is a violation norm above ``infeasible_tolerance`` (1e-6 by default),
    not above ``tolerance`` (1e-9), where rows at their bounds sit after a solve: three
    joint rows held past their velocity bounds by ``miss`` each (norm miss·√3)."""
    n = 5
    bound = np.full(n, 0.1)
    rows = np.eye(3, n)
    level = Level.from_inequalities("obstacles", rows, np.full(3, 0.1 + miss), np.full(3, np.inf))
    options = {} if threshold is None else {"infeasible_tolerance": threshold}
    solution = HierarchicalQPSolver(compiled=compiled, **options).solve(
        StackProblem(-bound, bound, (level,)))
    report = solution.level("obstacles")
    assert report.status == status
    assert report.residual == pytest.approx(miss * math.sqrt(3), rel=1e-6)


def test_infeasible_tolerance_below_tolerance_is_refused() -> None:
    with pytest.raises(SolverError, match=r"infeasible_tolerance \(1e-10\) must be >= tolerance"):
        HierarchicalQPSolver(infeasible_tolerance=1e-10)


def test_inconsistent_bounds_are_reported() -> None:
    lower, upper = np.array([-1.0, 0.4]), np.array([1.0, 0.2])
    pose = Level.from_equalities("pose", np.eye(2), np.array([0.5, 0.5]))
    solution = HierarchicalQPSolver().solve(StackProblem(lower, upper, (pose,)))
    report = solution.level("joint_limits")
    assert report.status == "infeasible"
    assert report.residual == pytest.approx(0.1)
    assert solution.qdot[1] == pytest.approx(0.3)


def test_empty_levels_and_dropped_rows() -> None:
    n = 4
    matrix = np.eye(2, n)
    level = Level("pose", EqualityRows(matrix, np.array([0.3, 9.0]), np.array([1.0, 0.0])),
                  InequalityRows(np.ones((1, n)), np.array([-np.inf]), np.array([np.inf])))
    problem = StackProblem(-np.ones(n), np.ones(n), (Level.from_equalities(
        "nothing", np.zeros((0, n)), np.zeros(0)), level))
    solution = HierarchicalQPSolver().solve(problem)
    assert solution.level("nothing").status == "empty"
    pose = solution.level("pose")
    assert (pose.status, pose.rows, pose.rank) == ("ok", 1, 1)
    np.testing.assert_allclose(solution.qdot, [0.3, 0.0, 0.0, 0.0], atol=1e-12)


def test_invalid_input_raises_solver_error() -> None:
    n = 3
    bad_rows = Level.from_inequalities("obstacles", np.ones((1, n)), np.array([1.0]),
                                       np.array([0.0]))
    with pytest.raises(SolverError, match="lower"):
        HierarchicalQPSolver().solve(StackProblem(-np.ones(n), np.ones(n), (bad_rows,)))
    nan_rows = Level.from_equalities("pose", np.full((1, n), np.nan), np.zeros(1))
    with pytest.raises(SolverError, match="non-finite"):
        HierarchicalQPSolver().solve(StackProblem(-np.ones(n), np.ones(n), (nan_rows,)))
    with pytest.raises(SolverError, match="tolerance"):
        HierarchicalQPSolver(tolerance=0.0)


# ------------------------------------------------------------- warm start


def drifting_problem(t: float, base: dict[str, FloatArray]) -> StackProblem:
    """Matrices = base + 0.01 sin(t) perturbation; obstacles need motion, pose saturates."""
    s1, s2 = np.sin(t), np.sin(1.3 * t + 0.5)
    obstacles = base["C"] + 0.01 * s1 * base["dC"]
    need = 0.25 + 0.1 * s2 * np.ones(obstacles.shape[0])
    pose = base["A"] + 0.01 * s2 * base["dA"]
    target = base["b"] * (1.0 + 0.3 * s1)
    return StackProblem(-base["bound"], base["bound"], (
        Level.from_inequalities("obstacles", obstacles, need, np.full(need.shape, np.inf)),
        Level.from_equalities("pose", pose, target)))


def test_long_drifting_loop_warm_start_matches_cold() -> None:
    """ProxQP warm-started over a long drifting loop (the backend alone, active set off)
    agrees with cold solves, and the active set agrees with both."""
    rng = np.random.default_rng(7)
    n = 13
    base = {"C": rng.standard_normal((3, n)), "dC": rng.standard_normal((3, n)),
            "A": rng.standard_normal((2, n)), "dA": rng.standard_normal((2, n)),
            "b": 4.0 * rng.standard_normal(2), "bound": rng.uniform(0.3, 0.6, n)}
    warm = HierarchicalQPSolver(active_set=False)
    closed = HierarchicalQPSolver()
    for tick in range(2000):
        problem = drifting_problem(0.01 * tick, base)
        solution = warm.solve(problem)
        statuses = {r.name: r.status for r in solution.levels}
        assert statuses["obstacles"] == "ok", (tick, solution.level("obstacles"))
        assert statuses["pose"] in ("ok", "degraded"), (tick, solution.level("pose"))
        if tick % 20 == 0:
            cold = HierarchicalQPSolver(active_set=False).solve(problem)
            for other in (cold, closed.solve(problem)):
                np.testing.assert_allclose(solution.qdot, other.qdot, atol=1e-6, rtol=0)
                for a, b in zip(solution.levels, other.levels, strict=True):
                    assert a.status == b.status
                    assert a.residual == pytest.approx(b.residual, abs=1e-7)
    assert closed.backend.statistics.solves == 0  # the active set settled on every level
    stats = warm.backend.statistics
    assert stats.solves >= 2000  # the QPs did run (the obstacles need motion every tick)
    assert stats.warm_starts > 0.9 * stats.solves  # the workspaces were reused
    assert stats.failures == 0
    assert stats.cold_retries <= 0.01 * stats.solves  # a warm solve that fails is retried


# ---------------------------------------------------------------- backends


def test_unknown_backend_names_the_valid_ones() -> None:
    with pytest.raises(UnknownBackendError, match="proxsuite") as info:
        HierarchicalQPSolver(backend="no-such-qp")
    assert "daqp" in str(info.value)
    assert set(known_backends()) >= {"proxsuite", "daqp", "quadprog", "osqp"}


def test_uninstalled_backend_gives_pip_line() -> None:
    missing = [name for name in QPSOLVERS_INSTALL_LINES if name not in qpsolvers.available_solvers]
    assert missing, "every qpsolvers backend is installed: nothing to test"
    name = "quadprog" if "quadprog" in missing else missing[0]
    with pytest.raises(BackendNotInstalledError, match="pip install") as info:
        HierarchicalQPSolver(backend=name)
    assert info.value.backend == name
    assert QPSOLVERS_INSTALL_LINES[name] in str(info.value)


def test_install_lines_cover_qpsolvers_examples() -> None:
    assert QPSOLVERS_INSTALL_LINES["daqp"] == "pip install daqp"
    assert QPSOLVERS_INSTALL_LINES["highs"] == "pip install highspy"
    assert QPSOLVERS_INSTALL_LINES["proxqp"] == "pip install proxsuite"
    assert QPSOLVERS_INSTALL_LINES["osqp"] == "pip install osqp"


def test_installed_qpsolvers_backends_are_usable() -> None:
    for name in qpsolvers.available_solvers:
        if name in QPSOLVERS_INSTALL_LINES:
            assert make_backend(name).name == name


def _problem_needing_a_qp() -> StackProblem:
    n = 5
    first = Level.from_equalities("first", np.eye(1, n), np.array([0.5]))
    second = Level.from_inequalities("second", np.ones((1, n)), np.array([1.5]),
                                     np.array([np.inf]))
    return StackProblem(-np.ones(n), np.ones(n), (first, second))


def test_backend_exception_becomes_failed_level(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> object:
        raise RuntimeError("boom")

    monkeypatch.setattr(qpsolvers, "solve_problem", broken)
    solver = HierarchicalQPSolver(backend="daqp", active_set=False)  # the backend's failure
    solution = solver.solve(_problem_needing_a_qp())
    assert solution.level("first").status == "ok"
    assert solution.level("second").status == "failed"
    assert solution.qdot[0] == pytest.approx(0.5)  # the level above is kept
    with pytest.raises(SolverError, match="boom"):
        HierarchicalQPSolver(backend="daqp", strict=True,
                             active_set=False).solve(_problem_needing_a_qp())


def test_proxsuite_failure_becomes_failed_level(monkeypatch: pytest.MonkeyPatch) -> None:
    solver = HierarchicalQPSolver(active_set=False)

    def failing(*args: object, **kwargs: object) -> QPResult:
        return QPResult(np.zeros(0), False, 3, "forced failure")

    monkeypatch.setattr(solver.backend, "solve", failing)
    solution = solver.solve(_problem_needing_a_qp())
    assert solution.level("second").status == "failed"
    assert solution.qdot[0] == pytest.approx(0.5)


def test_proxsuite_unknown_setting_is_refused() -> None:
    with pytest.raises(SolverError, match="eps_abs"):
        HierarchicalQPSolver(backend_options={"eps_absolute": 1e-9})


def test_reset_forgets_workspaces() -> None:
    solver = HierarchicalQPSolver()
    problem = _problem_needing_a_qp()
    first = solver.solve(problem).qdot
    solver.reset()
    assert solver.backend.statistics.solves == 0
    np.testing.assert_allclose(solver.solve(problem).qdot, first, atol=1e-9)


# ---------------------------------------------------------------- registry


def test_registry_returns_hqp() -> None:
    solver = get_solver("hqp", backend="daqp")
    assert isinstance(solver, HierarchicalQPSolver)
    assert solver.name == "hqp" == hqp_module.HierarchicalQPSolver.name
    assert solver.backend.name == "daqp"


@pytest.mark.parametrize("seed", range(6))
def test_complement_basis_is_an_orthonormal_complement(seed: int) -> None:
    """The compiled Householder complement of an orthonormal row basis: n - r orthonormal
    columns, orthogonal to every row, so that [R; Z^T] is an orthogonal matrix."""
    from hyperik_pin.solvers.hqp import _complement_basis

    rng = np.random.default_rng(4000 + seed)
    n = int(rng.integers(2, 60))
    r = int(rng.integers(0, n + 1))
    rows = np.linalg.qr(rng.normal(size=(n, n)))[0][:, :r].T  # (r, n), orthonormal
    z = _complement_basis(rows)
    assert z.shape == (n, n - r)
    np.testing.assert_allclose(z.T @ z, np.eye(n - r), atol=1e-12)
    np.testing.assert_allclose(rows @ z, np.zeros((r, n - r)), atol=1e-12)
    full = np.vstack([rows, z.T])
    np.testing.assert_allclose(full @ full.T, np.eye(n), atol=1e-12)
    # more rows than n (the cascade's rank tests can leave one more, by rounding): none left
    assert _complement_basis(np.vstack([np.eye(n), rows[:1] if r else np.eye(n)[:1]])).shape == (n, 0)


@pytest.mark.parametrize("seed", range(6))
def test_minimum_norm_active_set_matches_a_qp(seed: int) -> None:
    """The compiled active set of the minimum-norm level against daqp on the same
    projection, ``min ||z + g||² s.t. low <= M z <= high`` with 0 feasible: random rows,
    one- and two-sided, with dependent rows, ties at zero and rows that bind."""
    from hyperik_pin._kernels import least_squares_active_set

    rng = np.random.default_rng(4200 + seed)
    settled = 0
    for _ in range(60):
        m = int(rng.integers(1, 12))
        k = int(rng.integers(1, 3 * m + 2))
        matrix = rng.normal(size=(k, m))
        if k > 2:
            matrix[2] = 2.0 * matrix[0]  # a dependent row
        low = -rng.uniform(0.0, 0.5, k) * (rng.uniform(size=k) < 0.8)  # some ties at 0
        high = rng.uniform(0.0, 0.5, k)
        low[rng.uniform(size=k) < 0.2] = -np.inf
        high[rng.uniform(size=k) < 0.2] = np.inf
        g = rng.normal(scale=2.0, size=m)
        z, binding, _, _, ok = least_squares_active_set(
            np.eye(m), -g, matrix, low, high, np.zeros(m), 1e-9, 4 * (k + m) + 16, True)
        finite_l, finite_h = np.isfinite(low), np.isfinite(high)
        rows = np.vstack((matrix[finite_h], -matrix[finite_l]))
        bounds = np.concatenate((high[finite_h], -low[finite_l]))
        want = qpsolvers.solve_qp(np.eye(m), g, rows, bounds, solver="daqp",
                                  )
        assert want is not None
        if not ok:
            continue
        settled += 1
        np.testing.assert_allclose(z, want, rtol=0, atol=1e-7)
        values = matrix @ z
        assert (values >= low - 1e-9).all() and (values <= high + 1e-9).all()
        assert not binding[(values > low + 1e-7) & (values < high - 1e-7)].any()
    assert settled >= 55  # it settles on almost every draw (the QP handles the rest)


@pytest.mark.parametrize("seed", range(6))
def test_least_squares_active_set_meets_kkt_and_matches_a_qp(seed: int) -> None:
    """The compiled active set on a rank-deficient least squares (a tip level: few rows,
    many joints) under two-sided rows from a feasible start: its multipliers meet the KKT
    conditions, and ProxQP finds no lower objective (G y, unique, agrees to its accuracy)."""
    from hyperik_pin._kernels import least_squares_active_set

    rng = np.random.default_rng(5200 + seed)
    settled = compared = 0
    for _ in range(40):
        m = int(rng.integers(3, 14))
        q_rows = int(rng.integers(1, 4))
        g = rng.normal(size=(q_rows, m))  # rank <= q_rows < m: flat directions
        r = rng.normal(scale=3.0, size=q_rows)
        k = int(rng.integers(1, 2 * m))
        matrix = rng.normal(size=(k, m))
        low = -rng.uniform(0.0, 0.5, k)
        high = rng.uniform(0.0, 0.5, k)
        low[rng.uniform(size=k) < 0.2] = -np.inf
        y, binding, duals, _, ok = least_squares_active_set(
            g, r, matrix, low, high, np.zeros(m), 1e-9, 4 * (k + m) + 16, False)
        if not ok:
            continue
        settled += 1
        values = matrix @ y
        assert (values >= low - 1e-9).all() and (values <= high + 1e-9).all()
        np.testing.assert_allclose(g.T @ (g @ y - r) + matrix.T @ duals, 0.0, atol=1e-8)
        assert (duals[values < high - 1e-7] <= 1e-9).all()  # > 0 only at the upper bound
        assert (duals[values > low + 1e-7] >= -1e-9).all()  # < 0 only at the lower bound
        assert not duals[~binding].any()
        finite_l = np.isfinite(low)
        want = qpsolvers.solve_qp(g.T @ g, -g.T @ r, np.vstack((matrix, -matrix[finite_l])),
                                  np.concatenate((high, -low[finite_l])), solver="proxqp",
                                  eps_abs=1e-9, max_iter=100_000)
        if want is None:  # ProxQP gives up on some semidefinite draws; KKT is checked
            continue
        compared += 1
        # KKT at a feasible point is optimality for a convex QP; the reference agrees,
        # to its accuracy on a semidefinite problem, and finds nothing better
        ours, theirs = np.sum((g @ y - r) ** 2), np.sum((g @ want - r) ** 2)
        assert ours <= theirs + 1e-7 * max(1.0, theirs)  # its constraints hold to ~1e-9
        np.testing.assert_allclose(g @ y, g @ want, rtol=0, atol=1e-3)
    assert settled >= 36 and compared >= 30


@pytest.mark.parametrize("seed", range(4))
def test_carried_rows_equal_the_numpy_formula(seed: int) -> None:
    """The compiled carried rows against the formula written out: bounded joints' rows of
    Z and kept rows times Z, relaxed to contain 0, without rows that vanish in z (a joint
    fixed by the eliminated rows, a kept row in their span)."""
    rng = np.random.default_rng(6100 + seed)
    n = 9
    lower = -rng.uniform(0.1, 1.0, n)
    upper = rng.uniform(0.1, 1.0, n)
    lower[1], upper[4] = -np.inf, np.inf
    lower[6], upper[6] = -np.inf, np.inf  # an unbounded joint
    cascade = hqp_module._Cascade(HierarchicalQPSolver(), lower, upper)
    cascade.x = rng.normal(scale=0.8, size=n)
    fixed = np.zeros((1, n))
    fixed[0, 2] = 1.0  # joint 3 fixed: its row vanishes in z
    cascade.eliminate(np.vstack((fixed, rng.normal(size=(2, n)))))
    kept = rng.normal(size=(4, n))
    kept[1] = 3.0 * cascade.row_basis[1]  # in the eliminated span: vanishes
    cascade.kept_matrix = kept
    cascade.kept_lower = -rng.uniform(0.0, 1.0, 4)
    cascade.kept_upper = rng.uniform(0.0, 1.0, 4)
    z = cascade.null_basis
    carried = cascade.carried(z)
    rows = np.vstack((z[cascade.bounded], kept @ z))
    values = np.concatenate((cascade.x[cascade.bounded], kept @ cascade.x))
    ids = np.concatenate((cascade.bounded, n + np.arange(4)))
    scale = np.concatenate((np.ones(cascade.bounded.size),
                            np.maximum(np.linalg.norm(kept, axis=1), 1.0)))
    low = np.minimum(np.concatenate((lower[cascade.bounded], cascade.kept_lower)) - values, 0.0)
    high = np.maximum(np.concatenate((upper[cascade.bounded], cascade.kept_upper)) - values, 0.0)
    alive = np.linalg.norm(rows, axis=1) > 1e-12 * scale
    assert not alive.all()  # the vanishing rows are there, and dropped
    np.testing.assert_array_equal(carried.ids, ids[alive])
    assert 2 not in carried.ids and n + 1 not in carried.ids
    np.testing.assert_allclose(carried.matrix, rows[alive], rtol=0, atol=1e-14)
    np.testing.assert_allclose(carried.low, low[alive], rtol=0, atol=1e-14)
    np.testing.assert_allclose(carried.high, high[alive], rtol=0, atol=1e-14)


def test_carried_rows_with_nothing_eliminated_are_the_product_to_the_bit() -> None:
    """With no row eliminated above (Z = I, ``identity``), the carried rows skip the
    product kept @ Z: the same bits as BLAS's product with I (signed zeros included: BLAS
    sums -0 to +0), and a row of zeros dropped."""
    from hyperik_pin._kernels import carried_rows

    rng = np.random.default_rng(6200)
    n = 11
    kept = rng.normal(size=(6, n))
    kept[0, 3] = kept[2, 0] = -0.0
    kept[4] = 0.0  # vanishes in z: dropped
    x = rng.normal(scale=0.5, size=n)
    bounded = np.arange(0, n, 2)
    lower_b, upper_b = -rng.uniform(0.1, 1.0, bounded.size), rng.uniform(0.1, 1.0, bounded.size)
    kept_lower, kept_upper = -rng.uniform(0, 1, 6), rng.uniform(0, 1, 6)
    scale = np.maximum(np.linalg.norm(kept, axis=1), 1.0)
    eye = np.eye(n)
    args = (eye, x, bounded, lower_b, upper_b, kept, kept_lower, kept_upper, scale)
    matrix, low, high, ids = carried_rows(*args, True)
    product = carried_rows(*args, False)  # kept @ I by BLAS
    assert np.array_equal(ids, np.concatenate((bounded, n + np.array([0, 1, 2, 3, 5]))))
    np.testing.assert_array_equal(product[3], ids)
    assert np.array_equal(matrix.view(np.int64), product[0].view(np.int64))
    assert np.array_equal(matrix[bounded.size:].view(np.int64),
                          (kept @ eye)[[0, 1, 2, 3, 5]].view(np.int64))
    for got, want in zip((low, high), product[1:3], strict=True):
        assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_row_norms_four_at_a_time_are_the_dots_to_the_bit() -> None:
    """``_norms_into`` sums each row in order, as ``_dot`` does: the same bits, for every
    count of rows around the four at a time."""
    from hyperik_pin._kernels import _dot, _norms_into

    rng = np.random.default_rng(6250)
    for rows in range(0, 10):
        a = rng.normal(size=(rows, 37)) * np.logspace(-8, 8, 37)
        got = _norms_into(a, np.empty(rows))
        want = np.array([_dot(row, row) for row in a])
        assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_compiled_feasibility_and_report_figures_equal_numpy() -> None:
    """hqp's compiled candidate test and level figures against the numpy formulas."""
    from hyperik_pin._kernels import keeps_rows, row_figures

    rng = np.random.default_rng(6300)
    for _ in range(300):
        n, k, m = int(rng.integers(1, 9)), int(rng.integers(0, 6)), int(rng.integers(0, 4))
        q = rng.normal(scale=0.6, size=n)
        lower, upper = -rng.uniform(0, 1, n), rng.uniform(0, 1, n)
        lower[rng.uniform(size=n) < 0.2] = -np.inf
        matrix = rng.normal(size=(k, n))
        row_lower, row_upper = -rng.uniform(0, 2, k), rng.uniform(0, 2, k)
        row_upper[rng.uniform(size=k) < 0.3] = np.inf
        tol = 1e-9
        values = matrix @ q
        want = bool(np.all((q >= lower - tol) & (q <= upper + tol))
                    and np.all((values >= row_lower - tol) & (values <= row_upper + tol)))
        assert keeps_rows(q, lower, upper, matrix, row_lower, row_upper, tol) == want
        a, b = rng.normal(size=(m, n)), rng.normal(size=m)
        residual, slack, active = row_figures(a, b, matrix, row_lower, row_upper, q, 0.05)
        excess = np.maximum(np.maximum(row_lower - values, values - row_upper), 0.0)
        assert residual == pytest.approx(np.linalg.norm(a @ q - b), abs=1e-12)
        assert slack == pytest.approx(np.linalg.norm(excess), abs=1e-12)
        assert active == np.count_nonzero((values <= row_lower + 0.05) | (values >= row_upper - 0.05))


def test_active_set_hands_over_on_dependent_equality_rows() -> None:
    """Antiparallel and proportional equality rows (locked joints seen through Z) made the
    working set dependent and its multipliers garbage: the active set must either settle
    on the optimum or hand over, never settle elsewhere (it did on 64 of 239 such draws)."""
    from hyperik_pin._kernels import least_squares_active_set

    rng = np.random.default_rng(6400)
    settled = compared = 0
    for _ in range(300):
        m, q_rows = int(rng.integers(3, 12)), int(rng.integers(1, 4))
        k = int(rng.integers(4, 2 * m + 4))
        g, r = rng.normal(size=(q_rows, m)), rng.normal(scale=10.0, size=q_rows)
        matrix = rng.normal(size=(k, m))
        low, high = -rng.uniform(0.0, 0.5, k), rng.uniform(0.0, 0.5, k)
        matrix[1], matrix[3] = -matrix[0], 2.0 * matrix[2]
        low[:4] = high[:4] = 0.0  # two pairs of dependent equality rows
        y, _, duals, _, ok = least_squares_active_set(
            g, r, matrix, low, high, np.zeros(m), 1e-9, 4 * (k + m) + 16, False)
        if not ok:
            continue
        settled += 1
        np.testing.assert_allclose(g.T @ (g @ y - r) + matrix.T @ duals, 0.0, atol=1e-7)
        want = qpsolvers.solve_qp(g.T @ g + 1e-10 * np.eye(m), -g.T @ r,
                                  np.vstack((matrix, -matrix)), np.concatenate((high, -low)),
                                  solver="proxqp", eps_abs=1e-10)
        if want is None:
            continue
        compared += 1
        ours, theirs = np.sum((g @ y - r) ** 2), np.sum((g @ want - r) ** 2)
        assert ours <= theirs + 1e-6 * max(1.0, theirs)
    assert settled >= 200 and compared >= 150


def test_active_set_and_backend_agree_with_locked_joints() -> None:
    """Random stacks with joints held at zero (lower = upper = 0, as locked joints are):
    the active set and the backend alone reach the same levels."""
    for seed in range(400):
        problem = random_stack(300 + seed, 6 + seed % 20)
        rng = np.random.default_rng(seed)
        locked = rng.choice(problem.nv, size=min(3, problem.nv - 2), replace=False)
        lower, upper = problem.lower.copy(), problem.upper.copy()
        lower[locked] = upper[locked] = 0.0
        problem = StackProblem(lower, upper, problem.levels)
        closed = HierarchicalQPSolver().solve(problem)
        qp = HierarchicalQPSolver(active_set=False).solve(problem)
        for a, b in zip(closed.levels, qp.levels, strict=True):
            assert a.residual == pytest.approx(b.residual, abs=1e-6), (seed, a, b)
