r"""Compiled kernels of the control tick (numba, compiled on first use and cached on disk).

Each kernel replaces a run of small numpy calls whose cost on a control tick is their
per-call overhead, not their arithmetic: a loop written out once, in machine code, over
the pairs or rows it touches. They are plain functions of arrays; the classes that call
them (:class:`hyperik_pin.obstacles.DistanceEngine`,
:class:`hyperik_pin.solvers.recursive.RecursiveSolver`) keep the meaning, the checks and
the documentation, and the tests compare them with straightforward numpy references.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

#: Squared segment length below which a link counts as a point [m²].
_EPS = 1e-12


@njit(cache=True, inline="always")
def _offset(cx: float, cy: float, cz: float, a: np.ndarray, v: np.ndarray, inv_vv: np.ndarray,
            i: int) -> tuple[float, float, float]:
    """Closest point of segment i to the centre c, minus c: a + t v - c, t clamped to [0, 1].
    ``a`` and ``v`` are (3, L): one contiguous row per coordinate, which lets the loop over
    the links vectorise."""
    wx, wy, wz = cx - a[0, i], cy - a[1, i], cz - a[2, i]
    t = (wx * v[0, i] + wy * v[1, i] + wz * v[2, i]) * inv_vv[i]
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    return t * v[0, i] - wx, t * v[1, i] - wy, t * v[2, i] - wz


@njit(cache=True, inline="always")
def _pair_points(s: int, i: int, m: int, centers: np.ndarray, radii: np.ndarray,
                 link_radius: np.ndarray, a: np.ndarray, v: np.ndarray, inv_vv: np.ndarray,
                 rows: np.ndarray, links: np.ndarray, normals: np.ndarray,
                 link_points: np.ndarray, sphere_points: np.ndarray) -> None:
    """Pair (s, i)'s row m of the per-pair arrays: its normal and critical points."""
    ox, oy, oz = _offset(centers[s, 0], centers[s, 1], centers[s, 2], a, v, inv_vv, i)
    norm = math.sqrt(ox * ox + oy * oy + oz * oz)
    if norm > 1e-12:
        nx, ny, nz = ox / norm, oy / norm, oz / norm
    else:
        nx, ny, nz = 0.0, 0.0, 1.0
    rows[m], links[m] = s, i
    normals[m, 0], normals[m, 1], normals[m, 2] = nx, ny, nz
    r = link_radius[i]
    link_points[m, 0] = centers[s, 0] + ox - r * nx
    link_points[m, 1] = centers[s, 1] + oy - r * ny
    link_points[m, 2] = centers[s, 2] + oz - r * nz
    big_r = radii[s]
    sphere_points[m, 0] = centers[s, 0] + big_r * nx
    sphere_points[m, 1] = centers[s, 1] + big_r * ny
    sphere_points[m, 2] = centers[s, 2] + big_r * nz


@njit(cache=True)
def _sphere_pairs_into(centers: np.ndarray, radii: np.ndarray, link_radius: np.ndarray,
                       starts: np.ndarray, ends: np.ndarray, excluded: np.ndarray,
                       influence: np.ndarray, closed: np.ndarray, clear: np.ndarray,
                       rows: np.ndarray, links: np.ndarray, normals: np.ndarray,
                       link_points: np.ndarray, sphere_points: np.ndarray, near: np.ndarray,
                       index: np.ndarray, critical: np.ndarray, any_excluded: bool) -> int:
    """:func:`sphere_pairs` into the caller's arrays: returns m, the pairs with points.
    The per-pair arrays (``rows``, ``links``, ``normals``, ``link_points``,
    ``sphere_points``) hold the first of them up to their length; ``index`` names rows
    past it too (m larger than that length: the caller makes room and calls again).
    ``any_excluded`` False: no pair of ``excluded`` is set (the scans then skip it)."""
    n_s, n_l = centers.shape[0], starts.shape[0]
    room = normals.shape[0]
    a = np.empty((3, n_l))
    v = np.empty((3, n_l))
    inv_vv = np.empty(n_l)
    for i in range(n_l):
        for c in range(3):
            a[c, i] = starts[i, c]
            v[c, i] = ends[i, c] - starts[i, c]
        inv_vv[i] = 1.0 / max(v[0, i] ** 2 + v[1, i] ** 2 + v[2, i] ** 2, _EPS)
    for s in range(n_s):
        cx, cy, cz = centers[s, 0], centers[s, 1], centers[s, 2]
        big_r = radii[s]
        for i in range(n_l):
            ox, oy, oz = _offset(cx, cy, cz, a, v, inv_vv, i)
            clear[s, i] = math.sqrt(ox * ox + oy * oy + oz * oz) - big_r - link_radius[i]
    near[:] = False
    index[:] = -1
    critical[:] = -1
    m = 0
    for s in range(n_s):
        if not closed[s] or n_l == 0:
            continue
        if any_excluded:
            lowest = math.inf
            j = 0  # the critical link as critical_pairs picks it (excluded pairs count as inf)
            first = math.inf if excluded[s, 0] else clear[s, 0]
            nan_seen = False
            for i in range(n_l):
                d = math.inf if excluded[s, i] else clear[s, i]
                if d < lowest:
                    lowest = d
                if not nan_seen:
                    if math.isnan(d):
                        j, nan_seen = i, True
                    elif d < first:
                        j, first = i, d
        else:
            # the row's minimum without NaN, in four independent chains (a float minimum
            # does not vectorise without fast-math), and whether a NaN is in it
            l0 = l1 = l2 = l3 = math.inf
            nan_seen = False
            i = 0
            while i + 4 <= n_l:
                d0, d1, d2, d3 = clear[s, i], clear[s, i + 1], clear[s, i + 2], clear[s, i + 3]
                l0 = d0 if d0 < l0 else l0
                l1 = d1 if d1 < l1 else l1
                l2 = d2 if d2 < l2 else l2
                l3 = d3 if d3 < l3 else l3
                nan_seen |= (d0 != d0) | (d1 != d1) | (d2 != d2) | (d3 != d3)
                i += 4
            while i < n_l:
                d0 = clear[s, i]
                l0 = d0 if d0 < l0 else l0
                nan_seen |= d0 != d0
                i += 1
            lowest = min(min(l0, l1), min(l2, l3))
            j = 0  # the first NaN, else the first minimum
            if nan_seen:
                while not math.isnan(clear[s, j]):
                    j += 1
            else:
                while j < n_l - 1 and clear[s, j] != lowest:
                    j += 1
        critical[s] = j
        infl = influence[s]
        if not (any_excluded or nan_seen or lowest < infl):
            # a far sphere's pairs with points are its minimum's ties: j, the first of
            # them, and any equal one after it (none if the minimum is inf)
            for i in range(j, n_l if lowest < math.inf else j):
                if clear[s, i] <= lowest:
                    index[s, i] = m
                    if m < room:
                        _pair_points(s, i, m, centers, radii, link_radius, a, v, inv_vv,
                                     rows, links, normals, link_points, sphere_points)
                    m += 1
            continue
        for i in range(n_l):
            d = clear[s, i]
            if excluded[s, i] or not (d < infl or (d <= lowest and d < math.inf)):
                continue
            near[s, i] = d < infl
            index[s, i] = m
            if m < room:  # else no room: counted only
                _pair_points(s, i, m, centers, radii, link_radius, a, v, inv_vv, rows, links,
                             normals, link_points, sphere_points)
            m += 1
    return m


@njit(cache=True)
def sphere_pairs(centers: np.ndarray, radii: np.ndarray, link_radius: np.ndarray,
                 starts: np.ndarray, ends: np.ndarray, excluded: np.ndarray,
                 influence: np.ndarray, closed: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                            np.ndarray, np.ndarray, np.ndarray]:
    """Clearance of every (sphere, capsule link) pair and the critical points of the pairs
    that need them.

    Args:
        centers, radii: The S spheres, shapes (S, 3), (S,) [m].
        link_radius: The L links' radii, shape (L,) [m].
        starts, ends: The links' axis segments, shapes (L, 3) [m].
        excluded: Pairs that never count, shape (S, L) (their clearance is still formed).
        influence: Each sphere's influence distance d_i, shape (S,) [m].
        closed: Spheres whose points are wanted, shape (S,).

    Returns:
        ``clear`` (S, L): :math:`|c - a - t v| - R - r` with :math:`t` the clamped
        projection of the centre on the segment; and, for the pairs of ``closed`` spheres
        that are not excluded and lie within d_i or at their sphere's minimum (ties
        included), in row-major order: sphere row, link, unit normal (from the sphere to
        the link; +z for a centre on the axis), link point and sphere point, shapes (m,),
        (m,), (m, 3), (m, 3), (m, 3); then ``near`` (S, L), the pairs of ``closed``
        spheres within d_i that are not excluded, and ``index`` (S, L), each pair's row in
        those outputs (-1: no points); then each closed sphere's critical link as
        :func:`critical_pairs` picks it, its first nearest (-1 for the others).
    """
    n_s, n_l = centers.shape[0], starts.shape[0]
    # outputs at capacity S·L, returned as views of their first m rows: measured, a
    # counting pass to allocate exactly m costs more (3 µs of 36 at 100 x 50) than it saves
    clear = np.empty((n_s, n_l))
    rows = np.empty(n_s * n_l, dtype=np.int64)
    links = np.empty(n_s * n_l, dtype=np.int64)
    normals = np.empty((n_s * n_l, 3))
    link_points = np.empty((n_s * n_l, 3))
    sphere_points = np.empty((n_s * n_l, 3))
    near = np.empty((n_s, n_l), dtype=np.bool_)
    index = np.empty((n_s, n_l), dtype=np.int64)
    critical = np.empty(n_s, dtype=np.int64)
    m = _sphere_pairs_into(centers, radii, link_radius, starts, ends, excluded, influence,
                           closed, clear, rows, links, normals, link_points, sphere_points,
                           near, index, critical, bool(excluded.any()))
    return (clear, rows[:m], links[:m], normals[:m], link_points[:m], sphere_points[:m], near,
            index, critical)


@njit(cache=True)
def sphere_state(centers: np.ndarray, radii: np.ndarray, link_radius: np.ndarray,
                 starts: np.ndarray, ends: np.ndarray, excluded: np.ndarray,
                 influence: np.ndarray, any_excluded: bool, clear: np.ndarray,
                 normals: np.ndarray, link_points: np.ndarray, sphere_points: np.ndarray,
                 near: np.ndarray, index: np.ndarray, critical: np.ndarray,
                 near_obs: np.ndarray, near_links: np.ndarray, best: np.ndarray,
                 link: np.ndarray, p_link: np.ndarray, p_obs: np.ndarray, normal: np.ndarray,
                 now: np.ndarray, guard: np.ndarray) -> tuple[int, int, bool]:
    """A world of spheres only (every one closed-form, in the engine's order): the pair
    table of :func:`sphere_pairs` with the excluded pairs at ``inf``, the near pairs listed
    (row-major) and every sphere's critical pair gathered (:func:`critical_points`), in one
    call (``DistanceEngine.state``).

    The outputs are the caller's arrays (a compiled function's returned arrays cost about
    as much each as the whole pair scan of a small world): ``clear``, ``near``, ``index``
    (S, L); ``normals``, ``link_points``, ``sphere_points`` (C, 3), of which the first m
    rows are the pairs'; ``critical`` (S,), the critical link hint; ``near_obs``,
    ``near_links`` (C,), of which the first m_near are the near pairs; per sphere,
    ``best`` (S,) its clearance, ``link`` (S,) its critical link, ``p_link``, ``p_obs``,
    ``normal`` (S, 3) its pair. With ``now`` (S, L) and ``guard`` (S,) not empty, the
    step check's test (:func:`any_below_floor`) of the new table against ``now``.
    Returns (m, m_near, below). C, the per-pair capacity, may be below S·L: when m > C
    the call stops after the pair scan (``clear`` without the excluded pairs at ``inf``,
    ``index`` with rows past C, nothing else formed, m_near 0 and below False), and the
    caller discards these arrays and calls again with room for m pairs.
    """
    closed = np.ones(centers.shape[0], dtype=np.bool_)
    rows = np.empty(normals.shape[0], dtype=np.int64)
    links = np.empty(normals.shape[0], dtype=np.int64)
    m = _sphere_pairs_into(centers, radii, link_radius, starts, ends, excluded, influence,
                           closed, clear, rows, links, normals, link_points, sphere_points,
                           near, index, critical, any_excluded)
    if m > normals.shape[0]:
        return m, 0, False  # the pairs do not fit: nothing else is formed
    if any_excluded:
        for k in range(clear.shape[0]):
            for i in range(clear.shape[1]):
                if excluded[k, i]:
                    clear[k, i] = np.inf
    j = 0
    for r in range(m):
        if near[rows[r], links[r]]:
            near_obs[j], near_links[j] = rows[r], links[r]
            j += 1
    _critical_points_into(critical, clear, index, link_points, sphere_points, normals, best,
                          link, p_link, p_obs, normal)
    below = guard.shape[0] > 0 and any_below_floor(clear, now, guard)
    return m, j, below


@njit(cache=True)
def any_below_floor(landed: np.ndarray, now: np.ndarray, guard: np.ndarray) -> bool:
    """Does any pair land below ``min(now, guard) - 1e-12``? ``landed`` and ``now`` (O, L)
    [m], ``guard`` (O,) [m]: the step check's test (``Controller._check_step``), without
    forming the floor table."""
    for k in range(landed.shape[0]):
        g = guard[k]
        hit = False  # the row without an early exit: it vectorises
        for i in range(landed.shape[1]):
            floor = now[k, i]
            floor = g if g < floor else floor  # np.minimum: a NaN clearance, never failed
            hit |= landed[k, i] < floor - 1e-12
        if hit:
            return True
    return False


@njit(cache=True)
def all_finite(x: np.ndarray) -> bool:
    """``np.isfinite(x).all()`` of a 1-D array, without the temporary."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def both_finite(x: np.ndarray, y: np.ndarray) -> bool:
    """:func:`all_finite` of two 1-D arrays, in one call."""
    return all_finite(x) and all_finite(y)


@njit(cache=True, inline="always")
def _euler_into(q: np.ndarray, qdot: np.ndarray, dt: float, lower: np.ndarray,
                upper: np.ndarray, out: np.ndarray) -> None:
    """:func:`euler_step` into ``out`` (n,); every array of one length, else ValueError."""
    n = q.shape[0]
    if not qdot.shape[0] == lower.shape[0] == upper.shape[0] == out.shape[0] == n:
        raise ValueError("euler step: q, qdot, lower, upper and the output must have one length")
    for i in range(n):
        x = q[i] + qdot[i] * dt
        # a joint already past a limit (a measured q) may stay past it, never go further
        low = q[i] if q[i] < lower[i] else lower[i]
        high = q[i] if q[i] > upper[i] else upper[i]
        if not x >= low:  # np.maximum: NaN wins
            x = low if not math.isnan(x) else x
        if not x <= high:
            x = high if not math.isnan(x) else x
        out[i] = x


@njit(cache=True)
def euler_step(q: np.ndarray, qdot: np.ndarray, dt: float, lower: np.ndarray,
               upper: np.ndarray) -> np.ndarray:
    """``q + qdot dt`` of (n,) vectors clipped to the limits, ``np.minimum(np.maximum(q +
    qdot dt, min(lower, q)), max(upper, q))``: a joint past a limit (a measured ``q``)
    is not moved onto it, only kept from going further past (a NaN stays NaN, as with
    numpy)."""
    out = np.empty(q.shape[0])
    _euler_into(q, qdot, dt, lower, upper, out)
    return out


@njit(cache=True)
def checked_euler_step(q: np.ndarray, qdot: np.ndarray, dt: float, lower: np.ndarray,
                       upper: np.ndarray) -> np.ndarray:
    """:func:`euler_step` of a finite ``q`` and ``qdot`` (``Controller.integrate``); a
    non-finite entry of either raises ValueError (a pass of n compares after the step)."""
    out = np.empty(q.shape[0])
    _euler_into(q, qdot, dt, lower, upper, out)
    for i in range(out.shape[0]):  # the inputs: an infinite rate would be clipped finite
        if not (math.isfinite(q[i]) and math.isfinite(qdot[i])):
            raise ValueError("euler step: q and qdot must be finite")
    return out


@njit(cache=True)
def same_values(x: np.ndarray, y: np.ndarray) -> bool:
    """``(x == y).all()`` of two 1-D arrays of one length (a NaN equals nothing)."""
    for i in range(x.shape[0]):
        if not x[i] == y[i]:
            return False
    return True


@njit(cache=True)
def past_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """Is a joint of ``q`` (n,) below ``lower`` or above ``upper`` (n,, ``±inf``: none)?"""
    for i in range(q.shape[0]):
        if q[i] < lower[i] or q[i] > upper[i]:
            return True
    return False


#: :func:`measured_state` codes: the measured q is not finite; it is finite; it is finite
#: and the posture the last step landed on.
Q_NOT_FINITE, Q_FINITE, Q_LANDED = 0, 1, 2


@njit(cache=True)
def measured_state(q: np.ndarray, landed: np.ndarray) -> int:
    """``Controller._measure``'s two tests of a measured ``q`` (n,), in one call: is it
    finite (:func:`all_finite`), and is it ``landed`` (:func:`same_values`; an empty
    ``landed``: no landing to compare with). A ``Q_*`` code."""
    if not all_finite(q):
        return Q_NOT_FINITE
    if landed.shape[0] == q.shape[0] and same_values(q, landed):
        return Q_LANDED
    return Q_FINITE


@njit(cache=True)
def axes_distance(x: np.ndarray, y: np.ndarray, axes: np.ndarray) -> float:
    """``|x[axes] - y[axes]|`` of two vectors."""
    total = 0.0
    for axis in axes:
        total += (x[axis] - y[axis]) ** 2
    return math.sqrt(total)


# ------------------------------------------------------------------ recursive solve
#: Singular values below this are zero whatever the matrix's scale: task matrices are
#: O(1) and projected ones are noise below it (a relative tolerance alone inverts noise).
ABSOLUTE_RANK_TOLERANCE = 1e-10
#: Relative rank tolerance of the damped and the truncated inverses.
RANK_TOLERANCE = 1e-7


# Matrix products below go through two numba signatures only, C-contiguous matrix @ matrix
# and matrix @ vector; transposed products, outer products and dot products are written
# as loops. Every distinct product signature costs numba seconds of compilation on first
# use (np.outer alone about 6 s).
@njit(cache=True)
def _dot(x: np.ndarray, y: np.ndarray) -> float:
    total = 0.0
    for i in range(x.shape[0]):
        total += x[i] * y[i]
    return total


@njit(cache=True)
def _dots_into(rows: np.ndarray, x: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[i] = _dot(rows[i], x)`` for every row of ``rows`` (p, n), to the bit (each row
    summed in order), four rows at a time: one sum in order is a chain of dependent
    additions (about four cycles each), four are independent. On the latency
    benchmark's captured 200-joint, 100-sphere solves (90-120 damper rows), used for the
    inequality rows' rates and the residuals, new / old 0.741 (91 against 123 µs)."""
    p, n = rows.shape
    i = 0
    while i + 4 <= p:
        t0 = t1 = t2 = t3 = 0.0
        for c in range(n):
            xc = x[c]
            t0 += rows[i, c] * xc
            t1 += rows[i + 1, c] * xc
            t2 += rows[i + 2, c] * xc
            t3 += rows[i + 3, c] * xc
        out[i], out[i + 1], out[i + 2], out[i + 3] = t0, t1, t2, t3
        i += 4
    while i < p:
        total = 0.0
        for c in range(n):
            total += rows[i, c] * x[c]
        out[i] = total
        i += 1
    return out


@njit(cache=True)
def _norms_into(rows: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[i] = _dot(rows[i], rows[i])`` for every row of ``rows`` (p, n), to the bit,
    four rows at a time (:func:`_dots_into`)."""
    p, n = rows.shape
    i = 0
    while i + 4 <= p:
        t0 = t1 = t2 = t3 = 0.0
        for c in range(n):
            x0, x1, x2, x3 = rows[i, c], rows[i + 1, c], rows[i + 2, c], rows[i + 3, c]
            t0 += x0 * x0
            t1 += x1 * x1
            t2 += x2 * x2
            t3 += x3 * x3
        out[i], out[i + 1], out[i + 2], out[i + 3] = t0, t1, t2, t3
        i += 4
    while i < p:
        total = 0.0
        for c in range(n):
            total += rows[i, c] * rows[i, c]
        out[i] = total
        i += 1
    return out


@njit(cache=True, fastmath={"reassoc"})
def _free_dot(x: np.ndarray, y: np.ndarray) -> float:
    """:func:`_dot` summed in whatever order the compiler likes (reassociation only: NaN and
    inf propagate as in ``_dot``). A sum in order is a chain of dependent additions that
    does not vectorise; this one does, 2.5x faster at 50 entries (the Gram matrix of
    12 x 50 rows: 1.4 against 3.6 µs). Its last bits differ from ``_dot``'s."""
    total = 0.0
    for i in range(x.shape[0]):
        total += x[i] * y[i]
    return total


#: Products of at most this many multiply-adds are plain loops (:func:`_mm`); larger ones
#: go to BLAS. Measured on these machines: (3 x 13)(13 x 13) 0.28 against 0.48 µs,
#: (1 x 13)(13 x 13) 0.12 against 0.31 µs; (12 x 50)(50 x 50) 8.7 against 5.0 µs.
SMALL_PRODUCT = 4096


@njit(cache=True)
def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` of 2-D arrays: loops when small (:data:`SMALL_PRODUCT`), else BLAS."""
    m, k = a.shape
    p = b.shape[1]
    if m * k * p > SMALL_PRODUCT:
        return np.ascontiguousarray(a) @ np.ascontiguousarray(b)
    out = np.zeros((m, p))
    for i in range(m):
        for r in range(k):
            x = a[i, r]  # no skip of zeros: 0 * inf must stay NaN, as in BLAS
            for j in range(p):
                out[i, j] += x * b[r, j]
    return out


@njit(cache=True)
def _mv(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` of a 2-D and a 1-D array: loops when small, else BLAS."""
    m, k = a.shape
    if m * k > SMALL_PRODUCT:
        return np.ascontiguousarray(a) @ np.ascontiguousarray(x)
    out = np.empty(m)
    for i in range(m):
        total = 0.0
        for r in range(k):
            total += a[i, r] * x[r]
        out[i] = total
    return out


@njit(cache=True)
def _at_b(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a.T @ b`` for a (r, n), b (r, p): (n, p)."""
    r, n = a.shape
    out = np.zeros((n, b.shape[1]))
    for k in range(r):
        for i in range(n):
            aki = a[k, i]
            if aki != 0.0:
                for j in range(b.shape[1]):
                    out[i, j] += aki * b[k, j]
    return out


@njit(cache=True)
def _a_bt(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` for a (m, n), b (r, n): (m, r)."""
    out = np.empty((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for k in range(b.shape[0]):
            out[i, k] = _dot(a[i], b[k])
    return out


@njit(cache=True)
def _inverse_from_svd(u: np.ndarray, inv_s: np.ndarray, vt: np.ndarray) -> np.ndarray:
    """``V diag(inv_s) U^T`` for u (m, k), vt (k, n): (n, m)."""
    scaled = np.empty(vt.shape)
    for k in range(vt.shape[0]):
        for j in range(vt.shape[1]):
            scaled[k, j] = vt[k, j] * inv_s[k]
    return _at_b(scaled, np.ascontiguousarray(u.T))


#: Rows up to which the small SVDs are one-sided Jacobi rotations of the rows themselves
#: (no LAPACK call). Measured on these machines (random rows, some graded over 1e-4):
#: rotations take 2.5 against 5.5 µs at 2 x 50 and 5 against 10 at 4 x 50; the rows
#: turned first (:data:`TURNED_ROWS`) take about the same from 3 to 5 rows (graded 4 x
#: 50: 2.9 against 2.8 µs, 5 x 50: 3.8 against 4.1) and half from 6 on (the latency
#: benchmark's 50-joint, 100-sphere obstacle levels, in a compiled loop: 3.9 against 7.5
#: µs at 6 x 50, 4.7 against 11.3 at 7 x 50, 5.7 against 15.5 at 8 x 50).
JACOBI_ROWS = 4
#: Rows up to which larger SVDs (:func:`thin_svd`) are rotations too, of the rows first
#: turned by the eigenvectors of their Gram matrix ``a aᵀ`` (:func:`symmetric_eigen`,
#: m x m). The turned rows are orthogonal but for the Gram matrix's rounding: one sweep
#: of rotations, then one that finds nothing to do, settle them (the plain rows took five
#: to eight). The rotations, not the Gram matrix, give the accuracy: the factors are those
#: of ``a`` itself, to rounding, small singular values included. Measured on these
#: machines against LAPACK's gesdd, in one process (graded rows), new / LAPACK: 0.32 at
#: 9 x 50, 0.34-0.35 at 12 x 50 (the latency benchmark's obstacle level at 50 joints and
#: 100 spheres), 0.39-0.41 at 24 x 50, 0.61-0.63 at 28 x 50, 0.65-0.75 at 40 x 50,
#: 0.69-0.81 at 48 x 50; 0.46-0.49 at 28 x 100, 0.49-0.59 at 40 x 100, 0.71-0.96 at
#: 64 x 100 and 1.02-1.22 at 80 x 100.
TURNED_ROWS = 48


@njit(cache=True, inline="always")
def _row_dot(x: np.ndarray, y: np.ndarray, free: bool) -> float:
    """:func:`_free_dot` if ``free``, else :func:`_dot` (its bits)."""
    return _free_dot(x, y) if free else _dot(x, y)


@njit(cache=True)
def _gram(a: np.ndarray) -> np.ndarray:
    """``a @ a.T`` (m, m) for a (m, n), each entry formed once (:func:`_free_dot`)."""
    m = a.shape[0]
    g = np.empty((m, m))
    for i in range(m):
        for k in range(i + 1):
            g[i, k] = g[k, i] = _free_dot(a[i], a[k])
    return g


#: Iterations of the implicit QL per eigenvalue before :func:`symmetric_eigen` gives up.
QL_ITERATIONS = 60


@njit(cache=True, inline="always")
def _hypot(x: float, y: float) -> float:
    """``sqrt(x² + y²)``, through ``math.hypot`` only where the squares could overflow or
    underflow (libm's hypot, exact to the last bit, costs about a fifth of a 12 x 12
    eigen-solve in its calls; the square root differs from it by an ulp at most)."""
    ax, ay = abs(x), abs(y)
    if max(ax, ay) < 1e150 and min(ax, ay) > 1e-150:
        return math.sqrt(x * x + y * y)
    return math.hypot(x, y)


@njit(cache=True, error_model="numpy")
def symmetric_eigen(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Eigenvalues and eigenvectors of a symmetric ``g`` (n, n), for the small Gram
    matrices of :func:`_jacobi_svd`: (values (n,), unsorted; vectors (n, n), one per
    *row*, ``vectors @ g @ vectors.T`` diagonal; converged).

    Householder reduction to a tridiagonal matrix, then the implicit QL iteration with
    Wilkinson's shift, as EISPACK's ``tred2`` and ``tql2`` (the same steps as JAMA's
    ``EigenvalueDecomposition``). LAPACK's syevd does the same for these sizes but costs
    more in its calling than in its arithmetic here: 14 against 7 µs at 12 x 12, 42
    against 21 at 20 x 20 (measured in one process on these machines). Not converged
    (``QL_ITERATIONS`` per eigenvalue, or a non-finite value or vector): the caller falls
    back."""
    n = g.shape[0]
    v = g.copy()
    d = np.empty(n)
    e = np.zeros(n)
    if n == 0:
        return d, v, True
    for j in range(n):
        d[j] = v[n - 1, j]
    # tred2: v becomes the accumulated reflections, (d, e) the tridiagonal
    for i in range(n - 1, 0, -1):
        scale = 0.0
        h = 0.0
        for k in range(i):
            scale += abs(d[k])
        if scale == 0.0:
            e[i] = d[i - 1]
            for j in range(i):
                d[j] = v[i - 1, j]
                v[i, j] = 0.0
                v[j, i] = 0.0
        else:
            for k in range(i):
                d[k] /= scale
                h += d[k] * d[k]
            f = d[i - 1]
            gg = -math.sqrt(h) if f > 0.0 else math.sqrt(h)
            e[i] = scale * gg
            h -= f * gg
            d[i - 1] = f - gg
            for j in range(i):
                e[j] = 0.0
            for j in range(i):
                f = d[j]
                v[j, i] = f
                gg = e[j] + v[j, j] * f
                for k in range(j + 1, i):
                    gg += v[k, j] * d[k]
                    e[k] += v[k, j] * f
                e[j] = gg
            f = 0.0
            for j in range(i):
                e[j] /= h
                f += e[j] * d[j]
            hh = f / (h + h)
            for j in range(i):
                e[j] -= hh * d[j]
            for j in range(i):
                f = d[j]
                gg = e[j]
                for k in range(j, i):
                    v[k, j] -= f * e[k] + gg * d[k]
                d[j] = v[i - 1, j]
                v[i, j] = 0.0
        d[i] = h
    for i in range(n - 1):
        v[n - 1, i] = v[i, i]
        v[i, i] = 1.0
        h = d[i + 1]
        if h != 0.0:
            for k in range(i + 1):
                d[k] = v[k, i + 1] / h
            for j in range(i + 1):
                gg = 0.0
                for k in range(i + 1):
                    gg += v[k, i + 1] * v[k, j]
                for k in range(i + 1):
                    v[k, j] -= gg * d[k]
        for k in range(i + 1):
            v[k, i + 1] = 0.0
    for j in range(n):
        d[j] = v[n - 1, j]
        v[n - 1, j] = 0.0
    v[n - 1, n - 1] = 1.0
    # tql2, rotating the rows of w = vᵀ (contiguous) rather than the columns of v
    w = np.ascontiguousarray(v.T)
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    f = 0.0
    tst1 = 0.0
    eps = 2.220446049250313e-16
    converged = True
    for low in range(n):
        tst1 = max(tst1, abs(d[low]) + abs(e[low]))
        m = low
        while m < n - 1 and abs(e[m]) > eps * tst1:
            m += 1
        if m > low:
            done = False
            for _ in range(QL_ITERATIONS):
                gg = d[low]
                p = (d[low + 1] - gg) / (2.0 * e[low])
                r = _hypot(p, 1.0)
                if p < 0.0:
                    r = -r
                d[low] = e[low] / (p + r)
                d[low + 1] = e[low] * (p + r)
                dl1 = d[low + 1]
                h = gg - d[low]
                for i in range(low + 2, n):
                    d[i] -= h
                f += h
                p = d[m]
                c = c2 = c3 = 1.0
                el1 = e[low + 1]
                sn = s2 = 0.0
                for i in range(m - 1, low - 1, -1):
                    c3 = c2
                    c2 = c
                    s2 = sn
                    gg = c * e[i]
                    h = c * p
                    r = _hypot(p, e[i])
                    e[i + 1] = sn * r
                    sn = e[i] / r
                    c = p / r
                    p = c * d[i] - sn * gg
                    d[i + 1] = h + sn * (c * gg + sn * d[i])
                    wi, wj = w[i], w[i + 1]
                    for k in range(n):
                        x = wj[k]
                        wj[k] = sn * wi[k] + c * x
                        wi[k] = c * wi[k] - sn * x
                p = -sn * s2 * c3 * el1 * e[low] / dl1
                e[low] = sn * p
                d[low] = c * p
                if not abs(e[low]) > eps * tst1:  # a NaN never converges
                    done = True
                    break
            converged = converged and done
        d[low] += f
        e[low] = 0.0
    for i in range(n):  # a NaN passes every convergence test above: look for it
        converged = converged and math.isfinite(d[i])
        for k in range(n):
            converged = converged and math.isfinite(w[i, k])
    return d, w, converged


#: Entries of a :func:`_jacobi_svd` input within these bounds are taken as they are.
_UNSCALED_LOW, _UNSCALED_HIGH = 2.0 ** -200, 2.0 ** 200


@njit(cache=True, error_model="numpy", inline="always")
def _rotate_rows(b: np.ndarray, ut: np.ndarray, norms: np.ndarray, turned: bool) -> bool:
    """One-sided Jacobi rotations of the rows of ``b`` (m, n) until they are orthogonal
    (Hestenes), the same rotations applied to the rows of ``ut`` (m, m); ``norms`` (m,)
    gets the rows' squared norms (:func:`_free_dot` if ``turned``, else :func:`_dot`).
    Returns whether a sweep found nothing to rotate within 40 sweeps (settled)."""
    m, n = b.shape
    tol = 2.220446049250313e-16 * m
    for i in range(m):
        norms[i] = _row_dot(b[i], b[i], turned)
    for _ in range(40):
        rotated = False
        for i in range(m - 1):
            bi, ui = b[i], ut[i]
            for j in range(i + 1, m):
                bj = b[j]
                gamma = _row_dot(bi, bj, turned)
                alpha, beta = norms[i], norms[j]
                if gamma == 0.0 or abs(gamma) <= tol * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / math.sqrt(1.0 + t * t)
                sn = cs * t
                for c in range(n):
                    x, y = bi[c], bj[c]
                    bi[c] = cs * x - sn * y
                    bj[c] = sn * x + cs * y
                uj = ut[j]
                for r in range(m):
                    x, y = ui[r], uj[r]
                    ui[r] = cs * x - sn * y
                    uj[r] = sn * x + cs * y
                norms[i] = _row_dot(bi, bi, turned)
                norms[j] = _row_dot(bj, bj, turned)
        if not rotated:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _jacobi_svd(a: np.ndarray, turned: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Thin SVD of ``a`` (m, n), m <= n, by one-sided Jacobi rotations of its rows
    (Hestenes): ``U^T a`` with orthogonal rows, their norms the singular values; if
    ``turned``, U starts from the eigenvectors of ``a aᵀ`` (:data:`TURNED_ROWS`). Returns
    (u (m, m), s (m,) descending, vt (m, n), settled)."""
    m, n = a.shape
    # entries beyond 2^±200 scaled by a power of two to below 1 (exactly: the same
    # factors, bit for bit, but for s scaled back at the end), so that rows of 1e-150 or
    # 1e150 neither underflow nor overflow in the Gram matrix, the eigen-solver or the
    # squared norms; the rest as they are (scaling every input read 1-3 % of a 13-joint
    # solve)
    top = 0.0
    for i in range(m):
        for c in range(n):
            top = max(top, abs(a[i, c]))
    exponent = 0
    if 0.0 < top < math.inf and not _UNSCALED_LOW < top < _UNSCALED_HIGH:
        exponent = math.frexp(top)[1]
        scaled = a * math.ldexp(1.0, -exponent)
    else:
        scaled = a.copy()
    # Uᵀ, one row per rotated row (its rotations are contiguous), and Uᵀ a
    if turned:
        _, ut, eigen_ok = symmetric_eigen(_gram(scaled))
        if not eigen_ok:  # thin_svd calls LAPACK
            return np.empty((m, m)), np.empty(m), np.empty((m, n)), False
        b = np.zeros((m, n))
        for i in range(m):
            bi = b[i]
            for k in range(m):
                x, ak = ut[i, k], scaled[k]
                for c in range(n):
                    bi[c] += x * ak[c]
    else:
        ut = np.eye(m)
        b = scaled
    norms = np.empty(m)
    settled = _rotate_rows(b, ut, norms, turned)
    s = np.empty(m)
    for i in range(m):
        s[i] = math.sqrt(norms[i])
    order = np.argsort(-s)
    u_out = np.empty((m, m))
    s_out = np.empty(m)
    vt = np.zeros((m, n))
    for k in range(m):
        i = order[k]
        s_out[k] = math.ldexp(s[i], exponent) if exponent else s[i]
        for r in range(m):
            u_out[r, k] = ut[i, r]
        if s[i] > 0.0:
            for c in range(n):
                vt[k, c] = b[i, c] / s[i]
    return u_out, s_out, vt, settled


@njit(cache=True)
def thin_svd(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD (u, s descending, vt) of a finite ``a`` (m, n): Jacobi rotations for up
    to :data:`TURNED_ROWS` rows (m <= n; the rows turned first above
    :data:`JACOBI_ROWS`), else LAPACK."""
    m, n = a.shape
    if m <= TURNED_ROWS and m <= n:
        u, s, vt, settled = _jacobi_svd(a, m > JACOBI_ROWS)
        if settled:
            return u, s, vt
    return np.linalg.svd(a, full_matrices=False)


@njit(cache=True, inline="always")
def _damping(sigma_min: float, sigma_max: float, epsilon: float, max_damping: float
             ) -> tuple[float, float]:
    """(λ², the singular value at or below which the inverse drops a direction) of
    singular values from ``sigma_min`` to ``sigma_max``: λ rises from 0 at σ_min = ε to
    ``max_damping`` at 0."""
    lam2 = max_damping ** 2 * (1.0 - (sigma_min / epsilon) ** 2) if sigma_min < epsilon else 0.0
    return lam2, max(RANK_TOLERANCE * sigma_max, ABSOLUTE_RANK_TOLERANCE)


@njit(cache=True)
def _damped_values(s: np.ndarray, epsilon: float, max_damping: float
                   ) -> tuple[np.ndarray, int, float, float]:
    """The damping of :func:`damped_inverse` from the singular values ``s`` (descending):
    (``s / (s² + λ²)``, zero from the rank on; rank; σ_min; λ)."""
    sigma_min = s[s.shape[0] - 1]
    lam2, tiny = _damping(sigma_min, s[0], epsilon, max_damping)
    rank = 0
    while rank < s.shape[0] and s[rank] > tiny:  # a prefix: LAPACK sorts s descending
        rank += 1
    inv_s = np.zeros(s.shape[0])
    for i in range(rank):
        inv_s[i] = s[i] / (s[i] * s[i] + lam2)
    return inv_s, rank, sigma_min, math.sqrt(lam2)


@njit(cache=True)
def damped_inverse(a: np.ndarray, epsilon: float, max_damping: float
                   ) -> tuple[np.ndarray, int, float, float, np.ndarray]:
    """(J^#, rank, σ_min, λ, V_r^T) of ``a`` (m, n): :func:`hyperik_pin.solvers.linalg.damped_pinv`."""
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros((n, m)), 0, 0.0, 0.0, np.zeros((0, n))
    u, s, vt = thin_svd(a)
    inv_s, rank, sigma_min, damping = _damped_values(s, epsilon, max_damping)
    matrix = _inverse_from_svd(u, inv_s, vt)
    return matrix, rank, sigma_min, damping, np.ascontiguousarray(vt[:rank])


@njit(cache=True)
def damped_solve(a: np.ndarray, rhs: np.ndarray, epsilon: float, max_damping: float
                 ) -> tuple[np.ndarray, int, float, float, np.ndarray]:
    """(J^# rhs, rank, σ_min, λ, V_r^T) of ``a`` (m, n) and ``rhs`` (m,): what
    :func:`damped_inverse` gives, applied to ``rhs`` through the factors,
    ``V_r (diag(s / (s² + λ²)) (U_rᵀ rhs))``, without forming J^# (r (m + n) products
    where J^# alone takes m² n)."""
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros(n), 0, 0.0, 0.0, np.zeros((0, n))
    u, s, vt = thin_svd(a)
    inv_s, rank, sigma_min, damping = _damped_values(s, epsilon, max_damping)
    x = np.zeros(n)
    if rank == 0 and not all_finite(rhs):
        x[:] = np.nan  # J^# = 0, and 0 * NaN (or inf) is NaN, as J^# @ rhs gives it
    for k in range(rank):  # a NaN or inf in rhs reaches x through every kept factor
        coef = 0.0
        for i in range(m):
            coef += u[i, k] * rhs[i]
        coef *= inv_s[k]
        for c in range(n):
            x[c] += coef * vt[k, c]
    return x, rank, sigma_min, damping, np.ascontiguousarray(vt[:rank])


@njit(cache=True, error_model="numpy")
def _small_damped_solve_into(a: np.ndarray, rhs: np.ndarray, epsilon: float,
                             max_damping: float, b: np.ndarray, ut: np.ndarray,
                             norms: np.ndarray, x: np.ndarray, vt: np.ndarray
                             ) -> tuple[int, float, float, bool]:
    """:func:`damped_solve` of ``a`` (m, n), m <= min(n, :data:`JACOBI_ROWS`), into the caller's
    ``x`` (n,), with the caller's work arrays ``b`` (m, n), ``ut`` (m, m) and ``norms``
    (m,): the same rotations, damping and sums as :func:`_jacobi_svd` (unturned),
    :func:`_damped_values` and :func:`damped_solve`, to the bit, without their dozen
    arrays (:func:`_level` solves a level of a few rows once a pass, up to tens of times
    a tick); V_rᵀ into the first rank rows of ``vt`` (m, n) unless it has no rows.
    Returns (rank, σ_min, λ, settled); not
    settled (or more rows than columns, entries beyond 2^±200, which :func:`_jacobi_svd`
    scales, or a non-finite singular value): the caller takes :func:`damped_solve`."""
    m, n = a.shape
    top = 0.0
    for i in range(m):
        for c in range(n):
            top = max(top, abs(a[i, c]))
    if (m == 0 or m > n  # (thin_svd calls LAPACK for more rows than columns)
            or (0.0 < top < math.inf and not _UNSCALED_LOW < top < _UNSCALED_HIGH)):
        return 0, 0.0, 0.0, False
    for i in range(m):
        for c in range(n):
            b[i, c] = a[i, c]
        for r in range(m):
            ut[i, r] = 1.0 if i == r else 0.0
    if not _rotate_rows(b, ut, norms, False):
        return 0, 0.0, 0.0, False
    for i in range(m):
        norms[i] = math.sqrt(norms[i])  # the singular values, in row order
        if not math.isfinite(norms[i]):  # (a NaN row of one: damped_solve's NaN σ_min)
            return 0, 0.0, 0.0, False
    largest, sigma_min = -1.0, math.inf
    for i in range(m):
        largest = max(largest, norms[i])
        sigma_min = min(sigma_min, norms[i])
    lam2, tiny = _damping(sigma_min, largest, epsilon, max_damping)
    # the values descending, ties in row order (np.argsort's for these sizes)
    for c in range(n):
        x[c] = 0.0
    rank = 0
    for _ in range(m):  # the next largest: the rank's prefix of the sorted values
        i = -1
        for j in range(m):  # the first of the largest not yet taken (taken: negated)
            if norms[j] >= 0.0 and (i < 0 or norms[j] > norms[i]):
                i = j
        s = norms[i]
        norms[i] = -1.0
        if not s > tiny:
            break
        rank += 1
        coef = 0.0
        for r in range(m):
            coef += ut[i, r] * rhs[r]
        coef *= s / (s * s + lam2)
        for c in range(n):
            x[c] += coef * (b[i, c] / s)
        if vt.shape[0]:
            for c in range(n):
                vt[rank - 1, c] = b[i, c] / s
    if rank == 0 and not all_finite(rhs):
        x[:] = np.nan
    return rank, sigma_min, math.sqrt(lam2), True


@njit(cache=True)
def truncated_inverse(a: np.ndarray) -> np.ndarray:
    """Undamped pseudo-inverse, singular values below the tolerances set to zero."""
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros((n, m))
    u, s, vt = thin_svd(a)
    tiny = max(RANK_TOLERANCE * s[0], ABSOLUTE_RANK_TOLERANCE)
    inv_s = np.zeros(s.shape[0])
    for i in range(s.shape[0]):
        if s[i] > tiny:
            inv_s[i] = 1.0 / s[i]
    return _inverse_from_svd(u, inv_s, vt)


@njit(cache=True)
def weighted_projector(a: np.ndarray, weights: np.ndarray, share: np.ndarray,
                       proj: np.ndarray) -> np.ndarray:
    """``Σ w_i u_i u_iᵀ N`` over the rows of ``diag(h)⁻¹ a N`` made orthonormal in order of
    decreasing share (Gram-Schmidt, ties in row order); see ``RecursiveSolver.solve``."""
    rows, on = _unweighted_rows(a, weights)
    return _shared_projector(_mm(rows, proj), share[on], proj)


@njit(cache=True)
def _unweighted_rows(a: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of ``a`` with a positive weight, each divided by it (``diag(h)⁻¹ a``),
    and their indices."""
    on = np.flatnonzero(weights > 0.0)
    rows = np.empty((on.shape[0], a.shape[1]))
    for j in range(on.shape[0]):
        for c in range(a.shape[1]):
            rows[j, c] = a[on[j], c] / weights[on[j]]
    return rows, on


@njit(cache=True)
def _shared_projector(rows: np.ndarray, share: np.ndarray, proj: np.ndarray,
                      diagonal: bool = False) -> np.ndarray:
    """:func:`weighted_projector` from its rows already in the null space (k, n) and their
    shares (k,): ``Σ w_i u_i (u_iᵀ N)``, a sum of k outer products (2 k n² multiply-adds,
    where forming the n x n sum first and then multiplying by N takes n³ more; k n² for a
    ``diagonal`` N)."""
    n = proj.shape[1]
    k = rows.shape[0]
    order = np.arange(k)  # stable insertion sort by decreasing share
    for j in range(1, k):
        item = order[j]
        i = j - 1
        while i >= 0 and share[order[i]] < share[item]:
            order[i + 1] = order[i]
            i -= 1
        order[i + 1] = item
    basis = np.empty((k, n))
    kept = np.empty(k)
    u = np.empty(n)
    count = 0
    for row in order:
        for c in range(n):
            u[c] = rows[row, c]
        for e in range(count):
            d = _dot(basis[e], u)
            for c in range(n):
                u[c] -= d * basis[e, c]
        norm = math.sqrt(_dot(u, u))
        if norm <= max(1e-7 * math.sqrt(_dot(rows[row], rows[row])), ABSOLUTE_RANK_TOLERANCE):
            continue
        for c in range(n):
            basis[count, c] = u[c] / norm
        kept[count] = share[row]
        count += 1
    basis = basis[:count]
    weighted = np.empty((count, n))
    for e in range(count):
        for c in range(n):
            weighted[e, c] = kept[e] * basis[e, c]
    return _at_b(weighted, _times_projector(basis, proj, diagonal))


@njit(cache=True)
def _minus(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``x - y`` of two (n, n) matrices."""
    out = np.empty(x.shape)
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            out[i, j] = x[i, j] - y[i, j]
    return out


@njit(cache=True)
def _times_projector(a: np.ndarray, proj: np.ndarray, diagonal: bool) -> np.ndarray:
    """``a @ proj`` (m, n); for a ``diagonal`` ``proj`` (the joint bounds' own,
    :func:`solve_stack`) a's columns scaled, m n products where the dense product takes
    m n²."""
    if not diagonal:
        return _mm(a, proj)
    out = np.empty(a.shape)
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            out[i, c] = a[i, c] * proj[c, c]
    return out


@njit(cache=True, inline="always")
def _exact_increment(a: np.ndarray, b: np.ndarray, qdot: np.ndarray, ap: np.ndarray,
                     epsilon: float, max_damping: float
                     ) -> tuple[np.ndarray, int, float, float, np.ndarray, np.ndarray]:
    """``exact``'s increment of a level (``RecursiveSolver.solve``) from ``qdot`` by the
    damped inverse of ``ap``, the level's rows ``a`` in its null space: (delta, rank,
    σ_min, λ, V_rᵀ, ``ap``)."""
    rate = _mv(a, qdot)
    gap = np.empty(b.shape[0])
    for i in range(b.shape[0]):
        gap[i] = b[i] - rate[i]
    delta, rank, smin, damp, vt = damped_solve(ap, gap, epsilon, max_damping)
    return delta, rank, smin, damp, vt, ap


@njit(cache=True, inline="always")
def _shares(weights: np.ndarray, weighted: bool, epsilon: float) -> tuple[np.ndarray, bool]:
    """Each row's share of the projector a ``weighted`` level passes, h² / (h² + ε²), and
    whether a row of weight above 0 keeps less than all but 1e-3 of it."""
    m = weights.shape[0]
    partial = False
    share = np.ones(m)
    if weighted:
        for i in range(m):
            share[i] = weights[i] ** 2 / (weights[i] ** 2 + epsilon ** 2)
            if weights[i] > 0.0 and share[i] < 1.0 - 1e-3:
                partial = True
    return share, partial


@njit(cache=True)
def _less_basis(proj: np.ndarray, basis: np.ndarray, diagonal: bool) -> np.ndarray:
    """``proj - basisᵀ (basis proj)`` (n, n): the projector an unweighted ``exact`` level
    passes (:func:`_passed_projector`), ``basis`` (r, n) its V_rᵀ; for a ``diagonal``
    ``proj`` whose zeros are zero columns of ``basis``, the whole of the projector that
    :func:`_level` passes factored as (``proj``, ``basis``)."""
    return _minus(proj, _at_b(basis, _times_projector(basis, proj, diagonal)))


@njit(cache=True)
def _times_factored(a: np.ndarray, proj: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """``a (proj - basisᵀ basis)`` (m, n) for a diagonal ``proj`` and ``basis`` (r, n):
    ``a`` with its columns scaled, less ``(a basisᵀ) basis``, 2 m r n products where the
    dense projector costs r n² to form and m n² to apply."""
    m, n = a.shape
    out = np.empty((m, n))
    d = np.empty(basis.shape[0])
    for i in range(m):
        for c in range(n):
            out[i, c] = a[i, c] * proj[c, c]
        _dots_into(basis, a[i], d)
        for k in range(basis.shape[0]):
            dk = d[k]
            for c in range(n):
                out[i, c] -= dk * basis[k, c]
    return out


@njit(cache=True)
def _factored_row(proj: np.ndarray, basis: np.ndarray, row: int, out: np.ndarray) -> np.ndarray:
    """Row ``row`` of ``proj - basisᵀ basis`` (``proj`` diagonal) into ``out`` (n,)."""
    n = out.shape[0]
    for c in range(n):
        out[c] = 0.0
    out[row] = proj[row, row]
    for k in range(basis.shape[0]):
        x = basis[k, row]
        for c in range(n):
            out[c] -= x * basis[k, c]
    return out


@njit(cache=True)
def _passed_projector(a: np.ndarray, inverted: np.ndarray, basis: np.ndarray, proj: np.ndarray,
                      weights: np.ndarray, exact: bool, weighted: bool, epsilon: float,
                      diagonal: bool) -> np.ndarray:
    """The projector a level passes below (``RecursiveSolver.solve``), from its rows
    ``a``, the rows its inverse was formed of and their V_rᵀ (:func:`_exact_increment`), and
    the projector it was solved in (``diagonal``: a diagonal one)."""
    n = proj.shape[1]
    share, partial = _shares(weights, weighted, epsilon)
    if exact:
        if partial:  # the rows of diag(h)⁻¹ a N from a N, formed already
            rows, on = _unweighted_rows(inverted, weights)
            removed = _shared_projector(rows, share[on], proj, diagonal)
            return _minus(proj, removed)
        return _less_basis(proj, basis, diagonal)
    if partial:  # N (I - W), W the weighted projector of the rows on their own
        identity = np.eye(n)
        rows, on = _unweighted_rows(a, weights)
        return _mm(proj, _minus(identity, _shared_projector(rows, share[on], identity)))
    return _minus(proj, _mm(_a_bt(proj, basis), basis))  # N (I - V_r V_r^T)


#: A joint is saturated (another pass) when it is past a bound by more than this, relative
#: to max(1, |candidate qdot|), and by more than :data:`SATURATION_CAP` whatever the size:
#: a level whose velocities reach 1e3 leaves joints past their bound by 5e-12 in its
#: rounding, and each would cost a pass that changes nothing beyond the rounding.
SATURATION_TOLERANCE = 1e-12
#: The largest that tolerance gets [rad/s]: the task scaling's own (it ignores overs
#: below 1e-9), so that one fast joint (an unbounded one at 1e7 rad/s) does not let
#: another stay 5e-6 past its bound, to be scaled instead of saturated.
SATURATION_CAP = 1e-9
#: A saturated joint's row of a dense projector (:func:`_level`) whose part orthogonal to
#: the rows saturated before it is below this share of the largest of them is near their
#: span: the level's passes from there on take the truncated inverse of all the rows
#: (the SVD's rank decision) instead of the orthonormal basis.
DEPENDENT_ROW = 1e-3


@njit(cache=True)
def _add_saturated_row(row: np.ndarray, gap: float, basis: np.ndarray, coef: np.ndarray,
                       count: int, top: float) -> float:
    """Gram-Schmidt, twice, of a saturated joint's row of the projector against the
    ``count`` orthonormal rows of ``basis`` before it, into ``basis[count]``, and its
    coefficient ``coef[count]`` in ``S⁺ gap = Σ coef_k basis_k``: with ``S = L Q`` (L
    lower triangular, Q the basis), ``S⁺ = Qᵀ L⁻¹`` for S of full row rank, and
    ``L⁻¹ gap`` grows by one entry per row. Returns the row's norm if it was added, 0 for a
    zero row (it moves nothing, as the truncated inverse drops it), -1 if it is near the
    span of the rows before it (:data:`DEPENDENT_ROW` of ``top``, the largest row norm)."""
    n = row.shape[0]
    u = basis[count]
    for c in range(n):
        u[c] = row[c]
    norm = math.sqrt(_dot(u, u))
    if norm == 0.0:
        return 0.0
    carried = 0.0  # Σ_k L[count, k] coef_k
    d = np.empty(count)
    for _ in range(2):  # classical Gram-Schmidt, twice: the dots independent
        for e in range(count):
            d[e] = _free_dot(basis[e], u)
        for e in range(count):
            carried += d[e] * coef[e]
            de = d[e]
            for c in range(n):
                u[c] -= de * basis[e, c]
    rest = math.sqrt(_dot(u, u))
    if not rest > DEPENDENT_ROW * max(top, norm):  # NaN too: the SVD path decides
        return -1.0
    for c in range(n):
        u[c] /= rest
    coef[count] = (gap - carried) / rest
    return norm


@njit(cache=True)
def _level(a: np.ndarray, b: np.ndarray, qdot: np.ndarray, proj: np.ndarray,
           factors: np.ndarray, lower: np.ndarray, upper: np.ndarray, weights: np.ndarray,
           exact: bool, weighted: bool, epsilon: float, max_damping: float, max_passes: int,
           passes_projector: bool, diagonal: bool, factor: bool
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float, float, int]:
    """One level with saturation in the null space and task scaling (``RecursiveSolver.solve``).
    The projector it passes below is formed once, in the last saturation pass's null
    space, and only if ``passes_projector`` (a level above others); else ``proj`` is
    returned as it came. ``diagonal``: ``proj`` is the joint bounds' projector, diagonal
    with entries 0 and 1 (:func:`solve_stack`); its saturated joints' rows are then rows
    of the identity or zero, and the null space of the saturated joints is ``proj`` with
    their entries zeroed, which the dense algebra gives too, to the bit.

    Factored projectors: with ``factors`` (r, n) of r > 0 rows the level's projector is
    ``proj - factorsᵀ factors``, ``proj`` diagonal (a level below a diagonal one's, passed
    with ``factor``); it is applied in that form (:func:`_times_factored`), a row of it
    formed when a joint saturates, and the whole only for the truncated inverse's
    passes or a level that passes one. ``factor`` and ``exact``, a ``diagonal`` ``proj``
    and rows not weighted below 1 - 1e-3: the level passes its projector so (the diagonal
    of its last pass and V_rᵀ; r = 0: the diagonal alone), for the last level below it.
    Measured on the latency benchmark's captured ticks, forming the dense projector took
    7.7 µs of the 50-joint, 100-sphere solve's 32 and 92 of the 200-joint one's 173.
    Returns (qdot, projector, its factors, rank, σ_min, λ, passes).

    A dense ``proj`` N (a level below another): the saturated joints' rows S of N are
    made orthonormal as they come (:func:`_add_saturated_row`, one row a pass), so that
    ``N - S⁺ S = N - QᵀQ`` and ``S⁺ (values - qdot)`` cost a product with one new row a
    pass, and ``a (N - QᵀQ)`` one outer product, where the truncated inverse of S and
    ``S⁺ S`` cost an SVD and n² s products every pass. Measured on the latency
    benchmark's 50-joint, 100-sphere tip level (captured ticks, medians), the truncated
    inverse against this: 52 against 20 µs at 8 passes, 301 against 55 at 20, 499
    against 79 at 26. The same results to rounding (tested against the SVD's); rows near
    the span of the earlier ones go back to the SVD (:data:`DEPENDENT_ROW`). ``exact``'s
    level of at most :data:`JACOBI_ROWS` rows solves its passes in one array
    (:func:`_small_damped_solve_into`, the same bits as :func:`damped_solve`): on the
    same tip levels, in a compiled loop, 0.57x the time at 21-27 passes, 0.60x at 11-15,
    0.85x at one pass; the 13-joint, 5-sphere tick's solve in-kernel 6.0 -> 5.3 µs."""
    n = qdot.shape[0]
    factored = factors.shape[0] > 0 and not diagonal
    if factored and passes_projector:  # formed for the level's own projector below
        proj, factored = _less_basis(proj, factors, True), False
    sat_rows = np.empty(n, dtype=np.int64)
    sat_values = np.empty(n)
    n_sat = 0
    used = 0
    candidate = np.empty(n)
    saturated = np.zeros(n, dtype=np.bool_)
    # the dense saturation (its arrays formed at its first pass: the basis Q (rows), S⁺'s
    # coefficients on it, S⁺ gap, and a N less the basis's part for exact)
    dense = not diagonal
    # exact's level of a few rows: its passes solve in one array (_small_damped_solve_into)
    m_rows = a.shape[0]
    small = exact and m_rows <= min(n, JACOBI_ROWS) and m_rows * n <= SMALL_PRODUCT
    k_w = 2 * m_rows + n
    k_v = k_w + m_rows * m_rows + m_rows * n  # then V_rᵀ if the level passes a projector
    held = (np.empty(k_v + (m_rows * n if passes_projector else 0)) if small
            else candidate)  # (not small: bound to an array of its type, never read)
    inverted = a  # the increment's inverted rows (a N for exact), the first pass's kept
    # successive's a^# b does not change with the passes (each projects it in its null
    # space): solved once
    if exact:
        x_s, rank, smin, damp, vt = candidate, 0, 0.0, 0.0, a
    else:
        x_s, rank, smin, damp, vt = damped_solve(a, b, epsilon, max_damping)
    taken = 0  # saturated rows taken into the basis (added or dropped as zero)
    count = 0  # basis rows
    top = 0.0
    while True:
        used += 1
        p = proj
        start = qdot
        if n_sat and diagonal:
            p = proj.copy()
            start = qdot.copy()
            for j in range(n_sat):
                row = sat_rows[j]
                if proj[row, row] != 0.0:  # a zero row moves nothing
                    # qdot + (value - qdot), not value: the dense algebra's rounding
                    start[row] = qdot[row] + (sat_values[j] - qdot[row])
                    p[row, row] = 0.0
        elif n_sat and dense:
            if taken == 0:
                basis = np.empty((n, n))
                coef = np.empty(n)
                move = np.zeros(n)
                null_row = np.empty(n)  # a factored projector's row
                reduced = inverted  # the first pass's a N (its own array), updated in place
            while taken < n_sat:
                row = sat_rows[taken]
                norm = _add_saturated_row(
                    _factored_row(proj, factors, row, null_row) if factored else proj[row],
                    sat_values[taken] - qdot[row], basis, coef, count, top)
                if norm < 0.0:
                    dense = False
                    break
                taken += 1
                if norm > 0.0:
                    top = max(top, norm)
                    q_row = basis[count]
                    for c in range(n):
                        move[c] += coef[count] * q_row[c]
                    if exact:
                        for i in range(reduced.shape[0]):
                            aq = _dot(a[i], q_row)
                            for c in range(n):
                                reduced[i, c] -= aq * q_row[c]
                    count += 1
            if dense:
                start = np.empty(n)
                for i in range(n):
                    start[i] = qdot[i] + move[i]
        if n_sat and not diagonal and not dense:
            if factored:  # the truncated inverse's passes take the dense projector
                proj, factored = _less_basis(proj, factors, True), False
                p = proj
            sp = np.empty((n_sat, n))
            gap = np.empty(n_sat)
            for j in range(n_sat):
                sp[j] = p[sat_rows[j]]
                gap[j] = sat_values[j] - qdot[sat_rows[j]]
            sat_inv = truncated_inverse(sp)
            move = _mv(sat_inv, gap)
            start = np.empty(n)
            for i in range(n):
                start[i] = qdot[i] + move[i]
            p = _minus(p, _mm(sat_inv, sp))
        fast = n_sat > 0 and dense  # this pass in N - QᵀQ, not formed
        if not exact:  # successive: N x, or N x - Qᵀ (Q x) in the dense saturation
            delta = _mv(proj if fast else p, x_s)  # (never factored: only exact passes so)
            if fast:
                for k in range(count):
                    d = _dot(basis[k], x_s)
                    for c in range(n):
                        delta[c] -= d * basis[k, c]
        else:
            ap = (reduced if fast else _times_factored(a, p, factors) if factored
                  else _times_projector(a, p, diagonal))  # a N
            solved = False
            if small:  # in the level's arrays: views of one array, formed each pass
                # (arrays bound in a branch of the loop and read in later passes made
                # each pass about three times as slow, measured)
                gap_w = held[:m_rows]
                delta_w = held[m_rows:m_rows + n]
                norms_w = held[m_rows + n:k_w]
                ut_w = held[k_w:k_w + m_rows * m_rows].reshape((m_rows, m_rows))
                b_w = held[k_w + m_rows * m_rows:k_v].reshape((m_rows, n))
                vt_w = held[k_v:].reshape((m_rows if passes_projector else 0, n))
                for i in range(m_rows):
                    total = 0.0  # (a start)_i as _mv sums it
                    for c in range(n):
                        total += a[i, c] * start[c]
                    gap_w[i] = b[i] - total
                rank, smin, damp, solved = _small_damped_solve_into(
                    ap, gap_w, epsilon, max_damping, b_w, ut_w, norms_w, delta_w, vt_w)
                if solved:
                    delta, vt, inverted = delta_w, vt_w[:rank], ap
            if not solved:
                delta, rank, smin, damp, vt, inverted = _exact_increment(
                    a, b, start, ap, epsilon, max_damping)
        worst, worst_over = 0, -np.inf  # np.argmax: the first maximum, a NaN first of all
        size = 1.0  # max(1, |candidate|), NaN left out
        for i in range(n):
            candidate[i] = start[i] + delta[i]
            size = max(size, abs(candidate[i]))
            over = -np.inf if saturated[i] else max(candidate[i] - upper[i], lower[i] - candidate[i])
            if math.isnan(over) and not math.isnan(worst_over):
                worst, worst_over = i, over
            elif over > worst_over:
                worst, worst_over = i, over
        if worst_over <= min(SATURATION_TOLERANCE * size, SATURATION_CAP) or used > max_passes:
            break
        sat_rows[n_sat] = worst
        sat_values[n_sat] = upper[worst] if candidate[worst] > upper[worst] else lower[worst]
        saturated[worst] = True
        n_sat += 1
    # task scaling: the largest s in [0, 1] keeping qdot + s (candidate - qdot) in bounds,
    # counting only joints the candidate really pushes past a bound (not rounding)
    tol = 1e-9
    scale = 1.0
    for i in range(n):
        step = candidate[i] - qdot[i]
        if candidate[i] > upper[i] + tol and step > tol:
            scale = min(scale, max(upper[i] - qdot[i], 0.0) / step)
        if candidate[i] < lower[i] - tol and step < -tol:
            scale = min(scale, min(lower[i] - qdot[i], 0.0) / step)
    out = np.empty(n)
    for i in range(n):
        out[i] = qdot[i] + scale * (candidate[i] - qdot[i])
    if not passes_projector:  # proj is the dense one if the truncated inverse formed it
        return out, proj, factors if factored else factors[:0], rank, smin, damp, used
    if factor and exact and diagonal and not _shares(weights, weighted, epsilon)[1]:
        # p is the last pass's diagonal, and vt's rows lie in its range: passed so, their
        # columns of p's zeros zeroed (they are, but for LAPACK's rounding)
        return out, p, _times_projector(vt, p, True), rank, smin, damp, used
    if fast:  # N - QᵀQ, formed once
        q_rows = basis[:count]
        p = _minus(proj, _at_b(q_rows, q_rows))
    new_proj = _passed_projector(a, inverted, vt, p, weights, exact, weighted, epsilon,
                                 diagonal)
    return out, new_proj, factors[:0], rank, smin, damp, used


@njit(cache=True)
def solve_stack(a: np.ndarray, b: np.ndarray, weights: np.ndarray, offsets: np.ndarray,
                lower: np.ndarray, upper: np.ndarray, exact: bool, weighted: bool, epsilon: float,
                max_damping: float, max_passes: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """One pass down a stack of K levels (``RecursiveSolver.solve``).

    Args:
        a, b, weights: Every level's activation-weighted rows, targets and row weights,
            stacked, shapes (R, n), (R,), (R,); level k is rows ``offsets[k]:offsets[k + 1]``.
        lower, upper: Velocity bounds (n,) (level 1).

    Returns:
        qdot (n,), then per level rank (K,), σ_min (K,) and λ (K,), and the number of
        saturation passes.
    """
    n = lower.shape[0]
    n_levels = offsets.shape[0] - 1
    qdot = np.empty(n)
    proj = np.zeros((n, n))
    for i in range(n):
        qdot[i] = min(max(0.0, lower[i]), upper[i])
        if qdot[i] == 0.0:
            proj[i, i] = 1.0
    ranks = np.zeros(n_levels, dtype=np.int64)
    smins = np.zeros(n_levels)
    damps = np.zeros(n_levels)
    passes = 0
    # the last level with rows (no level below it reads its projector) and the one with
    # rows above it (it passes its projector factored: _level)
    last = above_last = -1
    for k in range(n_levels):
        if offsets[k + 1] > offsets[k]:
            above_last, last = last, k
    # the bounds' projector, until a level passes its own; a runtime value, not the
    # constant True: numba would compile _level a second time for Literal[bool](True)
    # (15 s of a cold start) besides the bool the loop unifies it to
    diagonal = n >= 0
    factors = np.zeros((0, n))
    for k in range(n_levels):
        lo, hi = offsets[k], offsets[k + 1]
        if hi == lo:
            continue
        qdot, proj, factors, rank, smin, damp, used = _level(
            np.ascontiguousarray(a[lo:hi]), b[lo:hi], qdot, proj, factors, lower, upper,
            weights[lo:hi], exact, weighted, epsilon, max_damping, max_passes, k < last,
            diagonal, k == above_last)
        diagonal = False
        ranks[k], smins[k], damps[k] = rank, smin, damp
        passes += used
    return qdot, ranks, smins, damps, passes


# ------------------------------------------------------------------ kinematics
@njit(cache=True)
def planar_kinematics(q: np.ndarray, base: np.ndarray, steps: np.ndarray, start_maps: np.ndarray,
                      end_maps: np.ndarray, seg_index: np.ndarray, tip_maps: np.ndarray,
                      tip_joint: int, axis: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                      tip: np.ndarray, jacobian: np.ndarray) -> None:
    r"""Link segments, a tip point and the joint Jacobians of a planar chain
    (:class:`hyperik_pin.kinematics.PlanarSegments`), into the caller's arrays.

    With :math:`\theta = \mathrm{cumsum}(q)`, a vector fixed to joint k's frame is
    :math:`x_0 + \sin\theta_k\,x_1 + (1 - \cos\theta_k)\,x_2` in the world.

    Args:
        q: Joint angles (n,) [rad].
        base: Joint 1's origin (3,) [m].
        steps: The three vectors (3, n - 1, 3) of each joint's offset from the previous one.
        start_maps, end_maps: The three vectors (3, L, 3) of each segment's end points.
        seg_index: Joint index (0-based) of each segment, shape (L,).
        tip_maps, tip_joint: The three vectors (3, 3) of a point fixed to joint
            ``tip_joint`` (0-based; -1: none).
        axis: The joints' common axis in the world (3,).
        starts, ends, tip: The outputs, shapes (L, 3), (L, 3), (3,) [m].
        jacobian: The world-frame joint Jacobians [v at the world origin; omega] (6, n),
            as Pinocchio's ``computeJointJacobians`` forms them: column k is
            :math:`[p_k \times a; a]` for joint k at :math:`p_k` on axis :math:`a`.
            Not written when it has no columns.
    """
    n = q.shape[0]
    sin = np.empty(n)
    vers = np.empty(n)
    theta = 0.0
    for k in range(n):
        theta += q[k]
        sin[k] = math.sin(theta)
        vers[k] = 1.0 - math.cos(theta)
    origins = np.empty((n, 3))
    for i in range(3):
        origins[0, i] = base[i]
    for k in range(1, n):
        s, v = sin[k - 1], vers[k - 1]
        for i in range(3):
            origins[k, i] = origins[k - 1, i] + (steps[0, k - 1, i] + s * steps[1, k - 1, i]
                                                 + v * steps[2, k - 1, i])
    n_seg = seg_index.shape[0]
    for j in range(n_seg):
        k = seg_index[j]
        if k < 0:  # fixed to the world (Pinocchio's joint 0): its maps' first vectors
            for i in range(3):
                starts[j, i], ends[j, i] = start_maps[0, j, i], end_maps[0, j, i]
            continue
        s, v = sin[k], vers[k]
        for i in range(3):
            starts[j, i] = origins[k, i] + (start_maps[0, j, i] + s * start_maps[1, j, i]
                                            + v * start_maps[2, j, i])
            ends[j, i] = origins[k, i] + (end_maps[0, j, i] + s * end_maps[1, j, i]
                                          + v * end_maps[2, j, i])
    if tip_joint >= 0:
        s, v = sin[tip_joint], vers[tip_joint]
        for i in range(3):
            tip[i] = origins[tip_joint, i] + (tip_maps[0, i] + s * tip_maps[1, i]
                                              + v * tip_maps[2, i])
    if jacobian.shape[1] == n:
        ax, ay, az = axis[0], axis[1], axis[2]
        for k in range(n):
            ox, oy, oz = origins[k, 0], origins[k, 1], origins[k, 2]
            jacobian[0, k] = oy * az - oz * ay
            jacobian[1, k] = oz * ax - ox * az
            jacobian[2, k] = ox * ay - oy * ax
            jacobian[3, k], jacobian[4, k], jacobian[5, k] = ax, ay, az


@njit(cache=True)
def planar_step(q: np.ndarray, qdot: np.ndarray, dt: float, lower: np.ndarray,
                upper: np.ndarray, base: np.ndarray, steps: np.ndarray, start_maps: np.ndarray,
                end_maps: np.ndarray, seg_index: np.ndarray, tip_maps: np.ndarray,
                tip_joint: int, axis: np.ndarray, q_next: np.ndarray, starts: np.ndarray,
                ends: np.ndarray, tip: np.ndarray, jacobian: np.ndarray) -> None:
    """:func:`euler_step` of ``q`` into ``q_next`` (n,), then :func:`planar_kinematics`
    at it, in one call (``Kinematics.advance``)."""
    _euler_into(q, qdot, dt, lower, upper, q_next)
    planar_kinematics(q_next, base, steps, start_maps, end_maps, seg_index, tip_maps,
                      tip_joint, axis, starts, ends, tip, jacobian)


@njit(cache=True)
def planar_segments(q: np.ndarray, base: np.ndarray, steps: np.ndarray, start_maps: np.ndarray,
                    end_maps: np.ndarray, seg_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`planar_kinematics` without the tip: (starts, ends), shapes (L, 3) [m]."""
    n_seg = seg_index.shape[0]
    starts = np.empty((n_seg, 3))
    ends = np.empty((n_seg, 3))
    planar_kinematics(q, base, steps, start_maps, end_maps, seg_index, np.zeros((3, 3)), -1,
                      np.zeros(3), starts, ends, np.zeros(3), np.zeros((0, 6)).T)
    return starts, ends


@njit(cache=True)
def chain_kinematics(q: np.ndarray, rotations: np.ndarray, translations: np.ndarray,
                     axes: np.ndarray, start_local: np.ndarray, end_local: np.ndarray,
                     seg_index: np.ndarray, tip_local: np.ndarray, tip_rotation_local: np.ndarray,
                     tip_joint: int, starts: np.ndarray, ends: np.ndarray, tip: np.ndarray,
                     tip_rotation: np.ndarray, jacobian: np.ndarray) -> None:
    r"""Link segments, a tip frame and the joint Jacobians of any serial chain of revolute
    joints (:class:`hyperik_pin.kinematics.ChainKinematics`), into the caller's arrays.

    Joint k's frame is :math:`{}^oM_k = {}^oM_{k-1} P_k \exp(\hat a_k q_k)`, as Pinocchio
    places it: ``rotations`` (n, 3, 3) and ``translations`` (n, 3) are the placements
    :math:`P_k` in the joint before (the world for the first), ``axes`` (n, 3) the unit
    axes in the joints' own frames; the rotation is Rodrigues',
    :math:`\cos q\,I + \sin q\,\hat a + (1 - \cos q)\,a a^T`.

    Args:
        start_local, end_local: Each segment's end points in its joint's frame (L, 3).
        seg_index: Joint index (0-based) of each segment, shape (L,); -1: fixed to the
            world, its end points already in it.
        tip_local, tip_rotation_local, tip_joint: The tip frame's placement (3,), (3, 3)
            in joint ``tip_joint`` (0-based; -1: none, the outputs of the tip unwritten).
        starts, ends, tip, tip_rotation: The outputs, shapes (L, 3), (L, 3), (3,), (3, 3).
        jacobian: The world-frame joint Jacobians [v at the world origin; omega] (6, n),
            as Pinocchio's ``computeJointJacobians`` forms them: column k is
            :math:`[p_k \times \omega_k; \omega_k]`, :math:`\omega_k = R_k a_k`. Not
            written when it has no columns.
    """
    n = q.shape[0]
    frames = np.empty((n, 3, 3))
    origins = np.empty((n, 3))
    previous = np.eye(3)
    px = py = pz = 0.0
    write_jacobian = jacobian.shape[1] == n
    for k in range(n):
        tx, ty, tz = translations[k, 0], translations[k, 1], translations[k, 2]
        ox = px + previous[0, 0] * tx + previous[0, 1] * ty + previous[0, 2] * tz
        oy = py + previous[1, 0] * tx + previous[1, 1] * ty + previous[1, 2] * tz
        oz = pz + previous[2, 0] * tx + previous[2, 1] * ty + previous[2, 2] * tz
        ax, ay, az = axes[k, 0], axes[k, 1], axes[k, 2]
        c, s = math.cos(q[k]), math.sin(q[k])
        v = 1.0 - c
        # the joint's rotation exp(a^ q), row by row
        e00, e01, e02 = c + v * ax * ax, v * ax * ay - s * az, v * ax * az + s * ay
        e10, e11, e12 = v * ay * ax + s * az, c + v * ay * ay, v * ay * az - s * ax
        e20, e21, e22 = v * az * ax - s * ay, v * az * ay + s * ax, c + v * az * az
        for i in range(3):
            # row i of previous @ P_k's rotation, then of it @ exp(a^ q)
            m0 = (previous[i, 0] * rotations[k, 0, 0] + previous[i, 1] * rotations[k, 1, 0]
                  + previous[i, 2] * rotations[k, 2, 0])
            m1 = (previous[i, 0] * rotations[k, 0, 1] + previous[i, 1] * rotations[k, 1, 1]
                  + previous[i, 2] * rotations[k, 2, 1])
            m2 = (previous[i, 0] * rotations[k, 0, 2] + previous[i, 1] * rotations[k, 1, 2]
                  + previous[i, 2] * rotations[k, 2, 2])
            frames[k, i, 0] = m0 * e00 + m1 * e10 + m2 * e20
            frames[k, i, 1] = m0 * e01 + m1 * e11 + m2 * e21
            frames[k, i, 2] = m0 * e02 + m1 * e12 + m2 * e22
            if write_jacobian:  # omega = M a (exp(a^ q) a = a)
                jacobian[3 + i, k] = m0 * ax + m1 * ay + m2 * az
        origins[k, 0], origins[k, 1], origins[k, 2] = ox, oy, oz
        if write_jacobian:
            wx, wy, wz = jacobian[3, k], jacobian[4, k], jacobian[5, k]
            jacobian[0, k] = oy * wz - oz * wy
            jacobian[1, k] = oz * wx - ox * wz
            jacobian[2, k] = ox * wy - oy * wx
        previous = frames[k]
        px, py, pz = ox, oy, oz
    for j in range(seg_index.shape[0]):
        k = seg_index[j]
        if k < 0:  # fixed to the world (Pinocchio's joint 0)
            for i in range(3):
                starts[j, i], ends[j, i] = start_local[j, i], end_local[j, i]
            continue
        for i in range(3):
            starts[j, i] = origins[k, i] + (frames[k, i, 0] * start_local[j, 0]
                                            + frames[k, i, 1] * start_local[j, 1]
                                            + frames[k, i, 2] * start_local[j, 2])
            ends[j, i] = origins[k, i] + (frames[k, i, 0] * end_local[j, 0]
                                          + frames[k, i, 1] * end_local[j, 1]
                                          + frames[k, i, 2] * end_local[j, 2])
    if tip_joint >= 0:
        k = tip_joint
        for i in range(3):
            tip[i] = origins[k, i] + (frames[k, i, 0] * tip_local[0] + frames[k, i, 1] * tip_local[1]
                                      + frames[k, i, 2] * tip_local[2])
            for c2 in range(3):
                tip_rotation[i, c2] = (frames[k, i, 0] * tip_rotation_local[0, c2]
                                       + frames[k, i, 1] * tip_rotation_local[1, c2]
                                       + frames[k, i, 2] * tip_rotation_local[2, c2])


@njit(cache=True)
def chain_segments(q: np.ndarray, rotations: np.ndarray, translations: np.ndarray,
                   axes: np.ndarray, start_local: np.ndarray, end_local: np.ndarray,
                   seg_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`chain_kinematics` without the tip and the Jacobians: (starts, ends), shapes
    (L, 3) [m]. (A call from Python with a (6, 0) Jacobian would type it C-contiguous, the
    tick's is Fortran-ordered: a second compiled version.)"""
    n_seg = seg_index.shape[0]
    starts = np.empty((n_seg, 3))
    ends = np.empty((n_seg, 3))
    chain_kinematics(q, rotations, translations, axes, start_local, end_local, seg_index,
                     np.zeros(3), np.eye(3), -1, starts, ends, np.zeros(3), np.eye(3),
                     np.zeros((0, 6)).T)
    return starts, ends


@njit(cache=True)
def chain_step(q: np.ndarray, qdot: np.ndarray, dt: float, lower: np.ndarray,
               upper: np.ndarray, rotations: np.ndarray, translations: np.ndarray,
               axes: np.ndarray, start_local: np.ndarray, end_local: np.ndarray,
               seg_index: np.ndarray, tip_local: np.ndarray, tip_rotation_local: np.ndarray,
               tip_joint: int, q_next: np.ndarray, starts: np.ndarray, ends: np.ndarray,
               tip: np.ndarray, tip_rotation: np.ndarray, jacobian: np.ndarray) -> None:
    """:func:`euler_step` of ``q`` into ``q_next`` (n,), then :func:`chain_kinematics` at
    it, in one call (``Kinematics.advance``)."""
    _euler_into(q, qdot, dt, lower, upper, q_next)
    chain_kinematics(q_next, rotations, translations, axes, start_local, end_local, seg_index,
                     tip_local, tip_rotation_local, tip_joint, starts, ends, tip, tip_rotation,
                     jacobian)


# ------------------------------------------------------------------ joint limits
@njit(cache=True)
def _cap(q: float, limit: float, dt: float, toward: float) -> float:
    """(limit - q)/dt, nudged by ulps so that q + cap dt lands on the limit's side of it."""
    cap = (limit - q) / dt
    for _ in range(4):
        past = (q + cap * dt > limit) if toward < 0 else (q + cap * dt < limit)
        if not past:
            break
        cap = np.nextafter(cap, toward)
    return cap


@njit(cache=True, inline="always")
def _raised_cosine(s: float) -> float:
    """``0.5 (1 + cos(π s))`` of an s clamped to [0, 1], eq. 3.12: 1 at 0 and 0 at 1
    without calling the cosine, the same bits (cos 0 = 1 and cos π = -1 in floating point;
    most joints and obstacles are beyond their band: :func:`joint_bounds` at 50 joints
    took 0.57 against 1.96 µs); a NaN stays NaN."""
    if s == 0.0:
        return 1.0
    if s == 1.0:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * s))


@njit(cache=True)
def joint_bounds(q: np.ndarray, lower_limit: np.ndarray, upper_limit: np.ndarray,
                 middle: np.ndarray, band: np.ndarray, limited: np.ndarray, locked: np.ndarray,
                 max_velocity: float, dt: float, gain: float, smooth: bool
                 ) -> np.ndarray:
    """Velocity bounds and activations of :meth:`hyperik_pin.tasks.JointLimitTask.bounds`.

    Every bound is within ``±max_velocity``, also for a ``q`` past a limit (a measured
    one): that joint gets the velocity back toward its range, at most ``max_velocity``.

    Args:
        q: Joint angles (n,) [rad].
        lower_limit, upper_limit, middle: The limits and their middle, 0 where unlimited.
        band: Activation band per joint [rad] (> 0).
        limited, locked: Joints with limits; joints held at zero velocity.

    Returns:
        The bounds' lower, upper and activation as the rows of one (3, n) table.
    """
    n = q.shape[0]
    table = np.empty((3, n))
    for i in range(n):
        h_up = h_lo = 0.0
        if limited[i]:
            d_up, d_lo = upper_limit[i] - q[i], q[i] - lower_limit[i]
            if smooth:  # eq. 3.12 with d_m = 0, d_i = band
                width = max(band[i], 1e-12)
                h_up = _raised_cosine(min(max(d_up / width, 0.0), 1.0))
                h_lo = _raised_cosine(min(max(d_lo / width, 0.0), 1.0))
            else:  # eq. 3.4
                h_up = 1.0 if d_up < band[i] else 0.0
                h_lo = 1.0 if d_lo < band[i] else 0.0
        hi = (1.0 - h_up) * max_velocity
        lo = (h_lo - 1.0) * max_velocity
        if limited[i]:  # never step past a limit (Euler step, eq. 2.3)
            hi = min(hi, _cap(q[i], upper_limit[i], dt, -np.inf))
            lo = max(lo, _cap(q[i], lower_limit[i], dt, np.inf))
        if lo > hi:  # narrow range, a start on the limit or past it: meet inside the range
            push = -gain * (q[i] - middle[i])
            meet = min(max(push, (lower_limit[i] - q[i]) / dt), (upper_limit[i] - q[i]) / dt)
            # within the velocity bound: a q past a limit returns at up to max_velocity,
            # over as many ticks as that takes (inside the range 0 is in both intervals,
            # so the clamp keeps the step inside the range)
            lo = hi = min(max(meet, -max_velocity), max_velocity)
        if locked[i]:
            lo = hi = 0.0
        table[0, i], table[1, i], table[2, i] = lo, hi, max(h_up, h_lo)
    return table


@njit(cache=True)
def _critical_points_into(first: np.ndarray, clearance: np.ndarray, point_index: np.ndarray,
                          link_points: np.ndarray, obstacle_points: np.ndarray,
                          normals: np.ndarray, best: np.ndarray, link: np.ndarray,
                          p_link: np.ndarray, p_obs: np.ndarray, normal: np.ndarray) -> None:
    """:func:`critical_points` into the caller's arrays."""
    for k in range(clearance.shape[0]):
        j = first[k]
        best[k] = clearance[k, j]
        link[k] = j if math.isfinite(best[k]) else -1
        row = point_index[k, j]
        for c in range(3):
            p_link[k, c] = link_points[row, c] if row >= 0 else 0.0
            p_obs[k, c] = obstacle_points[row, c] if row >= 0 else 0.0
            normal[k, c] = normals[row, c] if row >= 0 else 0.0


@njit(cache=True)
def critical_points(first: np.ndarray, clearance: np.ndarray, point_index: np.ndarray,
                    link_points: np.ndarray, obstacle_points: np.ndarray, normals: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`critical_pairs` when each obstacle's first nearest link ``first`` (O,) is
    known (the sphere kernel's scan): the same outputs, without scanning the table."""
    n_obs = clearance.shape[0]
    best = np.empty(n_obs)
    link = np.empty(n_obs, dtype=np.int64)
    p_link = np.empty((n_obs, 3))
    p_obs = np.empty((n_obs, 3))
    normal = np.empty((n_obs, 3))
    _critical_points_into(first, clearance, point_index, link_points, obstacle_points, normals,
                          best, link, p_link, p_obs, normal)
    return best, link, p_link, p_obs, normal


@njit(cache=True)
def critical_pairs(clearance: np.ndarray, point_index: np.ndarray, link_points: np.ndarray,
                   obstacle_points: np.ndarray, normals: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each obstacle's nearest link (the first of ties; a NaN counts as nearest, as in
    ``np.argmin``), its clearance and its pair's points and normal (rows ``point_index``
    of the pair arrays; zero for a pair without points); link -1 where the clearance is
    not finite."""
    n_obs, n_links = clearance.shape
    first = np.zeros(n_obs, dtype=np.int64)
    for k in range(n_obs):
        j = 0
        for i in range(n_links):
            d = clearance[k, i]
            if math.isnan(d):
                j = i
                break
            if d < clearance[k, j]:
                j = i
        first[k] = j
    return critical_points(first, clearance, point_index, link_points, obstacle_points, normals)


@njit(cache=True)
def reduced_jacobians(points: np.ndarray, links: np.ndarray, directions: np.ndarray,
                      joint_jacobian: np.ndarray, support: np.ndarray) -> np.ndarray:
    r""":math:`d^T J_p = d^T v_j + (p \times d)^T \omega_j` of points fixed to links, masked by
    the joints that support each link (:meth:`hyperik_pin.Kinematics.reduced_jacobians`).

    Args:
        points, directions: (m, 3) [m], unit directions.
        links: Link of each point, shape (m,).
        joint_jacobian: World-frame joint Jacobian [v at the origin; ω], shape (6, n).
        support: True where a joint moves a link, shape (L, n).
    """
    m, n = points.shape[0], joint_jacobian.shape[1]
    out = np.empty((m, n))  # every entry written by _reduced_row
    for r in range(m):
        _reduced_row(out[r], points[r], directions[r], links[r], joint_jacobian, support)
    return out


@njit(cache=True, inline="always")
def _reduced_row(out: np.ndarray, point: np.ndarray, direction: np.ndarray, link: int,
                 joint_jacobian: np.ndarray, support: np.ndarray) -> None:
    """One row of :func:`reduced_jacobians` into ``out`` (n,), every entry of it (zero
    for the joints that do not support ``link``)."""
    px, py, pz = point[0], point[1], point[2]
    dx, dy, dz = direction[0], direction[1], direction[2]
    cx, cy, cz = py * dz - pz * dy, pz * dx - px * dz, px * dy - py * dx  # p x d
    for j in range(joint_jacobian.shape[1]):  # a select, not a branch: the loop vectorises
        row = (dx * joint_jacobian[0, j] + dy * joint_jacobian[1, j]
               + dz * joint_jacobian[2, j] + cx * joint_jacobian[3, j]
               + cy * joint_jacobian[4, j] + cz * joint_jacobian[5, j])
        out[j] = row if support[link, j] else 0.0


@njit(cache=True, inline="always")
def _tip_row(out: np.ndarray, axis: int, tip: np.ndarray, joint_jacobian: np.ndarray,
             support: np.ndarray) -> None:
    r"""Row ``axis`` (0-5) of the tip Jacobian in the world-aligned tip frame into ``out``
    (n,), which is zero: from the world-frame joint Jacobians (Pinocchio's ``data.J``) and
    the tip position, :math:`v_p = v_O - p \times \omega`, as Pinocchio's
    ``getFrameJacobian(..., LOCAL_WORLD_ALIGNED)`` forms it; ``support`` (n,): the joints
    that move the tip. (:func:`_reduced_row` with a unit direction gives the same row in
    another order of operations, so not Pinocchio's to the last bit.)"""
    px, py, pz = tip[0], tip[1], tip[2]
    for j in range(joint_jacobian.shape[1]):
        if support[j]:
            wx, wy, wz = joint_jacobian[3, j], joint_jacobian[4, j], joint_jacobian[5, j]
            if axis == 0:
                out[j] = joint_jacobian[0, j] - (py * wz - pz * wy)
            elif axis == 1:
                out[j] = joint_jacobian[1, j] - (pz * wx - px * wz)
            elif axis == 2:
                out[j] = joint_jacobian[2, j] - (px * wy - py * wx)
            else:
                out[j] = joint_jacobian[axis, j]


@njit(cache=True)
def tip_jacobian(joint_jacobian: np.ndarray, tip: np.ndarray, support: np.ndarray,
                 out: np.ndarray) -> None:
    """The tip Jacobian [v; omega] in the world-aligned tip frame into ``out`` (6, n):
    every row of :func:`_tip_row`."""
    out[:] = 0.0
    for axis in range(6):
        _tip_row(out[axis], axis, tip, joint_jacobian, support)


@njit(cache=True)
def stack_rows(near_obs: np.ndarray, near_links: np.ndarray, point_index: np.ndarray,
                   pair_points: np.ndarray, pair_normals: np.ndarray, pair_clearance: np.ndarray,
                   clearance: np.ndarray, critical_link: np.ndarray, link_point: np.ndarray,
                   normal: np.ndarray, joint_jacobian: np.ndarray, support: np.ndarray,
                   critical: np.ndarray, influence: np.ndarray, safety: np.ndarray,
                   obstacle_gain: float, damper_gain: float, escape: bool, guard: bool,
                   tip_support: np.ndarray, axes: np.ndarray, tip: np.ndarray,
                   target_position: np.ndarray, target_velocity: np.ndarray, pose_gain: float
                   ):  # type: ignore[no-untyped-def]
    r"""The two levels of the default stack, stacked as :func:`solve_recursive` reads them
    (``Controller.step``'s compiled path; the same rows as
    :meth:`hyperik_pin.Controller.build_problem` with the default tasks).

    - Near pairs (``near_obs``, ``near_links``, row-major): their clearance and reduced
      Jacobian :math:`n^T J_p` (3.8) from the pair tables.
    - Obstacles, equalities (``escape``, the recursive solvers): each obstacle within
      d_i, in order, its critical pair's :math:`J_{d0}`, escape velocity
      :math:`k_{obs}(d_i - d)` and activation (3.12). Inequalities (``guard``, and
      ``hqp``'s rows): each near pair's velocity damper
      :math:`\dot d \ge -\xi (d - d_s)/(d_i - d_s)`.
    - Tip: rows ``axes`` of the tip Jacobian (:func:`_tip_row`, from ``joint_jacobian``,
      ``tip`` and ``tip_support``), target :math:`\dot x_d + K (x_d - x)`.

    Returns:
        (eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, near clearance (m,), near
        J_d (m, n), activation of every obstacle (O,)).
    """
    n = joint_jacobian.shape[1]
    n_obs = clearance.shape[0]
    m = near_obs.shape[0]
    near_clear = np.empty(m)
    near_j = np.empty((m, n))  # every entry written by _reduced_row
    for r in range(m):
        k, link = near_obs[r], near_links[r]
        near_clear[r] = pair_clearance[k, link]
        row = point_index[k, link]
        if row < 0:
            raise ValueError("a near pair has no critical points")
        _reduced_row(near_j[r], pair_points[row], pair_normals[row], link, joint_jacobian,
                     support)
    alpha = np.empty(n_obs)
    active = 0
    for k in range(n_obs):  # eq. 3.12, as activation.cosine_activation
        width = max(influence[k] - critical[k], 1e-12)
        s = min(max((clearance[k] - critical[k]) / width, 0.0), 1.0)
        alpha[k] = _raised_cosine(s)
        active += escape and clearance[k] < influence[k]
    k_pose = axes.shape[0]
    rows = active + k_pose
    eq_a = np.zeros((rows, n))
    eq_b = np.empty(rows)
    eq_w = np.empty(rows)
    r = 0
    for k in range(n_obs):
        if escape and clearance[k] < influence[k]:
            _reduced_row(eq_a[r], link_point[k], normal[k], critical_link[k], joint_jacobian,
                         support)
            eq_b[r] = obstacle_gain * (influence[k] - clearance[k])
            eq_w[r] = alpha[k]
            r += 1
    for i in range(k_pose):
        axis = axes[i]
        _tip_row(eq_a[r], axis, tip, joint_jacobian, tip_support)
        eq_b[r] = target_velocity[axis] + pose_gain * (target_position[axis] - tip[axis])
        eq_w[r] = 1.0
        r += 1
    eq_off = np.array([0, active, rows], dtype=np.int64)
    p = m if guard else 0
    in_c = np.empty((p, n))
    in_lo = np.empty(p)
    in_hi = np.full(p, np.inf)
    for r in range(p):
        k = near_obs[r]
        in_c[r] = near_j[r]
        in_lo[r] = -damper_gain * (near_clear[r] - safety[k]) / (influence[k] - safety[k])
    in_off = np.array([0, p, p], dtype=np.int64)
    return eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, near_clear, near_j, alpha


@njit(cache=True)
def solve_recursive(eq_a: np.ndarray, eq_b: np.ndarray, eq_w: np.ndarray, eq_off: np.ndarray,
                    in_c: np.ndarray, in_lo: np.ndarray, in_hi: np.ndarray, in_off: np.ndarray,
                    lower: np.ndarray, upper: np.ndarray, exact: bool, weighted: bool,
                    epsilon: float, max_damping: float, max_saturation_passes: int,
                    max_inequality_passes: int, inequality_tolerance: float):  # type: ignore[no-untyped-def]
    """A whole recursive solve (``RecursiveSolver.solve``): passes down the stack, with the
    inequality rows the result violates held at their bound and the stack solved again
    (the highest violated level first), and the figures of the report.

    Args:
        eq_a, eq_b, eq_w, eq_off: Every level's equality rows (R, n), targets (R,) and
            activations (R,), each row and target weighted by its activation here; level k
            is rows ``eq_off[k]:eq_off[k + 1]``.
        in_c, in_lo, in_hi, in_off: Every level's inequality rows (P, n) and bounds (P,),
            level k is rows ``in_off[k]:in_off[k + 1]``.
        lower, upper: Velocity bounds (n,).

    Returns:
        (qdot clipped to the bounds, rank (K,), σ_min (K,), λ (K,), saturation passes,
        equality residual ``|A qdot - b|`` (K,), ``|b|`` (K,), inequality slack
        ``|max(0, l - C qdot, C qdot - u)|`` (K,), rows that acted (activated equality rows
        and held inequality rows) (K,), joints at a bound (to 1e-9) (n,), their count,
        and the number of finite bounds).
    """
    n = lower.shape[0]
    n_levels = eq_off.shape[0] - 1
    weighted_a = np.empty((eq_a.shape[0], n))
    weighted_b = np.empty(eq_b.shape[0])
    for i in range(eq_a.shape[0]):
        for j in range(n):
            weighted_a[i, j] = eq_a[i, j] * eq_w[i]
        weighted_b[i] = eq_b[i] * eq_w[i]
    eq_a = weighted_a
    eq_b = weighted_b
    n_in = in_c.shape[0]
    rates = np.empty(n_in)  # the inequality rows' rates C qdot
    active = np.zeros(n_in, dtype=np.bool_)
    values = np.zeros(n_in)
    passes = 0
    qdot = np.zeros(n)
    ranks = np.zeros(n_levels, dtype=np.int64)
    smins = np.zeros(n_levels)
    damps = np.zeros(n_levels)
    for _ in range(max_inequality_passes):
        rows = eq_a.shape[0]
        for i in range(n_in):
            rows += active[i]
        a = np.empty((rows, n))
        b = np.empty(rows)
        w = np.empty(rows)
        off = np.zeros(n_levels + 1, dtype=np.int64)
        r = 0
        for k in range(n_levels):
            for i in range(eq_off[k], eq_off[k + 1]):
                a[r] = eq_a[i]
                b[r], w[r] = eq_b[i], eq_w[i]
                r += 1
            for i in range(in_off[k], in_off[k + 1]):
                if active[i]:
                    a[r] = in_c[i]
                    b[r], w[r] = values[i], 1.0
                    r += 1
            off[k + 1] = r
        qdot, ranks, smins, damps, used = solve_stack(a, b, w, off, lower, upper, exact, weighted,
                                                      epsilon, max_damping, max_saturation_passes)
        passes += used
        added = False
        for k in range(n_levels):
            lo, hi = in_off[k], in_off[k + 1]
            if hi == lo:
                continue
            _dots_into(in_c[lo:hi], qdot, rates[lo:hi])
            for i in range(lo, hi):
                rate = rates[i]
                below, above = in_lo[i] - rate, rate - in_hi[i]
                if not active[i] and max(below, above) > inequality_tolerance:
                    active[i] = True
                    values[i] = in_lo[i] if below > above else in_hi[i]
                    added = True
            if added:
                break  # the highest violated level first, then solve again
        if not added:
            break
    for i in range(n):  # rounding only
        qdot[i] = min(max(qdot[i], lower[i]), upper[i])
    residual = np.zeros(n_levels)
    target_norm = np.zeros(n_levels)
    slack = np.zeros(n_levels)
    eq_rates = _dots_into(eq_a, qdot, np.empty(eq_a.shape[0]))
    _dots_into(in_c, qdot, rates)
    for k in range(n_levels):
        for i in range(eq_off[k], eq_off[k + 1]):
            gap = eq_rates[i] - eq_b[i]
            residual[k] += gap * gap
            target_norm[k] += eq_b[i] * eq_b[i]
        for i in range(in_off[k], in_off[k + 1]):
            rate = rates[i]
            excess = max(0.0, max(in_lo[i] - rate, rate - in_hi[i]))
            slack[k] += excess * excess
        residual[k] = math.sqrt(residual[k])
        target_norm[k] = math.sqrt(target_norm[k])
        slack[k] = math.sqrt(slack[k])
    n_active = np.zeros(n_levels, dtype=np.int64)  # rows that acted: activated or held
    for k in range(n_levels):
        for i in range(eq_off[k], eq_off[k + 1]):
            n_active[k] += eq_w[i] > 0.0
        for i in range(in_off[k], in_off[k + 1]):
            n_active[k] += active[i]
    saturated = np.zeros(n, dtype=np.bool_)
    n_sat = 0
    finite = 0
    for i in range(n):
        saturated[i] = qdot[i] >= upper[i] - 1e-9 or qdot[i] <= lower[i] + 1e-9
        n_sat += saturated[i]
        finite += math.isfinite(lower[i]) + math.isfinite(upper[i])
    return (qdot, ranks, smins, damps, passes, residual, target_norm, slack, n_active, saturated,
            n_sat, finite)


@njit(cache=True)
def closing_in(clearance: np.ndarray, jacobians: np.ndarray, obstacles: np.ndarray,
               critical: np.ndarray, qdot: np.ndarray, dt: float) -> bool:
    r"""Is the obstacle level not being kept (``Controller._clearance_infeasible``)? Some
    near pair ``r`` (clearance (m,), J_d (m, n), obstacle (m,)) is below its obstacle's d_m
    (``critical`` (O,)) and still closing in, :math:`\dot d = J_d \dot q < -10^{-9}`, or
    the step takes it through the surface, :math:`d + \dot d\,dt < 0`."""
    rates = _dots_into(jacobians, qdot, np.empty(clearance.shape[0]))
    for r in range(clearance.shape[0]):
        if ((clearance[r] < critical[obstacles[r]] and rates[r] < -1e-9)
                or clearance[r] + rates[r] * dt < 0.0):
            return True
    return False


#: Level status codes of :func:`level_figures`, in ``RecursiveSolver.solution``'s order.
STATUS_OK, STATUS_EMPTY, STATUS_DEGRADED, STATUS_INFEASIBLE = 0, 1, 2, 3
#: Relative residual below which an equality level is met (``level_status``).
LEVEL_TOLERANCE = 1e-6


@njit(cache=True)
def level_figures(eq_off: np.ndarray, in_off: np.ndarray, acted: np.ndarray, ranks: np.ndarray,
                  smins: np.ndarray, damps: np.ndarray, residual: np.ndarray,
                  target_norm: np.ndarray, slack: np.ndarray, inequality_tolerance: float,
                  infeasible_tolerance: float, figures: np.ndarray, levels: np.ndarray
                  ) -> None:
    """:func:`solve_recursive`'s per-level report into ``figures`` (K, 3): σ_min, λ and
    the residual (the equality residual, or the inequality slack if larger); and ``levels``
    (K, 4): rows, rows that acted, rank and the status code (``STATUS_*``: ``empty``
    without rows; ``degraded`` when the equality residual exceeds :data:`LEVEL_TOLERANCE`
    relative to max(1, |b|); for inequality rows, ``infeasible`` when their slack exceeds
    ``infeasible_tolerance``, ``degraded`` when an otherwise met level's slack exceeds
    ``inequality_tolerance``). ``RecursiveSolver.solution`` reads both."""
    for k in range(eq_off.shape[0] - 1):
        inequalities = in_off[k + 1] - in_off[k]
        rows = eq_off[k + 1] - eq_off[k] + inequalities
        res, gap = residual[k], slack[k]
        if rows == 0:
            code = STATUS_EMPTY
        elif res <= LEVEL_TOLERANCE * max(1.0, target_norm[k]):
            code = STATUS_OK
        else:
            code = STATUS_DEGRADED
        if inequalities:
            if gap > infeasible_tolerance:
                code = STATUS_INFEASIBLE
            elif gap > inequality_tolerance and code == STATUS_OK:
                code = STATUS_DEGRADED  # met up to the damping of a near-singular row
            if gap > res:  # Python's max(res, gap)
                res = gap
        figures[k, 0], figures[k, 1], figures[k, 2] = smins[k], damps[k], res
        levels[k, 0], levels[k, 1], levels[k, 2], levels[k, 3] = rows, acted[k], ranks[k], code


@njit(cache=True)
def solve_recursive_figures(eq_a: np.ndarray, eq_b: np.ndarray, eq_w: np.ndarray,
                            eq_off: np.ndarray, in_c: np.ndarray, in_lo: np.ndarray,
                            in_hi: np.ndarray, in_off: np.ndarray, lower: np.ndarray,
                            upper: np.ndarray, exact: bool, weighted: bool, epsilon: float,
                            max_damping: float, max_saturation_passes: int,
                            max_inequality_passes: int, inequality_tolerance: float,
                            infeasible_tolerance: float):  # type: ignore[no-untyped-def]
    """:func:`solve_recursive` with its report as :func:`level_figures`: (qdot, figures,
    levels, joints at a bound, counts: saturation passes, joints at a bound, finite
    bounds)."""
    (qdot, ranks, smins, damps, passes, residual, target_norm, slack, acted, saturated,
     n_sat, finite) = solve_recursive(eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off,
                                      lower, upper, exact, weighted, epsilon, max_damping,
                                      max_saturation_passes, max_inequality_passes,
                                      inequality_tolerance)
    n_levels = eq_off.shape[0] - 1
    figures = np.empty((n_levels, 3))
    levels = np.empty((n_levels, 4), dtype=np.int64)
    level_figures(eq_off, in_off, acted, ranks, smins, damps, residual, target_norm, slack,
                  inequality_tolerance, infeasible_tolerance, figures, levels)
    return qdot, figures, levels, saturated, np.array([passes, n_sat, finite], dtype=np.int64)


@njit(cache=True)
def hand_out(qdot: np.ndarray, bounds: np.ndarray, alpha: np.ndarray, saturated: np.ndarray,
             near_clear: np.ndarray, near_j: np.ndarray, out_qdot: np.ndarray,
             out_bounds: np.ndarray, out_alpha: np.ndarray, out_saturated: np.ndarray,
             out_near_clear: np.ndarray, out_near_j: np.ndarray) -> None:
    """A tick kernel's results into the caller's arrays (:func:`recursive_tick`,
    ``_cascade.hqp_tick``): the near pairs' into the first m rows of theirs."""
    out_qdot[:] = qdot
    out_bounds[:] = bounds
    out_alpha[:] = alpha
    out_saturated[:] = saturated
    out_near_clear[:near_clear.shape[0]] = near_clear
    out_near_j[:near_j.shape[0]] = near_j


@njit(cache=True)
def recursive_tick(q: np.ndarray, joint_values: np.ndarray, joint_flags: np.ndarray,
                   near_obs: np.ndarray, near_links: np.ndarray, point_index: np.ndarray,
                   pair_points: np.ndarray, pair_normals: np.ndarray, pair_clearance: np.ndarray,
                   clearance: np.ndarray, critical_link: np.ndarray, link_point: np.ndarray,
                   normal: np.ndarray, joint_jacobian: np.ndarray, support: np.ndarray,
                   obstacle_values: np.ndarray, tip_support: np.ndarray, axes: np.ndarray,
                   tip: np.ndarray, target_position: np.ndarray, target_velocity: np.ndarray,
                   constants: np.ndarray, exact: bool, weighted: bool, epsilon: float,
                   max_damping: float, max_saturation_passes: int, max_inequality_passes: int,
                   inequality_tolerance: float, infeasible_tolerance: float,
                   out_qdot: np.ndarray, out_bounds: np.ndarray, out_alpha: np.ndarray,
                   out_saturated: np.ndarray, out_near_clear: np.ndarray,
                   out_near_j: np.ndarray, out_reals: np.ndarray, out_ints: np.ndarray) -> None:
    r"""The solve of one tick of ``exact`` or ``successive`` with the default tasks, in one
    call: :func:`joint_bounds`, :func:`stack_rows` (escape rows, the guard's dampers if
    ``guard``, the tip), :func:`solve_recursive`, and the first-order check of
    ``Controller._clearance_infeasible`` on the result.

    The inputs that follow the tasks and settings come packed (each argument of a
    compiled call costs about 80 ns, an array, or 10-15 ns, a number, measured; 53
    arguments took a 13-joint tick of 30 µs 2.8 µs): ``joint_values`` (4, n), the joint
    bounds' lower and upper limits, middle and band; ``joint_flags`` (2, n), limited and
    locked; ``obstacle_values`` (3, O), each obstacle's d_m, d_i and safety distance;
    ``constants`` (8,): the maximum joint velocity, dt, the limit gain, 1 if the
    activation is smooth, the obstacle and damper gains, 1 for the guard's dampers, the
    pose gain.

    The results go to the caller's arrays (a compiled function's returned arrays cost about
    a microsecond each): ``out_qdot`` (n,); ``out_bounds`` (3, n), the bounds' lower, upper
    and activation; ``out_alpha`` (O,), each obstacle's activation; ``out_near_clear`` and
    ``out_near_j``, of which the first m rows (m near pairs) are their clearance and J_d
    (m, n); ``out_saturated`` (n,), the joints at a bound; ``out_reals`` (7,): the (2, 3)
    figures of :func:`level_figures`, then the tip's distance to the target on ``axes``
    [m]; ``out_ints`` (13,): the (2, 4) levels of :func:`level_figures`, then the counts:
    saturation passes, joints at a bound, finite bounds, 1 if :func:`closing_in`, 1 if
    qdot is finite.
    """
    lower_limit, upper_limit = joint_values[0], joint_values[1]
    middle, band = joint_values[2], joint_values[3]
    limited, locked = joint_flags[0], joint_flags[1]
    critical, influence, safety = obstacle_values[0], obstacle_values[1], obstacle_values[2]
    max_velocity, dt, limit_gain = constants[0], constants[1], constants[2]
    smooth = constants[3] != 0.0
    obstacle_gain, damper_gain = constants[4], constants[5]
    guard = constants[6] != 0.0
    pose_gain = constants[7]
    out_figures = out_reals[:6].reshape((2, 3))
    out_levels = out_ints[:8].reshape((2, 4))
    bounds = joint_bounds(q, lower_limit, upper_limit, middle, band, limited, locked,
                          max_velocity, dt, limit_gain, smooth)
    (eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, near_clear, near_j,
     alpha) = stack_rows(near_obs, near_links, point_index, pair_points, pair_normals,
                         pair_clearance, clearance, critical_link, link_point, normal,
                         joint_jacobian, support, critical, influence, safety, obstacle_gain,
                         damper_gain, True, guard, tip_support, axes, tip, target_position,
                         target_velocity, pose_gain)
    (qdot, ranks, smins, damps, passes, residual, target_norm, slack, acted, saturated,
     n_sat, finite) = solve_recursive(eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off,
                                      bounds[0], bounds[1], exact, weighted, epsilon,
                                      max_damping, max_saturation_passes,
                                      max_inequality_passes, inequality_tolerance)
    level_figures(eq_off, in_off, acted, ranks, smins, damps, residual, target_norm, slack,
                  inequality_tolerance, infeasible_tolerance, out_figures, out_levels)
    infeasible = closing_in(near_clear, near_j, near_obs, critical, qdot, dt)
    hand_out(qdot, bounds, alpha, saturated, near_clear, near_j, out_qdot, out_bounds,
             out_alpha, out_saturated, out_near_clear, out_near_j)
    out_ints[8], out_ints[9], out_ints[10], out_ints[11] = passes, n_sat, finite, infeasible
    out_ints[12] = all_finite(qdot)
    out_reals[6] = axes_distance(target_position, tip, axes)


# ------------------------------------------------------------------ hierarchical QP
@njit(cache=True)
def complement_basis(row_basis: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) of the orthogonal complement of the rows of
    ``row_basis`` (r, n), shape (n, max(n - r, 0)): Householder reflections of
    ``row_basis.T`` accumulated explicitly (a complete QR)."""
    r, n = row_basis.shape
    q = np.eye(n)
    v_all = np.ascontiguousarray(row_basis.T)  # (n, r)
    for k in range(min(r, n)):  # more rows than n (rounding) leave no complement
        m = n - k
        v = np.empty(m)
        for i in range(m):
            v[i] = v_all[k + i, k]
        norm = math.sqrt(_dot(v, v))
        if norm == 0.0:
            continue
        v[0] += math.copysign(norm, v[0]) if v[0] != 0.0 else norm
        beta = 2.0 / _dot(v, v)
        for j in range(k, r):  # v_all[k:, k:] -= beta v (v^T v_all[k:, k:])
            coeff = 0.0
            for i in range(m):
                coeff += v[i] * v_all[k + i, j]
            coeff *= beta
            for i in range(m):
                v_all[k + i, j] -= coeff * v[i]
        # q[:, k:] -= beta (q[:, k:] v) v^T, the rows' sums four at a time (each in order)
        coeffs = _dots_into(q[:, k:], v, np.empty(n))
        for i in range(n):
            coeff = coeffs[i] * beta
            qi = q[i, k:]
            for j in range(m):
                qi[j] -= coeff * v[j]
    return np.ascontiguousarray(q[:, r:])


@njit(cache=True)
def _min_norm_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum-norm least-squares solution of ``a x = b`` (rank by the relative tolerance
    of the truncated inverse)."""
    m, n = a.shape
    x = np.zeros(n)
    if m == 0 or n == 0:
        return x
    u, s, vt = thin_svd(a)
    tiny = max(RANK_TOLERANCE * s[0], ABSOLUTE_RANK_TOLERANCE)
    for k in range(s.shape[0]):
        if s[k] <= tiny:
            break
        coeff = 0.0
        for i in range(m):
            coeff += u[i, k] * b[i]
        coeff /= s[k]
        for j in range(n):
            x[j] += coeff * vt[k, j]
    return x


#: ``hqp`` tries a level's QP with :func:`least_squares_active_set` only when its
#: objective has at most this many rows (the minimum-norm level always): each step solves
#: a least squares of that many rows, and above some size the backend's QP is cheaper.
#: Measured on the latency benchmark's captured ticks, the compiled cascade on the ticks
#: whose obstacle level needs its QP (its dampers with their slacks): 163 µs (median) at
#: 50 joints and 100 spheres (17-21 rows), 347, 407 and 569 µs at 100 joints and 100
#: spheres (16-23, 24-31 and 32-39 rows), where handing the tick to the Python cascade and
#: its backend gave those runs a p99 of 1500 and 2363 µs (301 and 1034 with 40 here); at
#: 200 joints and 100 spheres the level's 110-120 rows took 12.7 ms by the active set,
#: more than the backend's tick (p99 about 8 ms), so they stay with it. 40 is a choice
#: between those points, not a measured crossover. It was 16 until fc7ecf0 took the
#: active set's dot products out of single chains.
ACTIVE_SET_ROWS = 40


@njit(cache=True)
def least_squares_active_set(g: np.ndarray, r: np.ndarray, matrix: np.ndarray,
                             low: np.ndarray, high: np.ndarray, y0: np.ndarray,
                             tolerance: float, max_iterations: int, identity: bool
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    r"""``min ||G y - r||² s.t. low <= M y <= high`` by a primal active set from ``y0``.

    A level of ``hqp`` in closed form (``HierarchicalQPSolver``): the tip level's
    :math:`\|A(x + Zz) - b\|^2` with its slacks, or the minimum-norm level's
    :math:`\|x + Zz\|^2` (``G = I``). ``y0`` must keep every row. Each iteration takes the
    minimum-norm step to the minimiser on the working set's rows,
    :math:`p = (G P_W)^+ (r - G y)` with :math:`P_W` the projector onto their null space
    (zero curvature directions get no step: ``G`` may be rank-deficient), and stops at the
    first row it would cross, which joins the set; at a minimiser of the set the row with
    the most negative multiplier leaves it, and with none the point is optimal (the KKT
    conditions of a convex QP, checked: the gradient must be a combination of the set's
    rows). A row blocks only with a rate along the step that is not rounding (relative to
    the row and the step) and only if it is independent of the set; otherwise the call
    hands over (``ok`` False) rather than work with a dependent set.

    Args:
        g, r: (q, m), (q,). matrix, low, high: rows (k, m) and their bounds (k,), ``±inf``
            allowed. y0: (m,). tolerance: how far a row may miss its bound, and the
            multiplier counted as zero. max_iterations: cap, after which ``ok`` is False.
            identity: ``G`` is the identity (the step is then ``P_W e``, no SVD).

    Returns:
        (y (m,), binding rows (k,), multipliers (k,) in the sign convention of the QP
        backends (> 0 at ``high``, < 0 at ``low``, 0 for free rows), iterations, ok): ``ok``
        only for a point that keeps every row to ``tolerance`` and meets the optimality
        conditions.
    """
    k, m = matrix.shape
    q_rows = g.shape[0]
    y = y0.copy()
    side = np.zeros(k, dtype=np.int64)  # +1: held at low, -1: held at high, 0: free
    order = np.empty(k, dtype=np.int64)  # working set, in the order rows joined it
    size = 0
    scale = 1.0
    for i in range(q_rows):
        scale = max(scale, abs(r[i]))
    for c in range(m):
        scale = max(scale, abs(y0[c]))
    row_norm = _norms_into(matrix, np.empty(k))
    for i in range(k):
        row_norm[i] = math.sqrt(row_norm[i])
    duals = np.zeros(k)
    rates = np.empty(k)  # M p and M y, every row's (the held ones' unread)
    values = np.empty(k)
    for iteration in range(max_iterations):
        e = np.empty(q_rows)  # r - G y
        if identity:  # _dot(I[i], y) is y[i] + 0.0, to the bit, for a finite y
            for i in range(q_rows):
                e[i] = r[i] - (y[i] + 0.0)
        else:
            _dots_into(g, y, e)
            for i in range(q_rows):
                e[i] = r[i] - e[i]
        q = np.zeros((m, 0))
        rr = np.zeros((0, 0))
        if size:
            rows_t = np.empty((m, size))
            for j in range(size):
                for c in range(m):
                    rows_t[c, j] = matrix[order[j], c]
            q, rr = np.linalg.qr(rows_t)  # rows^T = q rr, (m, size), (size, size)
        if identity:  # p = P_W e = e - q q^T e
            p = e.copy()
            for j in range(size):
                coeff = 0.0
                for c in range(m):
                    coeff += q[c, j] * e[c]
                for c in range(m):
                    p[c] -= coeff * q[c, j]
        else:
            gp = np.empty((q_rows, m))  # G P_W = G - (G q) q^T
            for i in range(q_rows):
                for c in range(m):
                    gp[i, c] = g[i, c]
                for j in range(size):
                    coeff = 0.0
                    for c in range(m):
                        coeff += g[i, c] * q[c, j]
                    for c in range(m):
                        gp[i, c] -= coeff * q[c, j]
            p = _min_norm_solve(gp, e)
        step = 0.0
        for c in range(m):
            step = max(step, abs(p[c]))
        if step <= 1e-12 * scale:
            grad = np.zeros(m)  # G^T (G y - r) = sum nu_j M_j^T on the working set
            if identity:  # the sum below for G = I, to the bit, for a finite e
                for c in range(m):
                    grad[c] = 0.0 - e[c]
            else:
                for i in range(q_rows):
                    for c in range(m):
                        grad[c] -= g[i, c] * e[i]
            nu = np.zeros(size)
            for j in range(size - 1, -1, -1):  # nu = rr^-1 q^T grad
                acc = 0.0
                for c in range(m):
                    acc += q[c, j] * grad[c]
                for i in range(j + 1, size):
                    acc -= rr[j, i] * nu[i]
                nu[j] = acc / rr[j, j] if rr[j, j] != 0.0 else 0.0
            # stationarity: grad = sum nu_j M_j, else the set is not what the step assumed
            gap, size_grad = 0.0, 0.0
            for c in range(m):
                acc = grad[c]
                for j in range(size):
                    acc -= nu[j] * matrix[order[j], c]
                gap = max(gap, abs(acc))
                size_grad = max(size_grad, abs(grad[c]))
            if gap > 1e-9 * max(1.0, size_grad):
                return y, side != 0, duals, iteration + 1, False
            worst, worst_j = -tolerance, -1  # lambda = side nu >= 0 at a minimiser
            for j in range(size):
                lam = side[order[j]] * nu[j]
                if lam < worst:
                    worst, worst_j = lam, j
            if worst_j < 0:
                _dots_into(matrix, y, values)
                for i in range(k):  # the point must keep every row
                    value = values[i]
                    if value < low[i] - tolerance or value > high[i] + tolerance:
                        return y, side != 0, duals, iteration + 1, False
                for j in range(size):
                    duals[order[j]] = -nu[j]
                return y, side != 0, duals, iteration + 1, True
            side[order[worst_j]] = 0
            for j in range(worst_j, size - 1):
                order[j] = order[j + 1]
            size -= 1
            continue
        p_norm = math.sqrt(_dot(p, p))
        alpha, block, block_side = 1.0, -1, 0
        _dots_into(matrix, p, rates)
        _dots_into(matrix, y, values)
        for i in range(k):
            if side[i] != 0:
                continue
            rate = rates[i]
            tiny = 1e-12 * row_norm[i] * p_norm  # a rate at the rounding of M_i p: none
            if rate > tiny and high[i] < math.inf:
                reach = (high[i] - values[i]) / rate
                if reach < alpha:
                    alpha, block, block_side = reach, i, -1
            elif rate < -tiny and low[i] > -math.inf:
                reach = (low[i] - values[i]) / rate
                if reach < alpha:
                    alpha, block, block_side = reach, i, 1
        alpha = max(alpha, 0.0)
        for c in range(m):
            y[c] += alpha * p[c]
        if block >= 0:
            if size == m:  # no room for another independent row: give up
                return y, side != 0, duals, iteration + 1, False
            coeffs = np.zeros(size)  # the blocking row's part outside the set's rows
            for j in range(size):
                for c in range(m):
                    coeffs[j] += q[c, j] * matrix[block, c]
            outside = 0.0
            for c in range(m):
                acc = matrix[block, c]
                for j in range(size):
                    acc -= coeffs[j] * q[c, j]
                outside += acc * acc
            if math.sqrt(outside) <= 1e-9 * row_norm[block]:  # dependent: hand over
                return y, side != 0, duals, iteration + 1, False
            side[block] = block_side
            order[size] = block
            size += 1
    return y, side != 0, duals, max_iterations, False


@njit(cache=True)
def carried_rows(z_basis: np.ndarray, x: np.ndarray, bounded: np.ndarray, lower_b: np.ndarray,
                 upper_b: np.ndarray, kept_matrix: np.ndarray, kept_lower: np.ndarray,
                 kept_upper: np.ndarray, kept_scale: np.ndarray, identity: bool
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rows ``hqp`` carries into a level, in ``z`` (``q = x + Z z``), relaxed to contain
    0 (``_Cascade.carried``): the bounded joints' rows of ``Z`` (a bound's row is a row of
    the identity) and the kept rows times ``Z``, without the rows that vanish in ``z``
    (norm <= 1e-12 times ``kept_scale``, 1 for a joint). ``identity``: no row was
    eliminated above, so ``Z`` is the identity (:func:`complement_basis` of no rows) and
    the kept rows are taken as they are, without the product.

    Returns:
        (matrix (k, nz), low (k,), high (k,), ids (k,)): ids are the joint for a bound and
        ``n + j`` for kept row ``j``.
    """
    n, nz = z_basis.shape
    nb, nk = bounded.shape[0], kept_matrix.shape[0]
    matrix = np.empty((nb + nk, nz))
    low = np.empty(nb + nk)
    high = np.empty(nb + nk)
    ids = np.empty(nb + nk, dtype=np.int64)
    for j in range(nb):
        matrix[j] = z_basis[bounded[j]]
    if nk and nz:
        # kept @ I to the bit when no level above eliminated a row (BLAS sums -0 to +0)
        matrix[nb:] = kept_matrix + 0.0 if identity else kept_matrix @ z_basis
    # the rows' squared norms and the kept rows' values, each summed in order, four rows
    # at a time (one sum in order is a chain of dependent additions)
    norms = _norms_into(matrix, np.empty(nb + nk))
    values = _dots_into(kept_matrix, x, np.empty(nk))
    k = 0
    for j in range(nb + nk):
        if math.sqrt(norms[j]) <= 1e-12 * (1.0 if j < nb else kept_scale[j - nb]):
            continue
        if k != j:
            matrix[k] = matrix[j]
        if j < nb:
            joint = bounded[j]
            low[k] = min(lower_b[j] - x[joint], 0.0)
            high[k] = max(upper_b[j] - x[joint], 0.0)
            ids[k] = joint
        else:
            low[k] = min(kept_lower[j - nb] - values[j - nb], 0.0)
            high[k] = max(kept_upper[j - nb] - values[j - nb], 0.0)
            ids[k] = n + j - nb
        k += 1
    return matrix[:k], low[:k], high[:k], ids[:k]


@njit(cache=True)
def keeps_rows(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, matrix: np.ndarray,
               row_lower: np.ndarray, row_upper: np.ndarray, tolerance: float) -> bool:
    """Does ``q`` (n,) keep ``lower <= q <= upper`` and ``row_lower <= matrix q <=
    row_upper`` (k rows) to ``tolerance``? (``hqp``'s feasibility test of a candidate.)"""
    for i in range(q.shape[0]):
        if q[i] < lower[i] - tolerance or q[i] > upper[i] + tolerance:
            return False
    for j in range(matrix.shape[0]):
        value = _dot(matrix[j], q)
        if value < row_lower[j] - tolerance or value > row_upper[j] + tolerance:
            return False
    return True


@njit(cache=True)
def row_figures(eq_matrix: np.ndarray, eq_target: np.ndarray, in_matrix: np.ndarray,
                in_lower: np.ndarray, in_upper: np.ndarray, q: np.ndarray,
                active_tolerance: float) -> tuple[float, float, int]:
    """A level's report figures at ``q``: ``|A q - b|``, the inequality slack
    ``|max(0, l - C q, C q - u)|`` and the inequality rows within ``active_tolerance`` of
    a bound."""
    residual = 0.0
    for i in range(eq_matrix.shape[0]):
        gap = _dot(eq_matrix[i], q) - eq_target[i]
        residual += gap * gap
    slack = 0.0
    active = 0
    for i in range(in_matrix.shape[0]):
        value = _dot(in_matrix[i], q)
        excess = max(max(in_lower[i] - value, value - in_upper[i]), 0.0)
        slack += excess * excess
        active += value <= in_lower[i] + active_tolerance or value >= in_upper[i] - active_tolerance
    return math.sqrt(residual), math.sqrt(slack), active


@njit(cache=True)
def check_level_rows(eq_matrix: np.ndarray, eq_target: np.ndarray, eq_activation: np.ndarray,
                     in_matrix: np.ndarray, in_lower: np.ndarray, in_upper: np.ndarray
                     ) -> tuple[int, int, bool]:
    """``hqp``'s checks of a level's rows in one pass: (code, row, every row kept).

    code 0: valid; 1: a non-finite matrix or target entry; 2: an inequality bound that is
    NaN, ``+inf`` below or ``-inf`` above; 3: inequality row ``row`` has lower > upper.
    A row is kept when its activation is > 0 (equalities) or a side is finite
    (inequalities).
    """
    for i in range(eq_matrix.shape[0]):
        if not math.isfinite(eq_target[i]):
            return 1, i, False
        for j in range(eq_matrix.shape[1]):
            if not math.isfinite(eq_matrix[i, j]):
                return 1, i, False
    for i in range(in_matrix.shape[0]):
        for j in range(in_matrix.shape[1]):
            if not math.isfinite(in_matrix[i, j]):
                return 1, i, False
    for i in range(in_lower.shape[0]):  # NaN fails both tests
        if not (in_lower[i] < math.inf and in_upper[i] > -math.inf):
            return 2, i, False
    for i in range(in_lower.shape[0]):
        if not in_lower[i] <= in_upper[i]:
            return 3, i, False
    kept = True
    for i in range(eq_activation.shape[0]):
        kept = kept and eq_activation[i] > 0.0
    for i in range(in_lower.shape[0]):
        kept = kept and (in_lower[i] > -math.inf or in_upper[i] < math.inf)
    return 0, -1, kept


# ------------------------------------------------------------------ keep-in spheres, shells
@njit(cache=True, inline="always")
def _unit3(x: float, y: float, z: float) -> tuple[float, float, float]:
    """``(x, y, z)`` normalised; (0, 0, 1) for a vector of norm <= 1e-12."""
    norm = math.sqrt(x * x + y * y + z * z)
    if norm <= 1e-12:
        return 0.0, 0.0, 1.0
    return x / norm, y / norm, z / norm


@njit(cache=True)
def _shell_part(c: np.ndarray, big_r: float, shell: bool, a: np.ndarray, b: np.ndarray,
                r: float, clip_a: bool, clip_b: bool, out: np.ndarray) -> float:
    """One part [a, b] of a link against a keep-in sphere or a shell (``shell``: it has a
    zone): its clearance, with the link point, sphere point and normal in ``out`` (3, 3).
    The rule of :meth:`hyperik_pin.obstacles.DistanceEngine._attractive_part`."""
    vx, vy, vz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    ra = math.sqrt((a[0] - c[0]) ** 2 + (a[1] - c[1]) ** 2 + (a[2] - c[2]) ** 2)
    rb = math.sqrt((b[0] - c[0]) ** 2 + (b[1] - c[1]) ** 2 + (b[2] - c[2]) ** 2)
    vv = max(vx * vx + vy * vy + vz * vz, _EPS)
    t_near = ((c[0] - a[0]) * vx + (c[1] - a[1]) * vy + (c[2] - a[2]) * vz) / vv
    t_near = min(max(t_near, 0.0), 1.0)
    nx, ny, nz = a[0] + t_near * vx, a[1] + t_near * vy, a[2] + t_near * vz
    rho_near = math.sqrt((nx - c[0]) ** 2 + (ny - c[1]) ** 2 + (nz - c[2]) ** 2)
    ra_ok = ra if (not clip_a or not shell) else -math.inf
    rb_ok = rb if (not clip_b or not shell) else -math.inf
    far = a if ra_ok >= rb_ok else b
    rho_far = max(ra_ok, rb_ok)
    ofx, ofy, ofz = _unit3(far[0] - c[0], far[1] - c[1], far[2] - c[2])
    onx, ony, onz = _unit3(nx - c[0], ny - c[1], nz - c[2])
    rho_max = max(ra, rb)
    inside = rho_max <= big_r if shell else True
    outside = rho_near >= big_r and not inside
    crossing = not inside and not outside
    clear = math.inf
    out[:] = 0.0
    if inside and math.isfinite(rho_far):  # must stay inside
        clear = big_r - rho_far - r
        out[0, 0], out[0, 1], out[0, 2] = far[0] - r * ofx, far[1] - r * ofy, far[2] - r * ofz
        out[1, 0], out[1, 1], out[1, 2] = c[0] + big_r * ofx, c[1] + big_r * ofy, c[2] + big_r * ofz
        out[2, 0], out[2, 1], out[2, 2] = -ofx, -ofy, -ofz
    clipped_near = (t_near <= 1e-12 and clip_a) or (t_near >= 1.0 - 1e-12 and clip_b)
    if outside and not clipped_near:  # outside a shell: must stay outside
        clear = rho_near - big_r - r
        out[0, 0], out[0, 1], out[0, 2] = nx - r * onx, ny - r * ony, nz - r * onz
        out[1, 0], out[1, 1], out[1, 2] = c[0] + big_r * onx, c[1] + big_r * ony, c[2] + big_r * onz
        out[2, 0], out[2, 1], out[2, 2] = onx, ony, onz
    if crossing:  # through the wall outside every zone: pushed to the nearer side
        depth_in, depth_out = rho_max - big_r, big_r - rho_near
        if depth_in <= depth_out:
            fa = a if ra >= rb else b
            ux, uy, uz = _unit3(fa[0] - c[0], fa[1] - c[1], fa[2] - c[2])
            clear = -depth_in - r
            out[0, 0], out[0, 1], out[0, 2] = fa[0], fa[1], fa[2]
            out[1, 0], out[1, 1], out[1, 2] = c[0] + big_r * ux, c[1] + big_r * uy, c[2] + big_r * uz
            out[2, 0], out[2, 1], out[2, 2] = -ux, -uy, -uz
        else:
            clear = -depth_out - r
            out[0, 0], out[0, 1], out[0, 2] = nx, ny, nz
            out[1, 0], out[1, 1], out[1, 2] = c[0] + big_r * onx, c[1] + big_r * ony, c[2] + big_r * onz
            out[2, 0], out[2, 1], out[2, 2] = onx, ony, onz
    return clear


@njit(cache=True)
def shell_pairs(center: np.ndarray, big_r: float, has_zone: bool, zone_center: np.ndarray,
                zone_radius: float, starts: np.ndarray, ends: np.ndarray, radius: np.ndarray,
                rim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every link against a keep-in sphere or a shell with one hole
    (:meth:`hyperik_pin.obstacles.DistanceEngine._attractive_all`): a link through the
    hole is split at the zone's sphere and its parts inside the zone are not penalised,
    and its distance to the rim (sampled, ``rim`` (K, 3)) counts too.

    Returns:
        (clearance (L,), link point, sphere point, normal (L, 3) each).
    """
    n_links = starts.shape[0]
    best = np.full(n_links, np.inf)
    p_link = np.zeros((n_links, 3))
    p_obs = np.zeros((n_links, 3))
    normal = np.zeros((n_links, 3))
    out = np.zeros((3, 3))
    piece_a = np.empty(3)
    piece_b = np.empty(3)
    for i in range(n_links):
        a, b, r = starts[i], ends[i], radius[i]
        through = False
        first_hi, second_lo = 1.0, 1.0
        if has_zone:
            dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
            fx, fy, fz = a[0] - zone_center[0], a[1] - zone_center[1], a[2] - zone_center[2]
            aa = max(dx * dx + dy * dy + dz * dz, _EPS)
            bb = 2.0 * (fx * dx + fy * dy + fz * dz)
            cc = fx * fx + fy * fy + fz * fz - zone_radius ** 2
            disc = bb * bb - 4.0 * aa * cc
            root = math.sqrt(max(disc, 0.0))
            t_in, t_out = (-bb - root) / (2 * aa), (-bb + root) / (2 * aa)
            through = disc > 0 and t_out > 0.0 and t_in < 1.0
            if through:
                first_hi = min(max(t_in, 0.0), 1.0)
                second_lo = min(max(t_out, 0.0), 1.0)
        n_parts = 2 if has_zone else 1
        for part in range(n_parts):
            if part == 0:
                lo, hi, clip_a, clip_b = 0.0, first_hi, False, through
                valid = first_hi > 1e-9 if has_zone else True
            else:
                lo, hi, clip_a, clip_b = second_lo, 1.0, through, False
                valid = through and second_lo < 1.0 - 1e-9
            if not valid:
                continue
            for j in range(3):  # as the numpy version formed them: a + t (b - a)
                if not has_zone:
                    piece_a[j], piece_b[j] = a[j], b[j]
                elif part == 0:
                    piece_a[j], piece_b[j] = a[j], a[j] + hi * (b[j] - a[j])
                else:
                    piece_a[j], piece_b[j] = a[j] + lo * (b[j] - a[j]), b[j]
            d = _shell_part(center, big_r, has_zone, piece_a, piece_b, r, clip_a, clip_b, out)
            if d < best[i]:
                best[i] = d
                for j in range(3):
                    p_link[i, j], p_obs[i, j], normal[i, j] = out[0, j], out[1, j], out[2, j]
        if through and rim.shape[0]:
            vx, vy, vz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
            vv = max(vx * vx + vy * vy + vz * vz, _EPS)
            j_best, d_best = 0, math.inf
            cx = cy = cz = 0.0
            for j in range(rim.shape[0]):
                t = ((rim[j, 0] - a[0]) * vx + (rim[j, 1] - a[1]) * vy
                     + (rim[j, 2] - a[2]) * vz) / vv
                t = min(max(t, 0.0), 1.0)
                px, py, pz = a[0] + t * vx, a[1] + t * vy, a[2] + t * vz
                dist = math.sqrt((px - rim[j, 0]) ** 2 + (py - rim[j, 1]) ** 2
                                 + (pz - rim[j, 2]) ** 2)
                if dist < d_best:
                    j_best, d_best, cx, cy, cz = j, dist, px, py, pz
            d_rim = d_best - r
            if d_rim < best[i]:
                ux, uy, uz = _unit3(cx - rim[j_best, 0], cy - rim[j_best, 1], cz - rim[j_best, 2])
                best[i] = d_rim
                p_link[i, 0], p_link[i, 1], p_link[i, 2] = cx - r * ux, cy - r * uy, cz - r * uz
                for j in range(3):
                    p_obs[i, j] = rim[j_best, j]
                normal[i, 0], normal[i, 1], normal[i, 2] = ux, uy, uz
    return best, p_link, p_obs, normal
