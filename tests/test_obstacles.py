"""Tests of hyperik_pin.obstacles (and the reduced Jacobian of the obstacle task).

Every distance is checked against an independent analytic formula written here: the
closest point of a segment to a point, the signed height above a plane, the farthest end
point from a keep-in centre. Normals and reduced Jacobians are checked by finite
differences.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin import Kinematics, ObstacleError
from hyperik_pin.obstacles import (
    DistanceEngine,
    EntranceZone,
    Obstacle,
    ObstacleState,
    PairDistances,
)
from hyperik_pin.tasks import ObstacleAvoidanceTask

REPO = Path(__file__).resolve().parents[1]
TORUS_CONFIG = REPO / "configs" / "torus13.yaml"
PROTOTYPE_CONFIG = REPO / "configs" / "prototype5.yaml"

FAR = 100.0  # an influence distance that sends every pair to the narrow phase [m]


# ------------------------------------------------------------------ analytic references
def closest_on_segment(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point of segment [a, b] to point c (independent of the library)."""
    v = b - a
    t = float(np.clip(np.dot(c - a, v) / np.dot(v, v), 0.0, 1.0))
    return a + t * v


def sphere_clearance(a: np.ndarray, b: np.ndarray, c: np.ndarray, big_r: float, r: float) -> float:
    return float(np.linalg.norm(closest_on_segment(a, b, c) - c)) - big_r - r


def random_segments(rng: np.random.Generator, count: int, spread: float = 1.0,
                    length: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    starts = rng.normal(0.0, spread, (count, 3))
    direction = rng.normal(0.0, 1.0, (count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    ends = starts + rng.uniform(0.2, 1.0, (count, 1)) * length * 2 * direction
    return starts, ends


def sphere(name: str, center, radius: float, dm: float = 0.05, di: float = 0.1,
           **kwargs) -> Obstacle:
    return Obstacle(name, "repulsive_sphere", np.asarray(center, dtype=float), dm, di,
                    radius=radius, **kwargs)


def shifted_clearance(engine: DistanceEngine, starts: np.ndarray, ends: np.ndarray, k: int,
                      link: int, shift: np.ndarray) -> float:
    s, e = starts.copy(), ends.copy()
    s[link] += shift
    e[link] += shift
    return float(engine.compute(s, e).clearance[k, link])


def assert_normal_increases_clearance(engine: DistanceEngine, starts: np.ndarray,
                                      ends: np.ndarray, eps: float = 1e-6) -> None:
    """Translating a link by +-eps n changes its clearance by +-eps (unit normal)."""
    pairs = engine.compute(starts, ends)
    checked = 0
    for k, link in zip(*np.nonzero(pairs.near), strict=True):
        n = pairs.normals[k, link]
        assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
        plus = shifted_clearance(engine, starts, ends, k, link, eps * n)
        minus = shifted_clearance(engine, starts, ends, k, link, -eps * n)
        assert (plus - minus) / (2 * eps) == pytest.approx(1.0, abs=1e-5), (k, link)
        checked += 1
    assert checked > 0


# ---------------------------------------------------------------- repulsive spheres
@pytest.mark.parametrize("influence", [0.1, FAR])
@pytest.mark.parametrize("seed", range(6))
def test_repulsive_sphere_matches_point_segment_formula(seed: int, influence: float) -> None:
    rng = np.random.default_rng(seed)
    n_links = 7
    starts, ends = random_segments(rng, n_links)
    radius = rng.uniform(0.0, 0.04, n_links)
    obstacles = []
    for i in range(4):
        # centres near a random link so that penetrations and near pairs occur
        host = int(rng.integers(n_links))
        near = starts[host] + rng.uniform(0, 1) * (ends[host] - starts[host])
        obstacles.append(sphere(f"s{i}", near + rng.normal(0, 0.4, 3), rng.uniform(0.05, 0.5),
                                di=influence))
    # one sphere that surely penetrates link 3 (its centre 0.1 m off the link's axis)
    axis = ends[3] - starts[3]
    side = np.cross(axis, rng.normal(0, 1, 3))
    side /= np.linalg.norm(side)
    obstacles.append(sphere("deep", 0.5 * (starts[3] + ends[3]) + 0.1 * side, 0.3, di=influence))
    excluded = frozenset({1, 4})
    obstacles.append(sphere("excl", starts[1], 0.3, di=influence, excluded_links=excluded))
    engine = DistanceEngine(tuple(obstacles), radius)
    pairs = engine.compute(starts, ends)
    assert pairs.clearance.shape == (len(obstacles), n_links)
    penetrations = 0
    for k, obs in enumerate(obstacles):
        for link in range(n_links):
            if link in obs.excluded_links:
                assert pairs.clearance[k, link] == np.inf
                continue
            expected = sphere_clearance(starts[link], ends[link], obs.center, obs.radius,
                                        radius[link])
            assert pairs.clearance[k, link] == pytest.approx(expected, abs=1e-9)
            penetrations += int(expected < 0)
    assert penetrations > 0


def test_repulsive_sphere_penetration_is_negative_with_points_and_normal() -> None:
    # A segment along x at height 0.3 through a sphere of radius 0.4 at the origin.
    engine = DistanceEngine((sphere("s", [0, 0, 0], 0.4),), np.array([0.01]))
    starts, ends = np.array([[-0.5, 0, 0.3]]), np.array([[0.6, 0, 0.3]])
    pairs = engine.compute(starts, ends)
    assert pairs.clearance[0, 0] == pytest.approx(0.3 - 0.4 - 0.01, abs=1e-12)
    assert pairs.near[0, 0]
    np.testing.assert_allclose(pairs.normals[0, 0], [0, 0, 1], atol=1e-9)
    assert pairs.link_points[0, 0][0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(pairs.obstacle_points[0, 0], [0, 0, 0.4], atol=1e-9)
    assert_normal_increases_clearance(engine, starts, ends)


@pytest.mark.parametrize("seed", range(4))
def test_repulsive_sphere_normal_increases_clearance(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    starts, ends = random_segments(rng, 5)
    obstacles = tuple(sphere(f"s{i}", rng.normal(0, 0.8, 3), rng.uniform(0.1, 0.4), di=FAR)
                      for i in range(3))
    engine = DistanceEngine(obstacles, np.full(5, 0.015))
    pairs = engine.compute(starts, ends)
    # keep away from the degenerate case of a segment through a centre
    assert np.all(pairs.clearance + np.array([[o.radius] for o in obstacles]) + 0.015 > 1e-3)
    assert_normal_increases_clearance(engine, starts, ends)
    # the critical point pair is separated by the clearance along the normal
    for k in range(len(obstacles)):
        for link in range(5):
            gap = pairs.link_points[k, link] - pairs.obstacle_points[k, link]
            assert np.dot(gap, pairs.normals[k, link]) == pytest.approx(
                pairs.clearance[k, link], abs=1e-9)


def test_far_pairs_skip_the_narrow_phase_but_keep_exact_clearance() -> None:
    engine = DistanceEngine((sphere("s", [0, 0, 0], 0.2),), np.array([0.01, 0.01]))
    starts = np.array([[1.0, 0, 0], [0.25, 0, -1]])
    ends = np.array([[2.0, 0, 0], [0.25, 0, 1]])
    pairs = engine.compute(starts, ends)
    np.testing.assert_allclose(pairs.clearance[0], [0.79, 0.04], atol=1e-12)
    np.testing.assert_array_equal(pairs.near[0], [False, True])


# --------------------------------------------------------------------- half-spaces
def ceiling(height: float, di: float) -> Obstacle:
    return Obstacle("ceiling", "half_space", np.array([0.0, 0.0, height]), 0.05, di,
                    normal=np.array([0.0, 0.0, -1.0]))


def half_space_clearance(a, b, point, normal, r) -> float:
    unit = normal / np.linalg.norm(normal)
    return float(min((a - point) @ unit, (b - point) @ unit)) - r


def test_half_space_far_pairs_match_signed_height() -> None:
    rng = np.random.default_rng(5)
    starts, ends = random_segments(rng, 6, spread=0.3)
    engine = DistanceEngine((ceiling(3.0, 0.1),), np.full(6, 0.01))
    pairs = engine.compute(starts, ends)
    for link in range(6):
        expected = half_space_clearance(starts[link], ends[link], np.array([0, 0, 3.0]),
                                        np.array([0, 0, -1.0]), 0.01)
        assert expected > 0.1
        assert pairs.clearance[0, link] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_half_space_near_pairs_match_signed_height(seed: int) -> None:
    """Near pairs go through coal: its half-space must have our solid side (regression)."""
    rng = np.random.default_rng(200 + seed)
    starts, ends = random_segments(rng, 6, spread=0.5)
    normal = rng.normal(0, 1, 3)
    normal /= np.linalg.norm(normal)
    point = rng.normal(0, 0.3, 3) - 1.0 * normal
    obstacle = Obstacle("plane", "half_space", point, 0.05, FAR, normal=normal)
    engine = DistanceEngine((obstacle,), np.full(6, 0.01))
    pairs = engine.compute(starts, ends)
    for link in range(6):
        expected = half_space_clearance(starts[link], ends[link], point, normal, 0.01)
        assert pairs.clearance[0, link] == pytest.approx(expected, abs=1e-9)
        np.testing.assert_allclose(pairs.normals[0, link], normal, atol=1e-9)


def test_link_just_below_the_ceiling_is_clear() -> None:
    """0.05 m below the ceiling (radius 0.01): clearance 0.04, normal pointing down."""
    engine = DistanceEngine((ceiling(2.3, 0.1),), np.array([0.01]))
    starts, ends = np.array([[0.0, 0, 2.25]]), np.array([[1.0, 0, 2.25]])
    pairs = engine.compute(starts, ends)
    assert pairs.clearance[0, 0] == pytest.approx(0.04, abs=1e-9)
    np.testing.assert_allclose(pairs.normals[0, 0], [0, 0, -1], atol=1e-9)
    assert_normal_increases_clearance(engine, starts, ends)


def test_half_space_normal_is_normalised() -> None:
    obs = Obstacle("p", "half_space", np.zeros(3), 0.05, 0.1, normal=np.array([0, 0, -5.0]))
    np.testing.assert_allclose(obs.normal, [0, 0, -1])


# -------------------------------------------------------------- attractive spheres
@pytest.mark.parametrize("seed", range(5))
def test_attractive_sphere_is_keep_in(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    center, big_r = rng.normal(0, 0.2, 3), 1.5
    starts, ends = random_segments(rng, 8, spread=0.7)
    radius = rng.uniform(0.0, 0.03, 8)
    obs = Obstacle("room", "attractive_sphere", center, 0.05, 0.1, radius=big_r)
    engine = DistanceEngine((obs,), radius)
    pairs = engine.compute(starts, ends)
    for link in range(8):
        far = max(np.linalg.norm(starts[link] - center), np.linalg.norm(ends[link] - center))
        assert pairs.clearance[0, link] == pytest.approx(big_r - far - radius[link], abs=1e-12)


def test_attractive_sphere_normal_points_to_the_centre() -> None:
    rng = np.random.default_rng(11)
    obs = Obstacle("room", "attractive_sphere", np.array([0.1, 0, 0.2]), 0.05, FAR, radius=1.2)
    starts, ends = random_segments(rng, 5, spread=0.3, length=0.3)
    engine = DistanceEngine((obs,), np.full(5, 0.01))
    pairs = engine.compute(starts, ends)
    assert np.all(pairs.near)
    assert_normal_increases_clearance(engine, starts, ends)


# -------------------------------------------------------------- shell with an aperture
@pytest.fixture
def shell_engine() -> DistanceEngine:
    """A wall of radius 1 about the origin, with an aperture (zone r = 0.2) at the bottom."""
    shell = Obstacle("shell", "attractive_sphere", np.zeros(3), 0.05, 0.1, radius=1.0,
                     entrance_zones=(EntranceZone(np.array([0.0, 0.0, -1.0]), 0.2),))
    return DistanceEngine((shell,), np.array([0.01]))


def _shell(engine: DistanceEngine, a, b) -> float:
    return float(engine.compute(np.array([a], dtype=float), np.array([b], dtype=float)).clearance[0, 0])


#: The aperture's rim: |p| = 1 and |p - (0, 0, -1)| = 0.2 meet at z = -0.98, radius sqrt(0.0396).
RIM_RADIUS = math.sqrt(1.0 - 0.98 ** 2)


def _not_penalised(clearance: float, *allowed: float) -> bool:
    """Positive and one of the allowed values (the rim, if modelled, is a solid ring)."""
    return clearance > 0 and any(clearance == pytest.approx(v, abs=1e-9) for v in allowed)


def test_shell_crossing_inside_the_zone_is_not_penalised(shell_engine) -> None:
    # on the axis of the aperture, wholly inside the zone: ignored, or the rim's distance
    clearance = _shell(shell_engine, [0, 0, -1.1], [0, 0, -0.9])
    assert clearance == np.inf or _not_penalised(clearance, RIM_RADIUS - 0.01)
    # through the zone, out on both sides: the parts outside the zone are 0.2 m from the
    # wall (outside: z in [-1.3, -1.2]; inside: z in [-0.8, -0.5]), the rim is ~0.199 m away
    clearance = _shell(shell_engine, [0, 0, -1.3], [0, 0, -0.5])
    assert _not_penalised(clearance, 0.2 - 0.01, RIM_RADIUS - 0.01)


def test_shell_crossing_outside_the_zone_is_penetration(shell_engine) -> None:
    clearance = _shell(shell_engine, [1.1, 0, 0], [0.95, 0, 0])
    # deepest side of the crossing: 0.05 inside or 0.1 outside -> the smaller escape, 0.05
    assert clearance == pytest.approx(-0.05 - 0.01, abs=1e-9)
    # a chord that leaves the shell and comes back, away from the zone
    assert _shell(shell_engine, [0.8, 0, 0.8], [0.8, 0, -0.3]) < 0


def test_shell_outside_and_inside_are_positive(shell_engine) -> None:
    # wholly outside: the nearest point's distance to the wall
    assert _shell(shell_engine, [1.5, 0, 0], [2.0, 0, 0.2]) == pytest.approx(0.5 - 0.01, abs=1e-9)
    # wholly inside: the farthest point's distance to the wall (keep-in)
    assert _shell(shell_engine, [0.2, 0, 0], [0.6, 0, 0]) == pytest.approx(0.4 - 0.01, abs=1e-9)


def test_shell_normals_increase_clearance() -> None:
    shell = Obstacle("shell", "attractive_sphere", np.zeros(3), 0.05, FAR, radius=1.0,
                     entrance_zones=(EntranceZone(np.array([0.0, 0.0, -1.0]), 0.2),))
    engine = DistanceEngine((shell,), np.full(3, 0.01))
    starts = np.array([[1.5, 0, 0.1], [0.2, 0.1, 0], [0.3, 0, -1.4]])
    ends = np.array([[2.0, 0, 0.3], [0.6, 0, 0.2], [-0.2, 0, -1.5]])
    assert np.all(engine.compute(starts, ends).clearance > 0)
    assert_normal_increases_clearance(engine, starts, ends)


# ------------------------------------------------------------- reduced Jacobian J_d0
@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("seed", range(3))
def test_reduced_jacobian_is_the_clearance_derivative(make_random_snake, random_q, plane: str,
                                                      seed: int) -> None:
    rng = np.random.default_rng(400 + seed + (0 if plane == "xz" else 50))
    robot = make_random_snake(rng, plane)
    kin = Kinematics(robot)
    q = random_q(rng, robot)
    kin.update(q)
    segs = robot.segments
    # a sphere next to a random link (clear of it) and a keep-in sphere around everything
    # (retry until the sphere is clear of every link and one link is clearly the nearest)
    for _ in range(1000):
        link = int(rng.integers(1, segs.count))
        mid = kin.segment_start[link] + rng.uniform(0.2, 0.8) * (kin.segment_end[link]
                                                               - kin.segment_start[link])
        offset = rng.normal(0, 1, 3)
        if plane == "xz":
            offset[1] = 0.0
        centre = mid + 0.2 * offset / np.linalg.norm(offset)
        gaps = np.sort([sphere_clearance(a, b, centre, 0.1, r) for a, b, r in
                        zip(kin.segment_start, kin.segment_end, segs.radius, strict=True)])
        if gaps[0] > 0.02 and gaps[1] - gaps[0] > 0.02:
            break
    else:
        pytest.fail("no clear placement found")
    top = float(np.max(kin.segment_end[:, 2]))
    obstacles = (
        sphere("near", centre, 0.1, di=FAR),
        Obstacle("room", "attractive_sphere", np.array([0.2, 0.1, 0.3]), 0.05, FAR, radius=15.0),
        Obstacle("ceiling", "half_space", np.array([0.0, 0.0, top + 0.3]), 0.05, FAR,
                 normal=np.array([0.1, 0.0, -1.0])),
    )
    count = len(obstacles)
    engine = DistanceEngine(obstacles, segs.radius)
    state = ObstacleState.from_pairs(engine.compute(kin.segment_start, kin.segment_end))
    assert np.all(state.clearance > 0)
    task = ObstacleAvoidanceTask(np.full(count, 0.05), np.full(count, FAR), np.full(count, 0.025))
    jd = task.reduced_jacobians(kin, state.critical_link, state.link_point, state.normal)
    assert jd.shape == (count, robot.nv)

    def clearances(qq: np.ndarray) -> np.ndarray:
        kin.update(qq)
        pairs = engine.compute(kin.segment_start, kin.segment_end)
        return pairs.clearance[np.arange(count), state.critical_link]

    h = 1e-6
    numeric = np.zeros_like(jd)
    for j in range(robot.nv):
        dq = np.zeros(robot.nv)
        dq[j] = h
        numeric[:, j] = (clearances(q + dq) - clearances(q - dq)) / (2 * h)
    np.testing.assert_allclose(jd, numeric, atol=1e-6)


# ------------------------------------------------------------------- ObstacleState
def test_obstacle_state_picks_the_minimum_link() -> None:
    rng = np.random.default_rng(9)
    n_obs, n_links = 4, 6
    clearance = rng.uniform(-0.1, 1.0, (n_obs, n_links))
    clearance[2] = np.inf  # every link excluded
    clearance[3, :3] = np.inf
    points = rng.normal(size=(n_obs, n_links, 3))
    obstacle_points = rng.normal(size=(n_obs, n_links, 3))
    normals = rng.normal(size=(n_obs, n_links, 3))
    pairs = PairDistances.from_dense(clearance, points, obstacle_points, normals,
                                     np.isfinite(clearance))
    state = ObstacleState.from_pairs(pairs)
    for k in (0, 1, 3):
        link = int(np.argmin(clearance[k]))
        assert state.critical_link[k] == link
        assert state.clearance[k] == clearance[k, link]
        np.testing.assert_array_equal(state.link_point[k], points[k, link])
        np.testing.assert_array_equal(state.obstacle_point[k], obstacle_points[k, link])
        np.testing.assert_array_equal(state.normal[k], normals[k, link])
    assert state.critical_link[2] == -1
    assert state.clearance[2] == np.inf


def test_obstacle_state_without_obstacles() -> None:
    engine = DistanceEngine((), np.full(3, 0.01))
    state = ObstacleState.from_pairs(engine.compute(np.zeros((3, 3)), np.ones((3, 3))))
    assert state.clearance.shape == (0,)
    assert state.critical_link.shape == (0,)


# -------------------------------------------------------------------- validation
DM_DI = "critical_distance < influence_distance"


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"kind": "repulsive_sphere", "radius": -0.2}, "radius must be > 0"),
    ({"kind": "attractive_sphere", "radius": 0.0}, "radius must be > 0"),
    ({"kind": "repulsive_sphere", "radius": float("nan")}, "radius must be > 0"),
    ({"kind": "repulsive_sphere", "radius": 0.2, "critical_distance": 0.1}, DM_DI),
    ({"kind": "repulsive_sphere", "radius": 0.2, "critical_distance": 0.2}, DM_DI),
    ({"kind": "repulsive_sphere", "radius": 0.2, "critical_distance": -0.01}, DM_DI),
    ({"kind": "half_space", "normal": np.zeros(3)}, "normal must be non-zero"),
    ({"kind": "repulsive_sphere", "radius": 0.2, "center": np.array([0, np.nan, 0])}, "center"),
    ({"kind": "repulsive_box", "half_extents": np.array([0.1, 0.0, 0.1])}, "half_extents must be > 0"),
    ({"kind": "cone", "radius": 0.2}, "unknown kind"),
])
def test_obstacle_validation(kwargs: dict, fragment: str) -> None:
    args = {"name": "bad", "center": np.zeros(3), "critical_distance": 0.05,
            "influence_distance": 0.1} | kwargs
    with pytest.raises(ObstacleError, match=fragment) as info:
        Obstacle(**args)
    assert "'bad'" in str(info.value)


def test_excluded_link_out_of_range_is_refused() -> None:
    obs = sphere("drum", [0, 0, 0], 0.4, excluded_links=frozenset({5}))
    with pytest.raises(ObstacleError, match="does not exist"):
        DistanceEngine((obs,), np.full(5, 0.01))


def test_entrance_zone_validation() -> None:
    with pytest.raises(ObstacleError, match="radius must be > 0"):
        EntranceZone(np.zeros(3), -1.0)
    with pytest.raises(ObstacleError, match="center"):
        EntranceZone(np.zeros(2), 1.0)


# ------------------------------------------------------------ the thesis's start states
def test_torus_start_link_2_is_d_i_from_the_drum() -> None:
    """SPEC §2: link 1 inside the drum, link 2 exactly d_i = 0.1 m from its surface."""
    scenario = hk.load_scenario(TORUS_CONFIG)
    drum = scenario.obstacles[0]
    assert drum.name == "drum"
    kin = Kinematics(scenario.robot)
    kin.update(scenario.q0)
    r = scenario.robot.segments.radius
    analytic = np.array([sphere_clearance(a, b, drum.center, drum.radius, rr)
                         for a, b, rr in zip(kin.segment_start, kin.segment_end, r, strict=True)])
    assert analytic[0] < 0  # link 1 lies inside the drum
    assert analytic[1] == pytest.approx(0.1 - 0.01, abs=1e-12)
    # the same pair through the engine, with the drum not excluding link 2
    open_drum = sphere("drum", drum.center, drum.radius, di=drum.influence_distance)
    pairs = DistanceEngine((open_drum,), r).compute(kin.segment_start, kin.segment_end)
    np.testing.assert_allclose(pairs.clearance[0], analytic, atol=1e-9)
    # the scenario's drum ignores links 1-3, so the start is clear
    real = DistanceEngine(scenario.obstacles, r).compute(kin.segment_start, kin.segment_end)
    np.testing.assert_array_equal(real.clearance[0, :3], np.inf)
    assert np.all(real.clearance > 0)


def test_prototype_start_clears_its_obstacle_by_0_17() -> None:
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    obstacle = scenario.obstacles[0]
    kin = Kinematics(scenario.robot)
    kin.update(scenario.q0)
    surface = min(sphere_clearance(a, b, obstacle.center, obstacle.radius, 0.0)
                  for a, b in zip(kin.segment_start, kin.segment_end, strict=True))
    assert surface == pytest.approx(0.17, abs=0.005)
    state = ObstacleState.from_pairs(DistanceEngine(scenario.obstacles, scenario.robot.segments.radius)
                                     .compute(kin.segment_start, kin.segment_end))
    assert state.clearance[0] == pytest.approx(surface - 0.01, abs=1e-9)
    assert state.critical_link[0] == 1  # link 2 (1-based) is the nearest


@pytest.mark.parametrize(("zoned", "planar"), [(True, True), (True, False), (False, False)])
def test_vectorised_shell_matches_the_per_link_reference(zoned: bool, planar: bool) -> None:
    """The all-links path (compiled) of a shell with a hole, or of a keep-in sphere, agrees
    with the link-by-link one: clipping, rim, both points and normals, planar and 3D."""
    zones = (EntranceZone(np.array([-0.925, 0.0, 1.55]), 0.2),) if zoned else ()
    shell = Obstacle("outer", "attractive_sphere", np.array([-0.9, 0.0, 3.0]), 0.05, 0.1,
                     radius=1.45, entrance_zones=zones)
    engine = DistanceEngine((shell,), np.full(13, 0.01))
    rng = np.random.default_rng(123)
    plane = np.array([1.0, 0.0, 1.0]) if planar else np.ones(3)
    compared = 0
    for _ in range(300):
        centre = np.array([-0.925, 0.0, 1.55]) + rng.normal(0.0, 0.4, 3) * plane
        starts = centre + rng.normal(0.0, 0.3, (13, 3)) * plane
        ends = starts + rng.normal(0.0, 0.3, (13, 3)) * plane
        pairs = engine.compute(starts, ends)
        for link in range(13):
            ref = engine._pair(0, shell, starts[link], ends[link], 0.01)
            if ref is None:
                assert np.isinf(pairs.clearance[0, link])
                continue
            compared += 1
            assert pairs.clearance[0, link] == pytest.approx(ref[0], abs=1e-12)
            np.testing.assert_allclose(pairs.link_points[0, link], ref[1], atol=1e-12)
            np.testing.assert_allclose(pairs.obstacle_points[0, link], ref[2], atol=1e-12)
            np.testing.assert_allclose(pairs.normals[0, link], ref[3], atol=1e-12)
    assert compared > 1000


@pytest.mark.parametrize("seed", range(6))
def test_closed_form_spheres_and_half_spaces_match_coal(seed: int) -> None:
    """Spheres and half-spaces never go to coal in ``compute``; their closed-form critical
    points, normals and clearances agree with coal's GJK on the same capsules."""
    rng = np.random.default_rng(seed)
    obstacles = tuple(
        Obstacle(f"s{k}", "repulsive_sphere", rng.uniform(-1, 1, 3), 0.02, FAR,
                 radius=float(rng.uniform(0.05, 0.4))) for k in range(3)) + tuple(
        Obstacle(f"h{k}", "half_space", rng.uniform(-1, 1, 3), 0.02, FAR,
                 normal=rng.normal(size=3)) for k in range(2))
    radius = rng.uniform(0.0, 0.03, 8)
    engine = DistanceEngine(obstacles, radius)
    starts = rng.uniform(-1.5, 1.5, (8, 3))
    ends = starts + rng.normal(scale=0.4, size=(8, 3))
    pairs = engine.compute(starts, ends)
    for k in range(len(obstacles)):
        for link in range(8):
            d, p_link, p_obs, n = engine._coal_pair(k, starts[link], ends[link],
                                                    float(radius[link]))
            assert pairs.clearance[k, link] == pytest.approx(d, abs=1e-7)
            if d > 1e-6:  # coal's points are unique only outside the obstacle
                np.testing.assert_allclose(pairs.link_points[k, link], p_link, atol=1e-6)
                np.testing.assert_allclose(pairs.obstacle_points[k, link], p_obs, atol=1e-6)
                np.testing.assert_allclose(pairs.normals[k, link], n, atol=1e-6)


def test_pair_clearance_is_the_clearance_of_compute() -> None:
    """The step check's per-pair query agrees with the batched one, kind by kind (coal's
    GJK against the closed forms for the sphere and the half-space: 1e-6). Plain lists
    are accepted for every vector argument."""
    rng = np.random.default_rng(3)
    obstacles = (
        Obstacle("s", "repulsive_sphere", [0.3, 0.0, 0.2], 0.02, FAR, radius=0.2),
        Obstacle("h", "half_space", [0.0, 0.0, -0.5], 0.02, FAR, normal=[0.0, 0.0, 1.0]),
        Obstacle("c", "repulsive_capsule", [-0.4, 0.1, 0.0], 0.02, FAR, radius=0.1,
                 half_extents=[0.0, 0.0, 0.3]),
        Obstacle("b", "repulsive_box", [0.0, -0.5, 0.4], 0.02, FAR,
                 half_extents=[0.2, 0.1, 0.3]),
        Obstacle("z", "repulsive_sphere", [0.0, 0.6, 0.0], 0.02, FAR, radius=0.3,
                 entrance_zones=(EntranceZone([0.0, 0.3, 0.0], 0.15),)),
        Obstacle("k", "attractive_sphere", [0.0, 0.0, 0.0], 0.02, FAR, radius=3.0),
    )
    engine = DistanceEngine(obstacles, np.full(6, 0.01))
    starts = rng.uniform(-1, 1, (6, 3))
    ends = starts + rng.normal(scale=0.3, size=(6, 3))
    pairs = engine.compute(starts, ends)
    for k in range(len(obstacles)):
        for link in range(6):
            assert engine.pair_clearance(k, link, starts[link], ends[link]) == pytest.approx(
                pairs.clearance[k, link], abs=1e-6), (obstacles[k].name, link)


@pytest.mark.parametrize("seed", range(6))
def test_every_obstacle_has_its_critical_pair_and_near_pairs_their_points(seed: int) -> None:
    """Points and normals are only computed for pairs within d_i and for each obstacle's
    nearest link: every obstacle's critical pair (what reports and per-obstacle rows use)
    must be among them, consistent with its clearance, whatever the distance."""
    rng = np.random.default_rng(300 + seed)
    obstacles = tuple(
        Obstacle(f"s{k}", "repulsive_sphere", rng.uniform(-2, 2, 3), 0.02, 0.1,
                 radius=float(rng.uniform(0.05, 0.4)),
                 excluded_links=(0,) if k == 0 else ()) for k in range(5)) + tuple(
        Obstacle(f"h{k}", "half_space", rng.uniform(-2, 2, 3), 0.02, 0.1,
                 normal=rng.normal(size=3)) for k in range(2))
    radius = np.full(12, 0.01)
    engine = DistanceEngine(obstacles, radius)
    starts = np.cumsum(rng.normal(scale=0.3, size=(12, 3)), axis=0)
    ends = np.vstack([starts[1:], starts[-1] + rng.normal(scale=0.3, size=3)])
    pairs = engine.compute(starts, ends)
    state = ObstacleState.from_pairs(pairs)
    assert state.critical_link[0] != 0  # excluded link never critical
    for k, obstacle in enumerate(obstacles):
        link = int(state.critical_link[k])
        expected = (sphere_clearance(starts[link], ends[link], obstacle.center, obstacle.radius,
                                     0.01) if obstacle.kind == "repulsive_sphere"
                    else half_space_clearance(starts[link], ends[link], obstacle.center,
                                              obstacle.normal, 0.01))
        assert state.clearance[k] == pytest.approx(expected, abs=1e-9)
        assert np.linalg.norm(state.normal[k]) == pytest.approx(1.0, abs=1e-12)
        gap = state.link_point[k] - state.obstacle_point[k]
        assert gap @ state.normal[k] == pytest.approx(state.clearance[k], abs=1e-9)
    for k, link in zip(*np.nonzero(pairs.near), strict=True):
        assert np.linalg.norm(pairs.normals[k, link]) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("exclusions", [True, False])
@pytest.mark.parametrize("seed", range(8))
def test_compiled_sphere_pairs_agree_with_the_plain_formula(seed: int, exclusions: bool) -> None:
    """The compiled sphere kernel against a plain per-pair loop (eqs. 3.5-3.6): every
    clearance, the near set, the critical pairs, and the points and normals of every
    pair that has them; centres beside, touching, inside and on the axis of links. With
    and without excluded pairs (without, the kernel scans the far spheres' rows short)."""
    rng = np.random.default_rng(500 + seed)
    n_links = 30
    starts = np.cumsum(rng.normal(scale=0.2, size=(n_links, 3)), axis=0) + 3.0  # off the origin
    ends = np.vstack([starts[1:], starts[-1] + rng.normal(scale=0.2, size=3)])
    radius = rng.uniform(0.005, 0.03, n_links)
    obstacles = []
    for k in range(20):  # beside random links: near, touching, penetrating and far
        link = int(rng.integers(n_links))
        point = starts[link] + rng.uniform() * (ends[link] - starts[link])
        r_s = float(rng.uniform(0.05, 0.3))
        offset = rng.normal(size=3)
        offset *= (r_s + rng.uniform(-0.05, 0.6)) / np.linalg.norm(offset)
        if k == 1:  # a centre on the link's axis: no direction, the +z fallback
            offset[:] = 0.0
        obstacles.append(Obstacle(f"s{k}", "repulsive_sphere", point + offset, 0.02, 0.1,
                                  radius=r_s,
                                  excluded_links=(link,) if exclusions and k % 7 == 0 else ()))
    engine = DistanceEngine(tuple(obstacles), radius)
    pairs = engine.compute(starts, ends)
    expected = np.full((20, n_links), np.inf)
    for k, obstacle in enumerate(obstacles):
        for link in range(n_links):
            if link not in obstacle.excluded_links:
                expected[k, link] = sphere_clearance(starts[link], ends[link], obstacle.center,
                                                     obstacle.radius, radius[link])
    assert (expected < 0.1).any() and (expected < 0).any()
    np.testing.assert_allclose(pairs.clearance, expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(pairs.near, expected < 0.1)
    state = ObstacleState.from_pairs(pairs)
    np.testing.assert_array_equal(state.critical_link, np.argmin(expected, axis=1))
    assert pairs.critical_hint is not None  # the kernel's scan, and the table's scan agree
    scanned = ObstacleState.from_pairs(dataclasses.replace(pairs, critical_hint=None))
    for field_name in ("clearance", "critical_link", "link_point", "obstacle_point", "normal"):
        np.testing.assert_array_equal(getattr(state, field_name), getattr(scanned, field_name))
    with_points = pairs.near.copy()
    with_points[np.arange(20), state.critical_link] = True
    for k, link in zip(*np.nonzero(with_points), strict=True):
        normal, center = pairs.normals[k, link], obstacles[k].center
        a, b = starts[link], ends[link]
        t = np.clip((center - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        closest = a + t * (b - a)
        want = (closest - center) / np.linalg.norm(closest - center) if k != 1 else None
        if want is not None:
            np.testing.assert_allclose(normal, want, atol=1e-12)
        np.testing.assert_allclose(pairs.link_points[k, link], closest - radius[link] * normal,
                                   atol=1e-12)
        np.testing.assert_allclose(pairs.obstacle_points[k, link],
                                   center + obstacles[k].radius * normal, atol=1e-12)
        gap = pairs.link_points[k, link] - pairs.obstacle_points[k, link]
        assert gap @ normal == pytest.approx(pairs.clearance[k, link], abs=1e-9)
    far = ~with_points  # far pairs keep zero points: their cost is not paid
    assert not pairs.normals[far].any() and not pairs.link_points[far].any()
    # the near pairs as the kernel lists them: np.nonzero's pairs, in its order
    assert pairs.near_list is not None
    for got, want in zip(pairs.near_pairs(), np.nonzero(expected < 0.1), strict=True):
        np.testing.assert_array_equal(got, want)
    other = np.full(20, 0.3)  # another influence distance: its own scan, not the list
    for got, want in zip(pairs.within(other), np.nonzero(expected < 0.3), strict=True):
        np.testing.assert_array_equal(got, want)
    # the engine's one-call state (the control tick's) is the one assembled from the table
    fused = engine.state(starts, ends)
    for field_name in ("clearance", "critical_link", "link_point", "obstacle_point", "normal"):
        np.testing.assert_array_equal(getattr(fused, field_name), getattr(state, field_name))
    for field_name in ("clearance", "near", "point_index", "pair_link_points",
                       "pair_obstacle_points", "pair_normals", "influence", "critical_hint"):
        np.testing.assert_array_equal(getattr(fused.pairs, field_name), getattr(pairs, field_name))
    for got, want in zip(fused.pairs.near_pairs(), pairs.near_pairs(), strict=True):
        np.testing.assert_array_equal(got, want)


def test_near_pairs_of_mixed_worlds_are_the_near_table() -> None:
    """With a half-space and a box beside the spheres the engine has no ready list:
    near_pairs() scans the near table; the guard rows' pairs are the same either way."""
    rng = np.random.default_rng(77)
    starts, ends = random_segments(rng, 12, spread=0.3)
    obstacles = (sphere("s", starts[3] + [0.0, 0.0, 0.12], 0.05),
                 ceiling(float(np.max(starts[:, 2])) + 0.05, 0.1),
                 Obstacle("b", "repulsive_box", starts[7] + [0.0, 0.0, 0.1], 0.02, 0.1,
                          half_extents=np.array([0.05, 0.05, 0.05])))
    pairs = DistanceEngine(obstacles, np.full(12, 0.01)).compute(starts, ends)
    assert pairs.near_list is None and pairs.near.any()
    for got, want in zip(pairs.near_pairs(), np.nonzero(pairs.near), strict=True):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed", range(4))
def test_critical_pairs_follow_argmin(seed: int) -> None:
    """ObstacleState.from_pairs (compiled) against np.argmin: ties go to the first link,
    an obstacle with no finite clearance gets link -1, a NaN counts as nearest."""
    rng = np.random.default_rng(900 + seed)
    clearance = np.round(rng.uniform(-0.1, 0.5, (7, 9)), 1)  # many ties
    clearance[1] = np.inf
    clearance[2, 4] = np.nan
    points = [rng.normal(size=(7, 9, 3)) for _ in range(3)]
    pairs = PairDistances.from_dense(clearance, *points, clearance < 0.1)
    state = ObstacleState.from_pairs(pairs)
    link = np.argmin(clearance, axis=1)
    rows = np.arange(7)
    np.testing.assert_array_equal(state.clearance, clearance[rows, link])
    np.testing.assert_array_equal(state.critical_link,
                                  np.where(np.isfinite(clearance[rows, link]), link, -1))
    assert state.critical_link[1] == -1 and state.critical_link[2] == -1
    for got, want in zip((state.link_point, state.obstacle_point, state.normal), points,
                         strict=True):
        np.testing.assert_array_equal(got, want[rows, link])


def test_compiled_paths_reject_mis_shaped_input(make_random_snake) -> None:
    """The compiled loops do not check indices, so their callers check shapes: wrong
    segment, q or pair arrays are a clear error, never a read past an array."""
    rng = np.random.default_rng(7)
    robot = make_random_snake(rng, "xz")
    links = robot.segments.count
    engine = DistanceEngine((Obstacle("s", "repulsive_sphere", np.ones(3), 0.02, 0.1, radius=0.1),),
                            robot.segments.radius)
    with pytest.raises(ObstacleError, match=rf"shape \({links}, 3\)"):
        engine.compute(np.zeros((links + 1, 3)), np.zeros((links + 1, 3)))
    kin = Kinematics(robot)
    kin.update(np.zeros(robot.nv))
    with pytest.raises(ValueError, match="shape"):
        kin.segments_at(np.zeros(robot.nv + 1))
    with pytest.raises(ValueError, match="links in"):
        kin.reduced_jacobians(np.zeros((1, 3)), np.array([links]), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="shape"):
        hk.tasks.JointLimitTask(robot.lower, robot.upper).bounds(np.zeros(robot.nv + 2), 0.01)


def test_pair_points_are_kept_for_near_and_critical_pairs_only() -> None:
    """PairDistances.points gives the stored points of near and critical pairs (the same as
    the dense views), and refuses a far pair, whose points were never computed."""
    starts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    ends = starts + np.array([1.0, 0.0, 0.0])
    near = Obstacle("near", "repulsive_sphere", np.array([0.5, 0.0, 0.2]), 0.02, 0.2, radius=0.1)
    far = Obstacle("far", "repulsive_sphere", np.array([2.5, 0.0, 3.0]), 0.02, 0.2, radius=0.1)
    pairs = DistanceEngine((near, far), np.full(3, 0.01)).compute(starts, ends)
    np.testing.assert_array_equal(pairs.near, [[True, False, False], [False, False, False]])
    obs, links = np.array([0, 1]), np.array([0, 2])  # a near pair, the far sphere's nearest
    p_link, p_obs, normal = pairs.points(obs, links)
    np.testing.assert_allclose(p_link[0], [0.5, 0.0, 0.01])
    np.testing.assert_allclose(normal[1], [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(p_obs, pairs.obstacle_points[obs, links])
    with pytest.raises(ValueError, match="no critical points"):
        pairs.points(np.array([1]), np.array([0]))  # far and not the nearest


@pytest.mark.parametrize("exclusions", [True, False])
def test_sphere_kernel_with_a_nan_link_agrees_with_the_table_scan(exclusions: bool) -> None:
    """A link with a NaN end (a corrupted posture): its column of the table is NaN, no
    pair of it is near, and each sphere's critical pair is the table scan's (np.argmin:
    the NaN counts as nearest), with and without excluded pairs (the kernel's two paths);
    a far sphere's nearest pairs keep their points."""
    rng = np.random.default_rng(3)
    n_links = 9
    starts = np.cumsum(rng.normal(scale=0.2, size=(n_links, 3)), axis=0)
    ends = np.vstack([starts[1:], starts[-1] + 0.1])
    balls = tuple(sphere(f"s{k}", starts[2 * k] + [0.0, 0.0, 0.12 + 0.2 * k], 0.1,
                         excluded_links=(0,) if exclusions and k == 1 else ())
                  for k in range(4))
    engine = DistanceEngine(balls, np.full(n_links, 0.01))
    clean = engine.compute(starts, ends)
    assert (clean.clearance < 0.1).any() and (clean.clearance.min(axis=1) > 0.1).any()
    starts[4, 1] = np.nan
    pairs = engine.compute(starts, ends)
    assert np.isnan(pairs.clearance[:, 4]).all()
    others = np.arange(n_links) != 4
    np.testing.assert_array_equal(pairs.clearance[:, others], clean.clearance[:, others])
    np.testing.assert_array_equal(pairs.near, pairs.clearance < 0.1)
    state = ObstacleState.from_pairs(pairs)
    scanned = ObstacleState.from_pairs(dataclasses.replace(pairs, critical_hint=None))
    for field_name in ("clearance", "critical_link", "link_point", "obstacle_point", "normal"):
        np.testing.assert_array_equal(getattr(state, field_name), getattr(scanned, field_name))
    table = np.where(np.isnan(pairs.clearance), np.inf, pairs.clearance)
    nearest = table == table.min(axis=1, keepdims=True)  # every tie of each row's minimum
    assert np.all(pairs.point_index[nearest | pairs.near] >= 0)


def test_sphere_kernel_critical_link_ties_go_to_the_first_and_skip_excluded() -> None:
    """A sphere above the joint of two collinear links is equally near both: its critical
    link is the first, or the second when the first is excluded (as np.argmin on the
    table with excluded pairs at inf)."""
    starts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    ends = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    for excluded, want in (((), 0), ((0,), 1)):
        ball = sphere("tie", [1.0, 0.0, 0.5], 0.1, excluded_links=excluded)
        pairs = DistanceEngine((ball,), np.full(3, 0.01)).compute(starts, ends)
        if not excluded:
            assert pairs.clearance[0, 0] == pairs.clearance[0, 1]  # an exact tie
            assert pairs.clearance[0, 0] > ball.influence_distance  # a far sphere's minimum
            # both tied pairs are the sphere's nearest, so both have points
            np.testing.assert_array_equal(pairs.point_index[0] >= 0, [True, True, False])
        state = ObstacleState.from_pairs(pairs)
        assert state.critical_link[0] == want
        assert state.clearance[0] == pytest.approx(0.5 - 0.1 - 0.01)
        np.testing.assert_allclose(state.link_point[0], [1.0, 0.0, 0.01])
