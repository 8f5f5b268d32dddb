"""What making a controller costs as the robot grows: time, Pinocchio ``Data`` objects, memory.

For the latency benchmark's snakes (``step_latency.make_robot``, ``--plane``) of N joints with
its default scatter of O spheres, this makes ``--repeat`` controllers in turn per method
and prints the median time to make one [s], how many Pinocchio ``Data`` objects the making
created and how many its first ``--ticks`` control ticks then created (``Model.createData``
calls: each holds tensors of nv³ entries, 0.36 s to make and 266 MB resident at 200
joints), and the resident memory one live controller adds to the process [MB]
(``/proc/self/statm``, Linux; measured on the first controller of each method, kept alive
while it is read, before its ticks). The robot and its world are made before the clock
starts; each method's kernels are loaded by a first controller that is not timed.

Examples::

    .venv/bin/python benchmarks/controller_making.py
    .venv/bin/python benchmarks/controller_making.py --joints 200 --obstacles 100 --repeat 5
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import functools
import gc
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the benchmark robots and worlds
import step_latency

import hyperik_pin as hk
from hyperik_pin.testing import pinocchio_data_made


def resident_mb() -> float:
    """The process's resident memory [MB] (Linux)."""
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure(joints: int, obstacles: int, method: str, repeat: int, ticks: int = 5,
            plane: str = "xz") -> dict[str, Any]:
    """One configuration's figures: median seconds to make a controller, ``Data`` objects
    made per controller and by its first ``ticks`` ticks (step and integrate), resident MB
    one controller adds. ``plane``: the snakes of ``step_latency.make_robot``."""
    bench = step_latency.make_robot(joints, plane)
    world = bench.world(obstacles, step_latency.world_seed(0, joints, obstacles, None))
    target = bench.target()
    settings = hk.ControllerSettings(dt=step_latency.DT)

    def make() -> hk.Controller:
        return hk.Controller(bench.robot, world, target, method, settings)

    make()  # the kernels' first load, not timed (dropped at once)
    gc.collect()
    before = resident_mb()
    controller, data_made = pinocchio_data_made(make)
    added = resident_mb() - before

    def run(live: hk.Controller) -> None:
        q = bench.q_nominal.copy()
        for k in range(ticks):
            qdot, _ = live.step(q, k * step_latency.DT)
            q = live.integrate(q, qdot)

    tick_data_made = pinocchio_data_made(functools.partial(run, controller))[1]
    del controller
    times = []
    for _ in range(repeat):
        gc.collect()
        start = time.perf_counter()
        controller = make()
        times.append(time.perf_counter() - start)
        del controller
    return {"joints": joints, "obstacles": obstacles, "method": method,
            "median_s": statistics.median(times), "data_made": data_made,
            "tick_data_made": tick_data_made, "resident_added_mb": added}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--joints", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--obstacles", type=int, default=100)
    parser.add_argument("--methods", nargs="+", default=["exact", "hqp"],
                        choices=step_latency.METHODS)
    parser.add_argument("--repeat", type=int, default=3, help="timed controllers (default 3)")
    step_latency.add_plane_argument(parser)
    parser.add_argument("--ticks", type=int, default=5,
                        help="ticks whose Data are counted after the making (default 5)")
    args = parser.parse_args(argv)
    if args.repeat < 1 or min(args.joints) < 2 or args.obstacles < 1 or args.ticks < 0:
        parser.error("--repeat and --obstacles must be >= 1, --ticks >= 0, every --joints >= 2")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    print(f"{'joints':>6} {'obst':>5} {'method':>10} {'make [s]':>9} {'Data':>5} "
          f"{'in ticks':>9} {'+RSS [MB]':>10}")
    for joints in args.joints:
        for method in args.methods:
            row = measure(joints, args.obstacles, method, args.repeat, args.ticks, args.plane)
            print(f"{row['joints']:>6} {row['obstacles']:>5} {row['method']:>10} "
                  f"{row['median_s']:>9.3f} {row['data_made']:>5} {row['tick_data_made']:>9} "
                  f"{row['resident_added_mb']:>10.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
