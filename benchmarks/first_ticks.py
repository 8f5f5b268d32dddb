"""The first tick of a process and the slowest after it, while pairs come near and leave.

A control loop must not stall: once its first tick has compiled its kernels (or loaded them
from numba's cache), no later tick should compile or load again. Each method runs in a
process of its own (so its first tick is a process's first): an 8-joint planar snake 0.14 m
above a floor (a half space, so the near pairs come from the distance table's mask, not the
sphere kernel's list) follows a tip target that moves down and out, so the near pairs go
from two to one (at tick 76, for every method). Printed per method: the first tick, the
median and the slowest of the ticks after it (with its index) [ms], the near pairs' range
and how many times their count changed.

Examples::

    .venv/bin/python benchmarks/first_ticks.py
    .venv/bin/python benchmarks/first_ticks.py --methods exact --ticks 1000 --json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

JOINTS = 8
LINK_LENGTH = 0.15  # [m]
FLOOR_GAP = 0.14  # below the body's lowest point at the start [m]
DT = 0.01  # [s]


def run_method(method: str, ticks: int) -> dict[str, Any]:
    """The timed run of one method, in this process: its figures."""
    import hyperik_pin as hk
    from hyperik_pin.tasks import PoseTask

    spec = hk.SnakeSpec.uniform(JOINTS, LINK_LENGTH, (None,) + (1.2,) * (JOINTS - 1),
                                plane="xz", link_radius=0.02, name=f"first_ticks{JOINTS}")
    robot = hk.RobotModel.from_urdf(hk.snake_urdf_path(spec))
    q = np.full(JOINTS, 0.1)
    kin = hk.Kinematics(robot)
    kin.update(q)
    lowest = float(np.min(np.r_[kin.segment_start[:, 2], kin.segment_end[:, 2]]))
    floor = hk.Obstacle("floor", "half_space", np.array([0.0, 0.0, lowest - FLOOR_GAP]), 0.02,
                        0.15, normal=np.array([0.0, 0.0, 1.0]))
    tip = kin.tip_position.copy()
    velocity = np.array([0.05, 0.0, -0.03])

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return tip + velocity * t, velocity

    controller = hk.Controller(robot, (floor,), target, method, hk.ControllerSettings(dt=DT),
                               PoseTask(position_axes=(0, 2), gain=5.0))
    times, pairs = [], []
    for k in range(ticks):
        begin = time.perf_counter()
        qdot, _ = controller.step(q, k * DT)
        q = controller.integrate(q, qdot)
        times.append(time.perf_counter() - begin)
        assert controller.last_state is not None
        pairs.append(int(controller.last_state.pairs.near_pairs()[0].size))
    later = np.asarray(times[1:]) * 1e3
    return {"method": method, "first_ms": times[0] * 1e3, "median_ms": float(np.median(later)),
            "max_ms": float(later.max()), "max_at": 1 + int(np.argmax(later)),
            "near_pairs_min": min(pairs), "near_pairs_max": max(pairs),
            "pair_changes": int(np.count_nonzero(np.diff(pairs)))}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=["exact", "successive", "hqp"],
                        choices=["exact", "successive", "hqp"])
    parser.add_argument("--ticks", type=int, default=600, help="ticks per method (default 600)")
    parser.add_argument("--json", action="store_true", help="print one JSON list of rows")
    parser.add_argument("--child", help=argparse.SUPPRESS)  # one method, in this process
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.ticks < 2:
        raise SystemExit("--ticks must be at least 2")
    if args.child:
        print(json.dumps(run_method(args.child, args.ticks)))
        return 0
    rows = []
    for method in args.methods:
        done = subprocess.run([sys.executable, __file__, "--child", method, "--ticks",
                               str(args.ticks)], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(done.stderr, file=sys.stderr)
            raise SystemExit(f"{method}: the run failed (exit {done.returncode})")
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'method':>10} {'first':>9} {'median':>8} {'max':>8} {'at tick':>7} "
          f"{'near pairs':>10} {'changes':>7}   [ms]")
    for r in rows:
        print(f"{r['method']:>10} {r['first_ms']:9.1f} {r['median_ms']:8.3f} {r['max_ms']:8.3f} "
              f"{r['max_at']:7d} {r['near_pairs_min']:>4}-{r['near_pairs_max']:<5} "
              f"{r['pair_changes']:7d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
