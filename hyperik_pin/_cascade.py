r"""``hqp``'s cascade of levels in one compiled call (numba), for the ticks it can finish.

:class:`hyperik_pin.solvers.hqp.HierarchicalQPSolver` solves a stack level by level: the
closed-form step of a level's equality rows in the null space of the levels above, kept
if it is feasible, else the level's least squares under the carried rows by the compiled
primal active set (:func:`hyperik_pin._kernels.least_squares_active_set`), else its QP by
a backend; then the minimum-norm level the same way. :func:`hqp_cascade` is that cascade,
written once over the same kernels, for the case where no backend is needed: every level
settles in closed form or by the active set. It returns ``HANDED_OVER`` as soon as one
does not (a level whose objective has more than ``ACTIVE_SET_ROWS`` rows, an active set that
does not settle) or the input is one the Python cascade must judge (bad rows, rows that
``hqp`` drops, inconsistent or infinite bounds), and the solver then runs the Python
cascade from the start. Both paths are tested against each other.

Arrays follow :mod:`hyperik_pin.solvers.hqp`: ``R`` (r, n) the eliminated rows, ``Z`` its
complement, ``x`` the point after the levels so far, the kept inequality rows of the
levels above with their achieved bounds.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from ._kernels import (
    ACTIVE_SET_ROWS,
    _dot,
    _dots_into,
    carried_rows,
    check_level_rows,
    closing_in,
    complement_basis,
    hand_out,
    joint_bounds,
    keeps_rows,
    least_squares_active_set,
    row_figures,
    stack_rows,
    thin_svd,
)

#: :func:`hqp_cascade` finished the solve.
SOLVED = 0
#: It stopped; the Python cascade solves the tick.
HANDED_OVER = 1


@njit(cache=True)
def _eliminate(rows: np.ndarray, basis: np.ndarray, r: int, rank_tolerance: float) -> int:
    """Append ``rows`` (k, n), projected off ``basis[:r]`` and rank-revealed, to ``basis``
    (``_Cascade.eliminate``); returns the new row count (-1: ``basis`` is full)."""
    if rows.shape[0] == 0:
        return r
    projected = rows - (rows @ basis[:r].T) @ basis[:r] if r else rows.copy()
    _, s, vt = thin_svd(np.ascontiguousarray(projected))
    threshold = rank_tolerance * max(1.0, float(np.linalg.norm(rows)))
    for i in range(s.shape[0]):
        if s[i] > threshold:
            if r == basis.shape[0]:
                return -1  # no room: only rounding could get here; Python's cascade decides
            basis[r] = vt[i]
            r += 1
    return r


@njit(cache=True)
def _binding_ids(carried_matrix: np.ndarray, carried_low: np.ndarray, carried_high: np.ndarray,
                 ids: np.ndarray, duals: np.ndarray, y: np.ndarray,
                 active_tolerance: float) -> np.ndarray:
    """The ids of the carried rows that bound (``_Cascade._remember``): a multiplier, or a
    value within ``active_tolerance`` of a bound."""
    k = ids.shape[0]
    out = np.empty(k, dtype=np.int64)
    count = 0
    values = _dots_into(carried_matrix, y, np.empty(k))
    for j in range(k):
        value = values[j]
        if (duals[j] != 0.0 or value <= carried_low[j] + active_tolerance
                or value >= carried_high[j] - active_tolerance):
            out[count] = ids[j]
            count += 1
    return out[:count]


@njit(cache=True)
def hqp_cascade(eq_a: np.ndarray, eq_b: np.ndarray, eq_w: np.ndarray, eq_off: np.ndarray,
                in_c: np.ndarray, in_lo: np.ndarray, in_hi: np.ndarray, in_off: np.ndarray,
                lower: np.ndarray, upper: np.ndarray, tolerance: float,
                rank_tolerance: float, active_tolerance: float,
                dual_tolerance: float):  # type: ignore[no-untyped-def]
    """The whole ``hqp`` cascade, levels stacked as :func:`hyperik_pin._kernels.solve_recursive`
    reads them (level k: equality rows ``eq_off[k]:eq_off[k + 1]``, inequality rows
    ``in_off[k]:in_off[k + 1]``), then the minimum-norm level.

    Returns:
        (code: :data:`SOLVED` or :data:`HANDED_OVER`; qdot (n,) clipped to the bounds;
        ``figures`` (K, 7) per level: rows, rank, σ_min, iterations, equality residual,
        inequality slack, rows within ``active_tolerance`` of a bound; joints at a bound
        (n,); the finite bounds and the bounds qdot is at, (2,); and what each slot (K
        levels, then the minimum-norm level) remembers for the next tick's warm start:
        ``remembered`` (K + 1,), ``memory_q`` (K + 1, n), the levels' slacks (stacked like
        the inequality rows) and the binding carried rows' ids, stacked, slot s at
        ``id_off[s]:id_off[s + 1]``). Only ``code`` means anything when it is
        :data:`HANDED_OVER`.
    """
    n = lower.shape[0]
    n_levels = eq_off.shape[0] - 1
    figures = np.zeros((n_levels, 7))
    remembered = np.zeros(n_levels + 1, dtype=np.bool_)
    memory_q = np.zeros((n_levels + 1, n))
    memory_slack = np.zeros(in_c.shape[0])
    id_off = np.zeros(n_levels + 2, dtype=np.int64)
    saturated = np.zeros(n, dtype=np.bool_)
    bound_counts = np.zeros(2, dtype=np.int64)
    qdot = np.zeros(n)
    code, ids = _run(eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, lower, upper,
                     tolerance, rank_tolerance, active_tolerance, dual_tolerance, qdot, figures,
                     saturated, remembered, memory_q, memory_slack, id_off, bound_counts)
    return (code, qdot, figures, saturated, bound_counts, remembered, memory_q, memory_slack,
            ids, id_off)


@njit(cache=True)
def _run(eq_a: np.ndarray, eq_b: np.ndarray, eq_w: np.ndarray, eq_off: np.ndarray,
         in_c: np.ndarray, in_lo: np.ndarray, in_hi: np.ndarray, in_off: np.ndarray,
         lower: np.ndarray, upper: np.ndarray, tolerance: float, rank_tolerance: float,
         active_tolerance: float, dual_tolerance: float, qdot: np.ndarray, figures: np.ndarray,
         saturated: np.ndarray, remembered: np.ndarray, memory_q: np.ndarray,
         memory_slack: np.ndarray, id_off: np.ndarray, bound_counts: np.ndarray
         ) -> tuple[int, np.ndarray]:
    """:func:`hqp_cascade`'s body, filling its outputs: (code, the binding ids)."""
    n = lower.shape[0]
    n_levels = eq_off.shape[0] - 1
    id_parts = np.zeros(0, dtype=np.int64)
    for i in range(n):  # the solver's input checks, and inconsistent bounds: Python's
        if not (lower[i] < np.inf and upper[i] > -np.inf and lower[i] <= upper[i]):
            return HANDED_OVER, id_parts
    for k in range(n_levels):
        e0, e1, i0, i1 = eq_off[k], eq_off[k + 1], in_off[k], in_off[k + 1]
        code, _, kept = check_level_rows(eq_a[e0:e1], eq_b[e0:e1], eq_w[e0:e1], in_c[i0:i1],
                                         in_lo[i0:i1], in_hi[i0:i1])
        if code != 0 or not kept:
            return HANDED_OVER, id_parts
    # True, as a value typed bool: the two calls of the active set with the constants
    # True and False would each compile a version of their own (5-7 s of a cold start)
    unit_objective = n >= 0
    n_bounded = 0
    for i in range(n):
        n_bounded += lower[i] > -np.inf or upper[i] < np.inf
    bounded = np.empty(n_bounded, dtype=np.int64)
    j = 0
    for i in range(n):
        if lower[i] > -np.inf or upper[i] < np.inf:
            bounded[j] = i
            j += 1
    lower_b, upper_b = lower[bounded], upper[bounded]
    x = np.zeros(n)
    # R's rows (at most n; room for rounding) and the kept rows: only basis[:r] and the
    # kept [:nk] are read, so neither is zeroed (50 KB at 50 joints, most of L1)
    basis = np.empty((2 * n + in_c.shape[0], n))
    r = 0
    kept_matrix = np.empty((in_c.shape[0], n))
    kept_lower = np.empty(in_c.shape[0])
    kept_upper = np.empty(in_c.shape[0])
    kept_scale = np.empty(in_c.shape[0])
    nk = 0
    for k in range(n_levels + 1):
        id_off[k + 1] = id_off[k]
        if k == n_levels:  # the minimum-norm level
            candidate = basis[:r].T @ (basis[:r] @ x) if r else np.zeros(n)
            if keeps_rows(candidate, lower, upper, kept_matrix[:nk], kept_lower[:nk],
                          kept_upper[:nk], tolerance):
                x = candidate
                remembered[k], memory_q[k] = True, x
                break
            z_basis = complement_basis(np.ascontiguousarray(basis[:r]))
            nz = z_basis.shape[1]
            if nz == 0:
                break
            gradient = z_basis.T @ x
            c_matrix, c_low, c_high, c_ids = carried_rows(
                z_basis, x, bounded, lower_b, upper_b, kept_matrix[:nk], kept_lower[:nk],
                kept_upper[:nk], kept_scale[:nk], r == 0)
            kc = c_ids.shape[0]
            y, _, duals, _, settled = least_squares_active_set(
                np.eye(nz), -gradient, np.ascontiguousarray(c_matrix), c_low, c_high,
                np.zeros(nz), tolerance, 4 * (kc + nz) + 16, unit_objective)
            if not settled:
                return HANDED_OVER, id_parts
            x = x + z_basis @ y
            remembered[k], memory_q[k] = True, x
            ids = _binding_ids(c_matrix, c_low, c_high, c_ids, duals, y, active_tolerance)
            id_parts = np.concatenate((id_parts, ids))
            id_off[k + 1] += ids.shape[0]
            break
        e0, e1, i0, i1 = eq_off[k], eq_off[k + 1], in_off[k], in_off[k + 1]
        m, p = e1 - e0, i1 - i0
        figures[k, 0] = m + p
        if m + p == 0:
            continue
        a, b = np.ascontiguousarray(eq_a[e0:e1]), eq_b[e0:e1]
        c, lo, up = np.ascontiguousarray(in_c[i0:i1]), in_lo[i0:i1], in_hi[i0:i1]
        rank, sigma_min = 0, 0.0
        new_rows = np.zeros((0, n))
        step = np.zeros(n)
        if m:  # the projected equality rows A P, rank-revealed: the closed-form step
            projected = a - (a @ basis[:r].T) @ basis[:r] if r else a.copy()
            u_svd, s_svd, vt_svd = thin_svd(np.ascontiguousarray(projected))
            sigma_min = s_svd[s_svd.shape[0] - 1]
            threshold = rank_tolerance * max(1.0, float(np.linalg.norm(a)))
            for i in range(s_svd.shape[0]):
                rank += s_svd[i] > threshold
            new_rows = np.ascontiguousarray(vt_svd[:rank])
            coefficients = (np.ascontiguousarray(u_svd[:, :rank]).T @ (b - a @ x)) / s_svd[:rank]
            step = new_rows.T @ coefficients
        candidate = x + step
        iterations = 0
        frozen = np.zeros((0, n))
        ok = keeps_rows(candidate, lower, upper, kept_matrix[:nk], kept_lower[:nk],
                        kept_upper[:nk], tolerance)
        if ok and p:
            ok = keeps_rows(candidate, np.full(n, -np.inf), np.full(n, np.inf), c, lo, up,
                            tolerance)
        if ok:
            q, slack = candidate, np.zeros(p)
            remembered[k], memory_q[k] = True, q
        else:  # the level's least squares in (z, w) by the active set
            z_basis = complement_basis(np.ascontiguousarray(basis[:r]))
            nz = z_basis.shape[1]
            if nz == 0:  # the levels above fix qdot
                q, slack = x, np.zeros(p)
                remembered[k], memory_q[k] = True, q
            else:
                if m + p > ACTIVE_SET_ROWS:
                    return HANDED_OVER, id_parts
                nvar = nz + p
                az = a @ z_basis
                own_matrix = np.zeros((p, nvar))  # C Z z + w
                if p:
                    own_matrix[:, :nz] = c @ z_basis
                values = c @ x
                own_low, own_high = lo - values, up - values
                g = np.zeros((m + p, nvar))
                g[:m, :nz] = az
                rhs = np.zeros(m + p)
                rhs[:m] = b - a @ x
                start = np.zeros(nvar)
                for i in range(p):
                    own_matrix[i, nz + i] = 1.0
                    g[m + i, nz + i] = 1.0
                    start[nz + i] = min(max(0.0, own_low[i]), own_high[i])
                c_matrix, c_low, c_high, c_ids = carried_rows(
                    z_basis, x, bounded, lower_b, upper_b, kept_matrix[:nk], kept_lower[:nk],
                    kept_upper[:nk], kept_scale[:nk], r == 0)
                kc = c_ids.shape[0]
                rows = np.zeros((kc + p, nvar))
                rows[:kc, :nz] = c_matrix
                rows[kc:] = own_matrix
                all_low = np.concatenate((c_low, own_low))
                all_high = np.concatenate((c_high, own_high))
                y, _, duals, used, settled = least_squares_active_set(
                    g, rhs, rows, all_low, all_high, start, tolerance,
                    4 * (kc + p + nvar) + 16, not unit_objective)
                if not settled:
                    return HANDED_OVER, id_parts
                iterations = used
                q = x + z_basis @ y[:nz]
                slack = y[nz:].copy()
                remembered[k], memory_q[k] = True, q
                ids = _binding_ids(c_matrix, c_low, c_high, c_ids, duals, y[:nz],
                                   active_tolerance)
                id_parts = np.concatenate((id_parts, ids))
                id_off[k + 1] += ids.shape[0]
                # rows that bind with a strong multiplier are frozen for the levels below
                scale = 1.0
                for i in range(kc + p):
                    scale = max(scale, abs(duals[i]))
                count = 0
                picked = np.zeros(kc + p, dtype=np.bool_)
                for i in range(kc + p):
                    if abs(duals[i]) <= dual_tolerance * scale:
                        continue
                    value = _dot(rows[i], y)
                    if ((duals[i] > 0 and value >= all_high[i] - tolerance)
                            or (duals[i] < 0 and value <= all_low[i] + tolerance)):
                        picked[i] = True
                        count += 1
                frozen = np.zeros((count, n))
                f = 0
                for i in range(kc + p):
                    if not picked[i]:
                        continue
                    if i >= kc:
                        frozen[f] = c[i - kc]
                    elif c_ids[i] < n:
                        frozen[f, c_ids[i]] = 1.0
                    else:
                        frozen[f] = kept_matrix[c_ids[i] - n]
                    f += 1
        for i in range(p):
            memory_slack[i0 + i] = slack[i]
        if r + rank > basis.shape[0]:
            return HANDED_OVER, id_parts
        for i in range(rank):
            basis[r] = new_rows[i]
            r += 1
        if p:  # violated rows keep their violation below, as equalities; the rest are kept
            values = c @ q
            pinned = 0
            for i in range(p):
                violation = max(max(lo[i] - values[i], values[i] - up[i]), 0.0)
                if violation > tolerance:
                    pinned += 1
                    continue
                kept_matrix[nk] = c[i]
                kept_lower[nk], kept_upper[nk] = lo[i] - violation, up[i] + violation
                kept_scale[nk] = max(math.sqrt(_dot(c[i], c[i])), 1.0)
                nk += 1
            if pinned:
                extra = np.zeros((frozen.shape[0] + pinned, n))
                extra[:frozen.shape[0]] = frozen
                f = frozen.shape[0]
                for i in range(p):
                    if max(max(lo[i] - values[i], values[i] - up[i]), 0.0) > tolerance:
                        extra[f] = c[i]
                        f += 1
                frozen = extra
        r = _eliminate(frozen, basis, r, rank_tolerance)
        if r < 0:
            return HANDED_OVER, id_parts
        x = q
        figures[k, 1], figures[k, 2], figures[k, 3] = rank, sigma_min, iterations
    for i in range(n):
        qdot[i] = min(max(x[i], lower[i]), upper[i])
        at_lower = qdot[i] <= lower[i] + active_tolerance
        at_upper = qdot[i] >= upper[i] - active_tolerance
        saturated[i] = at_lower or at_upper
        bound_counts[0] += (lower[i] > -np.inf) + (upper[i] < np.inf)
        bound_counts[1] += at_lower + at_upper
    for k in range(n_levels):
        e0, e1, i0, i1 = eq_off[k], eq_off[k + 1], in_off[k], in_off[k + 1]
        if e1 - e0 + i1 - i0 == 0:
            continue
        residual, gap, active = row_figures(eq_a[e0:e1], eq_b[e0:e1], in_c[i0:i1],
                                            in_lo[i0:i1], in_hi[i0:i1], qdot, active_tolerance)
        figures[k, 4], figures[k, 5], figures[k, 6] = residual, gap, active
    return SOLVED, id_parts


@njit(cache=True)
def hqp_tick(q: np.ndarray, lower_limit: np.ndarray, upper_limit: np.ndarray,
             middle: np.ndarray, band: np.ndarray, limited: np.ndarray, locked: np.ndarray,
             max_velocity: float, dt: float, limit_gain: float, smooth: bool,
             near_obs: np.ndarray, near_links: np.ndarray, point_index: np.ndarray,
             pair_points: np.ndarray, pair_normals: np.ndarray, pair_clearance: np.ndarray,
             clearance: np.ndarray, critical_link: np.ndarray, link_point: np.ndarray,
             normal: np.ndarray, joint_jacobian: np.ndarray, support: np.ndarray,
             critical: np.ndarray, influence: np.ndarray, safety: np.ndarray,
             obstacle_gain: float, damper_gain: float, tip_support: np.ndarray,
             axes: np.ndarray, tip: np.ndarray, target_position: np.ndarray,
             target_velocity: np.ndarray, pose_gain: float, tolerance: float,
             rank_tolerance: float, active_tolerance: float, dual_tolerance: float,
             out_qdot: np.ndarray, out_bounds: np.ndarray, out_alpha: np.ndarray,
             out_saturated: np.ndarray, out_near_clear: np.ndarray,
             out_near_j: np.ndarray):  # type: ignore[no-untyped-def]
    """The solve of one ``hqp`` tick with the default tasks, in one call:
    :func:`hyperik_pin._kernels.joint_bounds`, :func:`hyperik_pin._kernels.stack_rows`
    (the near pairs' dampers, the tip), :func:`hqp_cascade`, and
    :func:`hyperik_pin._kernels.closing_in` on the result.

    Into the caller's arrays (a returned array costs about a microsecond): ``out_qdot``
    (n,); ``out_bounds`` (3, n), the bounds' lower, upper and activation; ``out_alpha``
    (O,), each obstacle's activation; ``out_saturated`` (n,), the joints at a bound;
    ``out_near_clear`` and ``out_near_j``, of which the first m rows are the m near pairs'
    clearance and J_d.

    Returns:
        (code, then :func:`hqp_cascade`'s figures, bound counts and memory (remembered,
        memory_q, memory_slack, ids, id_off; the controller keeps them across ticks), the
        inequality offsets, and the check). When ``code`` is :data:`HANDED_OVER` only the
        bounds, the activations and the near pairs mean anything.
    """
    bounds = joint_bounds(q, lower_limit, upper_limit, middle, band, limited, locked,
                          max_velocity, dt, limit_gain, smooth)
    (eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, near_clear, near_j,
     alpha) = stack_rows(near_obs, near_links, point_index, pair_points, pair_normals,
                         pair_clearance, clearance, critical_link, link_point, normal,
                         joint_jacobian, support, critical, influence, safety, obstacle_gain,
                         damper_gain, False, True, tip_support, axes, tip, target_position,
                         target_velocity, pose_gain)
    (code, qdot, figures, saturated, bound_counts, remembered, memory_q, memory_slack, ids,
     id_off) = hqp_cascade(eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, bounds[0],
                           bounds[1], tolerance, rank_tolerance, active_tolerance,
                           dual_tolerance)
    infeasible = code == SOLVED and closing_in(near_clear, near_j, near_obs, critical, qdot,
                                               dt)
    hand_out(qdot, bounds, alpha, saturated, near_clear, near_j, out_qdot, out_bounds,
             out_alpha, out_saturated, out_near_clear, out_near_j)
    return (code, figures, bound_counts, remembered, memory_q, memory_slack, ids, id_off,
            in_off, infeasible)
