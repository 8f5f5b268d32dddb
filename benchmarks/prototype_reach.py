"""Lower bounds on the prototype's tip error that no controller can beat (README, Results).

    python benchmarks/prototype_reach.py [--starts 60] [--every 0.5]

Two constrained optimisations (scipy's SLSQP, multi-start) on the planar 5-link arm of
``configs/prototype5.yaml``, with every joint limit and clearance >= 0 to the obstacle
and the ceiling (link radius included):

* along the path: at every ``--every`` seconds of the trajectory, the closest the tip can
  get to the target at all (a static bound: whatever the controller, the error at that
  instant is at least this);
* at the last point with the arm over the obstacle (q1 >= 0.3, the side the path brings
  it to): the closest the tip can get to (1.0, 0.1), with and without the link radius.

It prints the instants whose bound exceeds 1 cm, the largest one, and the end bounds.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    from scipy.optimize import minimize

    import hyperik_pin as hk

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=60, help="random starts per problem")
    parser.add_argument("--every", type=float, default=0.5, help="path sampling [s]")
    args = parser.parse_args(argv)
    scenario = hk.load_scenario(ROOT / "configs" / "prototype5.yaml")
    robot = scenario.robot
    lim = robot.upper.copy()
    obstacle = next(o for o in scenario.obstacles if o.kind == "repulsive_sphere")
    ceiling = next(o for o in scenario.obstacles if o.kind == "half_space")
    centre, radius = obstacle.center[[0, 2]], obstacle.radius
    top = float(ceiling.center[2])
    link = float(np.max(robot.segments.radius))
    kin = hk.Kinematics(robot)

    def joints(q: np.ndarray) -> np.ndarray:
        starts, ends = kin.segments_at(q)
        return np.vstack([starts[:1, [0, 2]], ends[:, [0, 2]]])

    def gaps(q: np.ndarray, link_radius: float) -> np.ndarray:
        p = joints(q)
        out = []
        for a, b in itertools.pairwise(p):
            v = b - a
            t = np.clip((centre - a) @ v / (v @ v), 0.0, 1.0)
            out.append(np.linalg.norm(a + t * v - centre) - radius - link_radius)
        return np.concatenate([out, top - link_radius - p[1:, 1]])

    rng = np.random.default_rng(0)

    def closest(target: np.ndarray, link_radius: float, q1_min: float | None = None) -> float:
        cons = [{"type": "ineq", "fun": lambda q: gaps(q, link_radius)}]
        if q1_min is not None:
            cons.append({"type": "ineq", "fun": lambda q: q[0] - q1_min})
        best = np.inf
        for _ in range(args.starts):
            q0 = rng.uniform(-lim, lim)
            if q1_min is not None:
                q0[0] = rng.uniform(q1_min, lim[0])
            res = minimize(lambda q: float(np.sum((joints(q)[-1] - target) ** 2)), q0,
                           method="SLSQP", bounds=list(zip(-lim, lim, strict=True)),
                           constraints=cons, options={"maxiter": 300, "ftol": 1e-12})
            feasible = np.all(gaps(res.x, link_radius) >= -1e-7) and np.all(np.abs(res.x) <= lim)
            if feasible and (q1_min is None or res.x[0] >= q1_min - 1e-9):
                best = min(best, float(np.linalg.norm(joints(res.x)[-1] - target)))
        return best

    worst = (0.0, 0.0)
    for t in np.arange(0.0, float(scenario.times()[-1]) + 1e-9, args.every):
        target = scenario.target(float(t))[0][[0, 2]]
        bound = closest(target, link)
        if bound > 0.01:
            print(f"t = {t:5.1f} s  target ({target[0]:.3f}, {target[1]:.3f})  "
                  f"static bound {bound:.4f} m")
        worst = max(worst, (bound, float(t)))
    print(f"largest static bound along the path: {worst[0]:.4f} m at t = {worst[1]:.1f} s")
    last = scenario.target(float(scenario.times()[-1]))[0][[0, 2]]
    for r in (link, 0.0):
        print(f"last point ({last[0]:.2f}, {last[1]:.2f}) with the arm over the obstacle "
              f"(q1 >= 0.3), link radius {r:.2f} m: {1e3 * closest(last, r, 0.3):.3f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
