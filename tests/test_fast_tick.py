"""The fast tick against a straightforward reference tick (issue 5).

The controller's hot path batches the forward kinematics (``SerialChainFK``), computes
the reduced Jacobians of all critical points in two matrix products, and gets every
sphere and half-space distance from one vectorised broad phase in closed form. Here each
of those is replaced by the plain version written out below (Pinocchio's joint
placements and one joint Jacobian per critical point, a loop over every (obstacle, link)
pair with the point-segment formula), the same solver runs on top, and the joint
velocities must agree to 1e-9 over short closed-loop runs on random snakes and worlds.
"""

from __future__ import annotations

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin.kinematics import Kinematics
from hyperik_pin.obstacles import DistanceEngine, Obstacle, PairDistances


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
        return PairDistances(clearance, link_pts, obs_pts, normals, clearance < influence)


def _world(rng: np.random.Generator, robot: hk.RobotModel, q: np.ndarray, count: int,
           planar: bool) -> tuple[Obstacle, ...]:
    """Spheres 0-0.3 m off random points of the body (many within d_i), and a plane."""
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
