r"""Obstacles and link-obstacle distances (thesis §3.1.2, SPEC §3).

Every link is a segment :math:`[a, b]` with a radius :math:`r` (a capsule). For each
obstacle and each link the code gives the *clearance* (signed surface distance minus
the link radius: negative = penetration), the critical point :math:`p_0` on the link,
the matching point on the obstacle, and the unit direction :math:`n_0` in which moving
:math:`p_0` increases the clearance (so :math:`J_{d0} = n_0^T J_0`, eq. 3.8).

Two phases:

* broad phase, vectorised over all (obstacle, link) pairs in numpy: an exact distance
  for spheres and half-spaces (point-segment, eqs. 3.5-3.6), a lower bound for other
  shapes; pairs farther than the influence distance stop here;
* narrow phase on the near pairs: coal's GJK/EPA gives nearest points and normal for
  repulsive capsules, boxes and every obstacle with entrance zones. For spheres and
  half-spaces without zones the broad phase is already exact, and its closest points
  give the critical points and normals in closed form (the same as coal's, checked in
  the tests), so they never go to coal. Keep-in regions (attractive spheres) have no
  coal query either: the farthest point of a segment from a centre is an end point.

Entrance zones (spheres) mark where an obstacle is not enforced: the parts of a link
inside a zone are ignored for that obstacle. An attractive sphere *with* entrance zones
is a shell with holes (SPEC §3): the part of a link outside the zones that is inside the
sphere must stay inside, the part outside must stay outside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

from ._kernels import (
    any_below_floor,
    critical_pairs,
    critical_points,
    shell_pairs,
    sphere_pairs,
    sphere_state,
)
from ._records import ArrayBlocks, record
from .exceptions import ObstacleError
from .stack import FloatArray

ObstacleKind = Literal["repulsive_sphere", "attractive_sphere", "half_space",
                       "repulsive_capsule", "repulsive_box"]

_EPS = 1e-12


def _vec3(value: object, what: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ObstacleError(f"{what} must be 3 finite numbers [m], got {value!r}")
    return arr


@dataclass(frozen=True)
class EntranceZone:
    """A sphere inside which an obstacle is not enforced (an aperture)."""

    center: FloatArray
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3(self.center, "entrance zone center"))
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ObstacleError(f"entrance zone radius must be > 0 [m], got {self.radius!r}")


@dataclass(frozen=True)
class Obstacle:
    """One obstacle.

    Attributes:
        name: Unique name, used in reports and run files.
        kind: Shape and role; see :data:`ObstacleKind`.
        center: Centre [m] (spheres, capsules, boxes) or a point on the plane (half-space).
        radius: Sphere/capsule radius [m].
        normal: Half-space: unit normal pointing *into* the free side.
        half_extents: Box half sizes [m], shape (3,). Capsule: ``(0, 0, half_length)``.
        rotation: Orientation of capsule/box, shape (3, 3).
        critical_distance: :math:`d_m` [m].
        influence_distance: :math:`d_i` [m], > :math:`d_m`.
        excluded_links: Link indices (0-based) not checked against this obstacle.
        entrance_zones: Where this obstacle is not enforced.
    """

    name: str
    kind: ObstacleKind
    center: FloatArray
    critical_distance: float
    influence_distance: float
    radius: float = 0.0
    normal: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    half_extents: FloatArray = field(default_factory=lambda: np.zeros(3))
    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    excluded_links: frozenset[int] = frozenset()
    entrance_zones: tuple[EntranceZone, ...] = ()

    def __post_init__(self) -> None:
        where = f"obstacle {self.name!r}"
        object.__setattr__(self, "center", _vec3(self.center, f"{where}: center"))
        dm, di = self.critical_distance, self.influence_distance
        if not (math.isfinite(dm) and math.isfinite(di)) or dm < 0 or di <= dm:
            raise ObstacleError(f"{where}: need 0 <= critical_distance < influence_distance, "
                                f"got d_m={dm!r}, d_i={di!r}")
        if self.kind in ("repulsive_sphere", "attractive_sphere", "repulsive_capsule"):
            if not (math.isfinite(self.radius) and self.radius > 0):
                raise ObstacleError(f"{where}: radius must be > 0 [m], got {self.radius!r}")
        if self.kind == "half_space":
            n = _vec3(self.normal, f"{where}: normal")
            norm = float(np.linalg.norm(n))
            if norm < 1e-9:
                raise ObstacleError(f"{where}: normal must be non-zero")
            object.__setattr__(self, "normal", n / norm)
        if self.kind in ("repulsive_box", "repulsive_capsule"):
            h = _vec3(self.half_extents, f"{where}: half_extents")
            if self.kind == "repulsive_box" and np.any(h <= 0):
                raise ObstacleError(f"{where}: box half_extents must be > 0, got {h.tolist()}")
            if self.kind == "repulsive_capsule" and h[2] <= 0:
                raise ObstacleError(f"{where}: capsule half_length must be > 0")
            rot = np.asarray(self.rotation, dtype=float)
            if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
                raise ObstacleError(f"{where}: rotation must be a 3x3 rotation matrix")
            object.__setattr__(self, "half_extents", h)  # lists from the Python API
            object.__setattr__(self, "rotation", rot)
        if self.kind not in ("repulsive_sphere", "attractive_sphere", "half_space",
                             "repulsive_capsule", "repulsive_box"):
            raise ObstacleError(f"{where}: unknown kind {self.kind!r}")

    @property
    def is_attractive(self) -> bool:
        return self.kind == "attractive_sphere"

    def bounding_radius(self) -> float:
        """Radius of a sphere about ``center`` that contains the obstacle [m]."""
        if self.kind in ("repulsive_sphere", "attractive_sphere"):
            return self.radius
        if self.kind == "repulsive_capsule":
            return self.radius + float(self.half_extents[2])
        if self.kind == "repulsive_box":
            return float(np.linalg.norm(self.half_extents))
        return math.inf

    def coal_shape(self) -> object:
        """The coal geometry and its placement for the narrow phase."""
        import coal

        if self.kind == "repulsive_sphere":
            return coal.Sphere(self.radius)
        if self.kind == "repulsive_capsule":
            return coal.Capsule(self.radius, 2.0 * float(self.half_extents[2]))
        if self.kind == "repulsive_box":
            return coal.Box(*(2.0 * self.half_extents))
        if self.kind == "half_space":
            # coal's solid side is {x : n.x <= d}; ours is {x : normal.(x - center) <= 0}.
            return coal.Halfspace(self.normal, float(self.normal @ self.center))
        raise ObstacleError(f"obstacle {self.name!r}: kind {self.kind} has no coal shape")


# --------------------------------------------------------------------------- geometry
def closest_points_on_segments(point: FloatArray, starts: FloatArray,
                               ends: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Closest point on each segment to one point, eqs. (3.5)-(3.6).

    Args:
        point: (3,). starts, ends: (L, 3).

    Returns:
        (closest points (L, 3), parameter t in [0, 1] (L,)).
    """
    v = ends - starts
    w = point[None] - starts
    vv = np.einsum("li,li->l", v, v)
    t = np.clip(np.einsum("li,li->l", w, v) / np.maximum(vv, _EPS), 0.0, 1.0)
    return starts + t[:, None] * v, t


def _clip_outside_zones(a: FloatArray, b: FloatArray,
                        zones: tuple[EntranceZone, ...]) -> list[tuple[float, float]]:
    """Parameter intervals of segment [a, b] that lie outside every zone."""
    intervals = [(0.0, 1.0)]
    d = b - a
    dd = float(d @ d)
    for zone in zones:
        f = a - zone.center
        if dd < _EPS:
            inside = float(f @ f) < zone.radius ** 2
            intervals = [] if inside else intervals
            continue
        bq = 2.0 * float(f @ d)
        cq = float(f @ f) - zone.radius ** 2
        disc = bq * bq - 4.0 * dd * cq
        if disc <= 0.0:
            continue
        sq = math.sqrt(disc)
        t_in, t_out = (-bq - sq) / (2 * dd), (-bq + sq) / (2 * dd)
        clipped: list[tuple[float, float]] = []
        for lo, hi in intervals:
            if t_in > lo:
                clipped.append((lo, min(hi, t_in)))
            if t_out < hi:
                clipped.append((max(lo, t_out), hi))
        intervals = [(lo, hi) for lo, hi in clipped if hi - lo > 1e-9]
    return intervals


def shell_rim_points(obs: Obstacle, samples: int = 48) -> FloatArray:
    """Points on the rims of a shell's holes, shape (zones * samples, 3).

    The rim of a hole is the circle where the shell's sphere meets the entrance zone's
    sphere. Sampling starts in the x-z plane, so that a planar robot's two rim points are
    exact samples.
    """
    if not (obs.is_attractive and obs.entrance_zones):
        return np.zeros((0, 3))
    points = []
    for zone in obs.entrance_zones:
        axis = zone.center - obs.center
        dist = float(np.linalg.norm(axis))
        if dist < 1e-12:
            continue
        u = axis / dist
        along = (obs.radius ** 2 - zone.radius ** 2 + dist ** 2) / (2.0 * dist)
        ring2 = obs.radius ** 2 - along ** 2
        if ring2 <= 0.0:
            continue  # the zone does not cut the shell: no hole
        v1 = np.cross(u, np.array([0.0, 1.0, 0.0]))
        if np.linalg.norm(v1) < 1e-9:
            v1 = np.cross(u, np.array([1.0, 0.0, 0.0]))
        v1 /= np.linalg.norm(v1)
        v2 = np.cross(u, v1)
        angles = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
        ring = math.sqrt(ring2)
        points.append(obs.center + along * u + ring * (np.cos(angles)[:, None] * v1
                                                        + np.sin(angles)[:, None] * v2))
    return np.vstack(points) if points else np.zeros((0, 3))


@dataclass(frozen=True)
class PairDistances:
    """Distances of every (obstacle, link) pair, and the critical points of those that need them.

    The clearance of every pair is computed; the critical points only for the pairs within
    the influence distance and for each obstacle's nearest links (ties included), so that
    their cost grows with the near pairs, not with all pairs. They are stored once per such
    pair, not as (O, L, 3) arrays.

    Attributes:
        clearance: Signed clearance [m], shape (O, L); ``inf`` for excluded pairs.
        near: Pairs within the influence distance that went to the narrow phase, (O, L).
        point_index: Row of each pair in the three arrays below, -1 where its points were
            not computed, shape (O, L).
        pair_link_points: Critical point on the link [m], shape (m, 3).
        pair_obstacle_points: Matching point on the obstacle [m], shape (m, 3).
        pair_normals: Unit direction increasing the clearance, shape (m, 3).
        influence: The influence distance of each obstacle that ``near`` was formed
            with [m], shape (O,) (``None``: not recorded).
        near_list: ``np.nonzero(near)`` when the engine already had it (the sphere
            kernel lists its pairs in that order); read it through :meth:`near_pairs`.
        critical_hint: Each obstacle's first nearest link when the engine already had it
            (the sphere kernel), for :meth:`ObstacleState.from_pairs`.
    """

    clearance: FloatArray
    near: np.ndarray
    point_index: np.ndarray
    pair_link_points: FloatArray
    pair_obstacle_points: FloatArray
    pair_normals: FloatArray
    influence: FloatArray | None = field(default=None, compare=False)
    near_list: tuple[np.ndarray, np.ndarray] | None = field(default=None, compare=False,
                                                            repr=False)
    critical_hint: np.ndarray | None = field(default=None, compare=False, repr=False)

    def near_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(obstacle, link) indices of the near pairs, row-major: ``np.nonzero(near)``,
        formed once (a scan of the (O, L) table costs more than the tick's other uses
        of it)."""
        if self.near_list is None:
            object.__setattr__(self, "near_list", _pairs_of(self.near))
        assert self.near_list is not None
        return self.near_list

    def within(self, influence: FloatArray) -> tuple[np.ndarray, np.ndarray]:
        """(obstacle, link) of the pairs with clearance below ``influence`` (O,) [m],
        row-major; :meth:`near_pairs` when it is the influence ``near`` was formed with."""
        if self.influence is not None and (influence is self.influence
                                           or np.array_equal(influence, self.influence)):
            return self.near_pairs()
        return _pairs_of(self.clearance < np.asarray(influence)[:, None])

    @staticmethod
    def from_dense(clearance: FloatArray, link_points: FloatArray, obstacle_points: FloatArray,
                   normals: FloatArray, near: np.ndarray) -> PairDistances:
        """Every pair with points, from (O, L) clearances and (O, L, 3) points."""
        index = np.arange(clearance.size, dtype=np.int64).reshape(clearance.shape)
        return PairDistances(clearance, near, index, link_points.reshape(-1, 3),
                             obstacle_points.reshape(-1, 3), normals.reshape(-1, 3))

    def points(self, obstacles: np.ndarray, links: np.ndarray
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(link points, obstacle points, normals) of the pairs (obstacles[j], links[j]),
        shapes (j, 3); every pair must have points (the near pairs and each obstacle's
        nearest link do)."""
        rows = self.point_index[obstacles, links]
        if rows.size and int(rows.min()) < 0:
            j = int(np.argmin(rows))
            raise ValueError(f"pair (obstacle {int(obstacles[j])}, link {int(links[j])}) has no "
                             "critical points: only near pairs and each obstacle's nearest "
                             "link have them")
        return self.pair_link_points[rows], self.pair_obstacle_points[rows], self.pair_normals[rows]

    def _dense(self, values: FloatArray) -> FloatArray:
        out = np.zeros(self.clearance.shape + (3,))
        has = self.point_index >= 0
        out[has] = values[self.point_index[has]]
        return out

    @cached_property
    def link_points(self) -> FloatArray:
        """Critical points on the links, shape (O, L, 3), zero where not computed (for
        inspection; the control tick reads :meth:`points`)."""
        return self._dense(self.pair_link_points)

    @cached_property
    def obstacle_points(self) -> FloatArray:
        """Critical points on the obstacles, shape (O, L, 3), zero where not computed."""
        return self._dense(self.pair_obstacle_points)

    @cached_property
    def normals(self) -> FloatArray:
        """Unit normals, shape (O, L, 3), zero where not computed."""
        return self._dense(self.pair_normals)


def _unit(v: FloatArray, fallback: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else fallback


def _needed(clearance: FloatArray, excluded: np.ndarray, influence: FloatArray
            ) -> tuple[np.ndarray, np.ndarray]:
    """(row, link) of the pairs whose critical points are wanted, for clearances (K, L)
    of K obstacles: those within the influence distance and each obstacle's nearest
    links (ties included), excluded pairs not counted (the rule the sphere kernel
    applies in its loop). Far pairs get no points: their cost grows with the near
    pairs, not all pairs."""
    clear = np.where(excluded, np.inf, clearance)
    need = clear < influence[:, None]
    if clear.shape[1]:
        need |= (clear <= clear.min(axis=1, keepdims=True)) & np.isfinite(clear)
    return _pairs_of(need)


def _pairs_of(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.nonzero(mask)`` of a 2-D mask as contiguous arrays. numpy returns two strided
    views of one (N, 2) array when N > 1, which numba types apart from the contiguous ones
    of N <= 1: a compiled tick handed both would compile (or load) a second time, in the
    middle of a run, the first time a second near pair appears."""
    rows, links = np.nonzero(mask)
    return np.ascontiguousarray(rows), np.ascontiguousarray(links)


def _capsule_transform(a: FloatArray, b: FloatArray) -> tuple[object, float]:
    """coal placement of a capsule along [a, b] (its z axis) and the segment length."""
    import coal

    axis = b - a
    length = math.sqrt(float(axis @ axis))
    z = axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    # x = normalize(helper x z), y = z x x, written out (np.cross is slow on 3-vectors)
    if abs(z[0]) < 0.9:  # helper (1, 0, 0)
        x = np.array([0.0, -z[2], z[1]])
    else:  # helper (0, 1, 0)
        x = np.array([z[2], 0.0, -z[0]])
    x /= math.sqrt(float(x @ x))
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    return coal.Transform3s(np.column_stack([x, y, z]), 0.5 * (a + b)), length


#: :meth:`DistanceEngine.landing`'s "no test" arguments.
_NO_TABLE = np.zeros((0, 0))
_NO_GUARD = np.zeros(0)


class DistanceEngine:
    """Computes :class:`PairDistances` for a fixed set of obstacles and links."""

    def __init__(self, obstacles: tuple[Obstacle, ...], link_radius: FloatArray) -> None:
        import coal

        self.obstacles = obstacles
        self.link_radius = np.asarray(link_radius, dtype=float)
        n_links = self.link_radius.shape[0]
        self.excluded = np.zeros((len(obstacles), n_links), dtype=bool)
        for k, obs in enumerate(obstacles):
            bad = [i for i in obs.excluded_links if not 0 <= i < n_links]
            if bad:
                raise ObstacleError(f"obstacle {obs.name!r}: excluded link {bad[0] + 1} does "
                                    f"not exist (links are 1..{n_links})")
            self.excluded[k, sorted(obs.excluded_links)] = True
        self._coal = coal
        self._request = coal.DistanceRequest()
        self._result = coal.DistanceResult()
        self._shapes = [obs.coal_shape() if not obs.is_attractive else None for obs in obstacles]
        self._rims = [shell_rim_points(obs) for obs in obstacles]
        kinds = [obs.kind for obs in obstacles]
        shell = np.array([obs.is_attractive and len(obs.entrance_zones) <= 1 for obs in obstacles],
                         dtype=bool)
        # Obstacles bounded by a sphere (exact for spheres); zones only raise the clearance.
        self._round = np.array([i for i, kd in enumerate(kinds)
                                if kd in ("repulsive_sphere", "repulsive_capsule", "repulsive_box")],
                               dtype=int)
        self._round_centers = np.array([obstacles[i].center for i in self._round]).reshape(-1, 3)
        # closed-form critical points: spheres and half-spaces without entrance zones
        self._closed = np.array([kinds[i] in ("repulsive_sphere", "half_space")
                                 and not obstacles[i].entrance_zones
                                 for i in range(len(obstacles))], dtype=bool).reshape(-1)
        self._round_closed = self._closed[self._round]
        self._round_radii = np.array([obstacles[i].bounding_radius() for i in self._round])
        self._planes = np.array([i for i, kd in enumerate(kinds) if kd == "half_space"], dtype=int)
        self._plane_points = np.array([obstacles[i].center for i in self._planes]).reshape(-1, 3)
        self._plane_normals = np.array([obstacles[i].normal for i in self._planes]).reshape(-1, 3)
        self._shells = [i for i in range(len(obstacles)) if shell[i]]
        self._multi_zone_shells = [i for i, obs in enumerate(obstacles)
                                   if obs.is_attractive and len(obs.entrance_zones) > 1]
        self._narrow = ~shell & ~self._closed
        self._any_narrow = bool(self._narrow.any())
        self._any_excluded = bool(self.excluded.any())
        # the shapes landing() checks its inputs against, once per call
        self._guard_shape = (len(obstacles),)
        self._table_shape = (len(obstacles), n_links)
        self._segment_shape = (n_links, 3)
        self._state_arrays: ArrayBlocks | None = None
        #: Pairs with points the sphere kernel's arrays have room for (grown when a state
        #: needs more): the near pairs and each sphere's nearest, a few per sphere.
        self._pair_room = min(len(obstacles) * n_links, max(256, 4 * len(obstacles)))
        # every obstacle round (so in order): the sphere kernel's clearances are the table
        self._all_round = 0 < self._round.size == len(obstacles)
        # ... and every one a sphere without zones: the kernel's pairs, row-major, hold
        # every near pair and no other obstacle's pairs
        self._all_spheres = self._all_round and bool(self._round_closed.all())
        self._influence = np.array([obs.influence_distance for obs in obstacles]).reshape(-1)
        self._round_excluded = self.excluded[self._round]
        self._round_influence = self._influence[self._round]
        # half-spaces with closed-form points: their rows in the plane arrays, and their masks
        self._plane_rows = np.flatnonzero(self._closed[self._planes])
        closed_planes = self._planes[self._plane_rows]
        self._plane_excluded = self.excluded[closed_planes]
        self._plane_influence = self._influence[closed_planes]
        self._placements = []
        for obs in obstacles:
            if obs.kind in ("repulsive_capsule", "repulsive_box"):
                self._placements.append(coal.Transform3s(obs.rotation, obs.center))
            elif obs.kind == "repulsive_sphere":
                self._placements.append(coal.Transform3s(np.eye(3), obs.center))
            else:
                self._placements.append(coal.Transform3s())

    # ----------------------------------------------------------------- narrow phase
    def _coal_pair(self, k: int, a: FloatArray, b: FloatArray,
                   radius: float) -> tuple[float, FloatArray, FloatArray, FloatArray]:
        coal = self._coal
        tf, length = _capsule_transform(a, b)
        capsule = coal.Capsule(max(radius, 0.0), length)
        self._result.clear()
        d = coal.distance(capsule, tf, self._shapes[k], self._placements[k],
                          self._request, self._result)
        p_link = np.array(self._result.getNearestPoint1())
        p_obs = np.array(self._result.getNearestPoint2())
        normal = -np.array(self._result.normal)  # coal: from link to obstacle
        normal = _unit(normal, _unit(p_link - p_obs, np.array([0.0, 0.0, 1.0])))
        return float(d), p_link, p_obs, normal

    def _attractive_part(self, obs: Obstacle, a: FloatArray, b: FloatArray, radius: float,
                         clipped: tuple[bool, bool]
                         ) -> tuple[float, FloatArray, FloatArray, FloatArray] | None:
        """Keep-in sphere, or one part (outside every zone) of a link against a shell.

        A part's end point that lies on a zone's boundary (``clipped``) is not a point of
        the body's contact with the wall: there the body passes through the hole, and the
        hole's rim (see :meth:`_rim_pair`) is the constraint. Returns ``None`` when only
        such points would define the part's clearance.
        """
        c, big_r = obs.center, obs.radius
        ra, rb = float(np.linalg.norm(a - c)), float(np.linalg.norm(b - c))
        near_pt, t_near = closest_points_on_segments(c, a[None], b[None])
        near_pt = near_pt[0]
        rho_near = float(np.linalg.norm(near_pt - c))
        fallback = np.array([0.0, 0.0, 1.0])
        if not obs.entrance_zones:  # keep-in: the farthest point is an end point
            far = a if ra >= rb else b
            out = _unit(far - c, fallback)
            return big_r - max(ra, rb) - radius, far - radius * out, c + big_r * out, -out
        if max(ra, rb) <= big_r:  # shell, part inside: must stay inside
            ends = [(r_, p_) for r_, p_, cl in ((ra, a, clipped[0]), (rb, b, clipped[1]))
                    if not cl]
            if not ends:
                return None
            rho, far = max(ends, key=lambda item: item[0])
            out = _unit(far - c, fallback)
            return big_r - rho - radius, far - radius * out, c + big_r * out, -out
        if rho_near >= big_r:  # shell, part outside: must stay outside
            t = float(t_near[0])
            if (t <= 1e-12 and clipped[0]) or (t >= 1.0 - 1e-12 and clipped[1]):
                return None
            out = _unit(near_pt - c, fallback)
            return rho_near - big_r - radius, near_pt - radius * out, c + big_r * out, out
        # shell, crossing the wall outside every entrance zone: penetration
        far = a if ra >= rb else b
        depth_in, depth_out = max(ra, rb) - big_r, big_r - rho_near
        if depth_in <= depth_out:
            out = _unit(far - c, fallback)
            return -depth_in - radius, far, c + big_r * out, -out
        out = _unit(near_pt - c, fallback)
        return -depth_out - radius, near_pt, c + big_r * out, out

    def _attractive_all(self, k: int, obs: Obstacle, starts: FloatArray, ends: FloatArray
                        ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Keep-in sphere or one-hole shell for all links at once, shapes (L,), (L, 3) x 3:
        :meth:`_attractive_part` and :meth:`_rim_pair` of every link in one compiled loop
        (:func:`hyperik_pin._kernels.shell_pairs`)."""
        zone = obs.entrance_zones[0] if obs.entrance_zones else None
        return shell_pairs(np.asarray(obs.center, dtype=float), float(obs.radius),
                           zone is not None,
                           np.zeros(3) if zone is None else np.asarray(zone.center, dtype=float),
                           0.0 if zone is None else float(zone.radius),
                           np.ascontiguousarray(starts), np.ascontiguousarray(ends),
                           self.link_radius, self._rims[k])

    def _rim_pair(self, k: int, a: FloatArray, b: FloatArray,
                  radius: float) -> tuple[float, FloatArray, FloatArray, FloatArray] | None:
        """Distance of a link passing through a hole to the hole's rim (sampled circle)."""
        rim = self._rims[k]
        if rim.shape[0] == 0:
            return None
        v = b - a
        vv = max(float(v @ v), _EPS)
        t = np.clip((rim - a) @ v / vv, 0.0, 1.0)
        closest = a[None] + t[:, None] * v[None]
        dist = np.linalg.norm(closest - rim, axis=1)
        i = int(np.argmin(dist))
        normal = _unit(closest[i] - rim[i], np.array([0.0, 0.0, 1.0]))
        return float(dist[i]) - radius, closest[i] - radius * normal, rim[i].copy(), normal

    def compute(self, starts: FloatArray, ends: FloatArray) -> PairDistances:
        """All pairs at the current link segments, shapes (L, 3) -> :class:`PairDistances`.

        Broad phase for all obstacles of a group in one vectorised pass; narrow phase
        (coal) only for the pairs that the broad phase puts within the influence distance,
        so the cost grows with the near pairs, not with all pairs.
        """
        n_obs, n_links = len(self.obstacles), self.link_radius.shape[0]
        if starts.shape != (n_links, 3) or ends.shape != (n_links, 3):
            raise ObstacleError(f"link segments must have shape ({n_links}, 3) (one per link), "
                                f"got starts {starts.shape}, ends {ends.shape}")
        found: list[tuple[np.ndarray, np.ndarray, FloatArray, FloatArray, FloatArray]] = []
        r = self.link_radius
        if self._round.size:  # spheres: p_0 = c_s - r n, p_obs = c + R n
            clear, s, link, n, p_link, p_obs, near, index, critical = sphere_pairs(
                self._round_centers, self._round_radii, r, starts, ends, self._round_excluded,
                self._round_influence, self._round_closed)
            if self._all_spheres:  # the kernel's tables are the engine's, in order
                if self._any_excluded:
                    clear[self.excluded] = np.inf
                mine = near[s, link]
                return PairDistances(clear, near, index, p_link, p_obs, n, self._influence,
                                     (s[mine], link[mine]), critical)
            if s.size:
                found.append((self._round[s], link, p_link, p_obs, n))
        if self._all_round:  # every obstacle round, in order: the kernel's is the table
            clearance = clear
        else:
            clearance = np.full((n_obs, n_links), np.inf)
            if self._round.size:
                clearance[self._round] = clear
        if self._planes.size:
            rel0 = starts[None] - self._plane_points[:, None, :]  # (P, L, 3)
            rel1 = ends[None] - self._plane_points[:, None, :]
            h0 = np.einsum("pli,pi->pl", rel0, self._plane_normals)
            h1 = np.einsum("pli,pi->pl", rel1, self._plane_normals)
            clearance[self._planes] = np.minimum(h0, h1) - r[None]
            if self._plane_rows.size:  # the lower end point; ties go to the start of the link
                rows = self._plane_rows
                s, link = _needed(clearance[self._planes[rows]], self._plane_excluded,
                                  self._plane_influence)
                k, rows = self._planes[rows[s]], rows[s]
                lo0, lo1 = h0[rows, link], h1[rows, link]
                lower = np.where((lo1 < lo0)[:, None], ends[link], starts[link])
                n = self._plane_normals[rows]
                found.append((k, link, lower - r[link, None] * n,
                              lower - np.minimum(lo0, lo1)[:, None] * n, n))
        for k in self._multi_zone_shells:  # rare: per-link reference path
            clearance[k] = -np.inf
        if self._any_excluded:
            clearance[self.excluded] = np.inf
        every_link = np.arange(n_links)
        for k in self._shells:
            d, p_link, p_obs, n = self._attractive_all(k, self.obstacles[k], starts, ends)
            d[self.excluded[k]] = np.inf
            clearance[k] = d
            found.append((np.full(n_links, k), every_link, p_link, p_obs, n))
        # narrow phase on the near pairs of every other obstacle
        near_pairs = (np.nonzero((clearance < self._influence[:, None]) & self._narrow[:, None])
                      if self._any_narrow else ((), ()))
        narrow: list[tuple[int, int, FloatArray, FloatArray, FloatArray]] = []
        for k, link in zip(*near_pairs, strict=True):
            result = self._pair(int(k), self.obstacles[k], starts[link], ends[link], float(r[link]))
            if result is None:
                clearance[k, link] = np.inf
                continue
            clearance[k, link] = result[0]
            narrow.append((int(k), int(link), result[1], result[2], result[3]))
        if narrow:
            ks, ls, lps, ops, ns = zip(*narrow, strict=True)
            found.append((np.array(ks), np.array(ls), np.array(lps), np.array(ops), np.array(ns)))
        near = clearance < self._influence[:, None]
        index = np.full((n_obs, n_links), -1, dtype=np.int64)
        if not found:
            empty = np.zeros((0, 3))
            return PairDistances(clearance, near, index, empty, empty, empty, self._influence)
        if len(found) == 1:
            k, link, p_link, p_obs, n = found[0]
        else:
            k, link, p_link, p_obs, n = (np.concatenate(part) for part in zip(*found, strict=True))
        index[k, link] = np.arange(k.shape[0])
        return PairDistances(clearance, near, index, p_link, p_obs, n, self._influence)

    @property
    def influence(self) -> FloatArray:
        """Each obstacle's influence distance d_i [m], (O,): the ``near`` of every
        :class:`PairDistances` this engine makes is formed with this array."""
        return self._influence

    def state(self, starts: FloatArray, ends: FloatArray) -> ObstacleState:
        """``ObstacleState.from_pairs(self.compute(starts, ends))``: the pairs and each
        obstacle's critical pair. A world of spheres only takes one compiled call
        (:func:`hyperik_pin._kernels.sphere_state`)."""
        return self.landing(starts, ends, _NO_TABLE, _NO_GUARD)[0]

    def landing(self, starts: FloatArray, ends: FloatArray, now: FloatArray,
                guard: FloatArray) -> tuple[ObstacleState, bool]:
        """:meth:`state`, and whether any pair lands below ``min(now, guard) - 1e-12``
        (``now`` (O, L) the clearances before the step, ``guard`` (O,) [m]; empty
        ``guard``: not tested, False): the step check's landing, in the same call."""
        if guard.shape[0] and (guard.shape != self._guard_shape
                               or now.shape != self._table_shape):
            raise ValueError(f"landing: now {now.shape} and guard {guard.shape} must be "
                             f"{self._table_shape} and {self._guard_shape}")
        if not (self._all_spheres and self._segment_shape[0]
                and starts.shape == ends.shape == self._segment_shape):
            state = ObstacleState.from_pairs(self.compute(starts, ends))
            return state, bool(guard.shape[0]) and any_below_floor(state.pairs.clearance, now,
                                                                   guard)
        while True:
            (clear, near, index, normals, p_link, p_obs, critical, near_obs, near_links, best,
             link, link_point, obstacle_point, normal) = self._state_take()
            m, m_near, below = sphere_state(
                self._round_centers, self._round_radii, self.link_radius, starts, ends,
                self._round_excluded, self._round_influence, self._any_excluded, clear,
                normals, p_link, p_obs, near, index, critical, near_obs, near_links, best, link,
                link_point, obstacle_point, normal, now, guard)
            if m <= normals.shape[0]:
                break
            # more pairs with points than there was room for: make room, and again
            self._pair_room = min(clear.size, max(2 * self._pair_room, m))
            self._state_arrays = None
        pairs = record(PairDistances, {
            "clearance": clear, "near": near, "point_index": index,
            "pair_link_points": p_link[:m], "pair_obstacle_points": p_obs[:m],
            "pair_normals": normals[:m], "influence": self._influence,
            "near_list": (near_obs[:m_near], near_links[:m_near]), "critical_hint": critical})
        return record(ObstacleState, {
            "clearance": best, "critical_link": link, "link_point": link_point,
            "obstacle_point": obstacle_point, "normal": normal, "pairs": pairs}), below

    def _state_take(self) -> list[Any]:
        """Fresh arrays for one state of :func:`hyperik_pin._kernels.sphere_state`, with
        room for :attr:`_pair_room` pairs with points (most pairs of a large world are
        far and have none: room for all S·L of them would be mostly unused, and every
        fresh array a page fault)."""
        pool = self._state_arrays
        if pool is None:
            n_obs, n_links = self._round_centers.shape[0], self.link_radius.shape[0]
            room, f, i = self._pair_room, np.float64, np.int64
            pool = self._state_arrays = ArrayBlocks((
                ((n_obs, n_links), f), ((n_obs, n_links), np.bool_), ((n_obs, n_links), i),
                ((room, 3), f), ((room, 3), f), ((room, 3), f), ((n_obs,), i),
                ((room,), i), ((room,), i), ((n_obs,), f), ((n_obs,), i),
                ((n_obs, 3), f), ((n_obs, 3), f), ((n_obs, 3), f)))
        return pool.take()

    def pair_clearance(self, obstacle: int, link: int, start: FloatArray,
                       end: FloatArray) -> float:
        """Clearance [m] of one (obstacle, link) pair with the link on [start, end]."""
        if self.excluded[obstacle, link]:
            return math.inf
        result = self._pair(obstacle, self.obstacles[obstacle], start, end,
                            float(self.link_radius[link]))
        return math.inf if result is None else result[0]

    def _pair(self, k: int, obs: Obstacle, a: FloatArray, b: FloatArray,
              radius: float) -> tuple[float, FloatArray, FloatArray, FloatArray] | None:
        parts = ([(0.0, 1.0)] if not obs.entrance_zones
                 else _clip_outside_zones(a, b, obs.entrance_zones))
        best: tuple[float, FloatArray, FloatArray, FloatArray] | None = None
        for t0, t1 in parts:
            pa, pb = a + t0 * (b - a), a + t1 * (b - a)
            if obs.is_attractive:
                res = self._attractive_part(obs, pa, pb, radius, (t0 > 0.0, t1 < 1.0))
            else:
                res = self._coal_pair(k, pa, pb, radius)
            if res is not None and (best is None or res[0] < best[0]):
                best = res
        if obs.is_attractive and obs.entrance_zones and parts != [(0.0, 1.0)]:
            rim = self._rim_pair(k, a, b, radius)
            if rim is not None and (best is None or rim[0] < best[0]):
                best = rim
        return best


@dataclass(frozen=True)
class ObstacleState:
    """Per-obstacle critical pair at one tick (the minimum over the links).

    Attributes:
        clearance: Minimum clearance over links [m], shape (O,).
        critical_link: Index of the link at that minimum, shape (O,) (-1 if none).
        link_point, obstacle_point, normal: Critical pair and direction, shape (O, 3).
        pairs: All pair distances.
    """

    clearance: FloatArray
    critical_link: np.ndarray
    link_point: FloatArray
    obstacle_point: FloatArray
    normal: FloatArray
    pairs: PairDistances

    @staticmethod
    def from_pairs(pairs: PairDistances) -> ObstacleState:
        n_obs = pairs.clearance.shape[0]
        if pairs.clearance.shape[1] == 0 or n_obs == 0:
            z = np.zeros((n_obs, 3))
            return ObstacleState(np.full(n_obs, np.inf), np.full(n_obs, -1), z, z, z, pairs)
        if pairs.critical_hint is not None:  # the scan is done: gather its pairs
            clearance, link, link_point, obstacle_point, normal = critical_points(
                pairs.critical_hint, pairs.clearance, pairs.point_index,
                pairs.pair_link_points, pairs.pair_obstacle_points, pairs.pair_normals)
        else:
            clearance, link, link_point, obstacle_point, normal = critical_pairs(
                pairs.clearance, pairs.point_index, pairs.pair_link_points,
                pairs.pair_obstacle_points, pairs.pair_normals)
        return ObstacleState(clearance, link, link_point, obstacle_point, normal, pairs)
