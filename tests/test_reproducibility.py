"""Reproducibility across processes: the same closed loop gives the same bits.

Two fresh interpreters run the same closed loops, each after leaving different garbage in
the freed heap (NaN in one, 1e300 in the other) and shifting later allocations by a
different amount, with different string hash seeds. A kernel that read memory it never
wrote (an ``np.empty`` entry left unset) or depended on an array's address would give
different bits in the two.

- ``exact``, ``successive`` and ``hqp`` with the daqp backend: identical to the bit.
- ``hqp`` with proxsuite (the default backend): close, not equal. Proxsuite's results
  change in their last bits from one process to another on the same problem, and a last
  bit can change its iterations, within its own tolerance (1e-10 a solve), which the loop
  then carries. Measured: on a 40-tick loop of the review's, q 4e-17 apart after the first
  handed-over tick and 6e-14 three ticks later; in world 3 below, up to 9.4e-11 from the
  first of 12 processes. The same loops with daqp were identical in every run. The test
  allows proxsuite 1e-6: a bound far above what was measured, so that it does not fail
  on proxsuite's spread, and far below a wrong solve.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

CHILD = r"""
import json, sys
import numpy as np
garbage, shift = float(sys.argv[1]), int(sys.argv[2])
for size in (3, 13, 40, 169, 600, 2500, 10000, 40000):  # freed blocks left dirty
    for _ in range(8):
        block = np.full(size, garbage)
        del block
keep = np.empty(shift)  # later allocations land elsewhere
import hyperik_pin as hk
from hyperik_pin.kinematics import Kinematics
from hyperik_pin.obstacles import Obstacle
from hyperik_pin.tasks import PoseTask
from hyperik_pin.urdf import SnakeSpec, snake_urdf_path

def world(seed, plane, joints, count, floor):
    rng = np.random.default_rng(seed)
    spec = SnakeSpec(joints=joints, plane=plane,
                     link_lengths=tuple(float(x) for x in rng.uniform(0.1, 0.4, joints)),
                     link_radius=0.02,
                     limits=tuple(float(x) for x in rng.uniform(0.6, 2.0, joints)))
    robot = hk.RobotModel.from_urdf(snake_urdf_path(spec, cache_dir=sys.argv[3]))
    q = rng.uniform(robot.lower + 0.1, robot.upper - 0.1)
    kin = Kinematics(robot)
    kin.update(q)
    obstacles = []
    for k in range(count):  # beside the body, clear of it
        link = int(rng.integers(robot.segments.count))
        p = kin.segment_start[link] + rng.random() * (kin.segment_end[link]
                                                      - kin.segment_start[link])
        d = rng.normal(size=3)
        if plane == "xz":
            d[1] = 0.0
        d /= np.linalg.norm(d)
        r = float(rng.uniform(0.05, 0.2))
        obstacles.append(Obstacle(f"s{k}", "repulsive_sphere", p + d * (r + 0.02 + 0.05 * rng.random()),
                                  0.01, 0.15, radius=r))
    if floor:
        low = float(np.min(kin.segment_start[:, 2])) - 0.05
        obstacles.append(Obstacle("floor", "half_space", np.array([0.0, 0.0, low]), 0.01, 0.15,
                                  normal=np.array([0.0, 0.0, 1.0])))
    goal = obstacles[0].center.copy()  # through an obstacle: the levels conflict
    return robot, q, tuple(obstacles), goal

runs = {}
for seed, plane, joints, count, floor in ((1, "xz", 9, 4, True), (2, "3d", 7, 3, False),
                                           (3, "xz", 12, 5, False)):
    for method, backend in (("exact", None), ("successive", None), ("hqp", "daqp"),
                            ("hqp", "proxsuite")):
        robot, q, obstacles, goal = world(seed, plane, joints, count, floor)
        settings = hk.ControllerSettings(dt=0.02, max_joint_velocity=3.0,
                                         **({} if backend is None else {"qp_backend": backend}))
        pose = PoseTask(position_axes=(0, 2) if plane == "xz" else (0, 1, 2), gain=20.0)
        ctl = hk.Controller(robot, obstacles, lambda t, goal=goal: (goal, np.zeros(3)), method,
                            settings, pose)
        trace, statuses = [], []
        for k in range(40):
            qdot, report = ctl.step(q, 0.02 * k)
            q = ctl.integrate(q, qdot)
            trace.append(np.concatenate([q, qdot, [report.ee_error, report.step_scale]]).tolist())
            statuses.append(sorted(report.level_status.items()))
        runs[f"{seed} {method} {backend}"] = {"trace": np.array(trace).tobytes().hex(),
                                              "statuses": statuses}
print(json.dumps(runs))
"""


def _run(garbage: float, shift: int, hash_seed: str, cache: str) -> dict[str, dict[str, object]]:
    env = dict(os.environ, PYTHONHASHSEED=hash_seed)
    done = subprocess.run([sys.executable, "-c", CHILD, repr(garbage), str(shift), cache],
                          capture_output=True, text=True, env=env, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def _trace(run: dict[str, object]) -> np.ndarray:
    return np.frombuffer(bytes.fromhex(str(run["trace"])), dtype=np.float64)


def test_closed_loops_are_the_same_in_two_processes(tmp_path):
    first = _run(float("nan"), 1, "1", str(tmp_path))
    second = _run(1e300, 4099, "2", str(tmp_path))
    assert first.keys() == second.keys() and len(first) == 12
    for name, run in first.items():
        other = second[name]
        a, b = _trace(run), _trace(other)
        assert np.all(np.isfinite(a)), name
        if name.endswith("proxsuite"):
            np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-6, err_msg=name)
        else:
            assert run["trace"] == other["trace"], (
                f"{name}: the two processes differ, by up to {np.max(np.abs(a - b)):.3g}")
            assert run["statuses"] == other["statuses"], name
