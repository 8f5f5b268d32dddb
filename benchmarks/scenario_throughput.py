"""Ticks per second of whole scenario runs (torus13, prototype5), per method.

Each scenario is loaded with :func:`hyperik_pin.load_scenario` and run closed-loop over its
whole trajectory with :func:`hyperik_pin.run_scenario`; the throughput is
``steps / wall_time_s`` of the run (everything the loop does: the ticks, the integration
and the recording). The median ``step`` time [µs] the controller reports is shown beside it.

Examples::

    .venv/bin/python benchmarks/scenario_throughput.py
    .venv/bin/python benchmarks/scenario_throughput.py --methods exact --json
"""

from __future__ import annotations

import os

# One BLAS thread unless the caller says otherwise (set before numpy is imported). On these
# 2-core machines a multi-threaded OpenBLAS makes matrix products of ~100 columns 20x slower
# under load (pink's tick at 100 joints: 0.7 ms with one thread, 16 ms with two).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import hyperik_pin as hk

REPOSITORY = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIOS = (REPOSITORY / "configs" / "torus13.yaml", REPOSITORY / "configs" / "prototype5.yaml")
DEFAULT_METHODS = ("exact", "successive", "hqp")


@dataclass(frozen=True)
class Row:
    """Throughput of one run.

    Attributes:
        scenario, method: What was run. steps: Ticks of the run.
        wall_time_s: Wall time of the whole run [s]. ticks_per_s: steps / wall_time_s.
        step_median_us: Median of the controller's own per-tick time [µs].
        ee_error_max_m: Largest tip error of the run [m] (a sanity check, not a timing).
    """

    scenario: str
    method: str
    steps: int
    wall_time_s: float
    ticks_per_s: float
    step_median_us: float
    ee_error_max_m: float


def measure(path: Path, method: str) -> Row:
    scenario = hk.load_scenario(path)
    result = hk.run_scenario(scenario, method)
    steps = int(result.t.size)
    return Row(scenario.name, method, steps, result.wall_time_s, steps / result.wall_time_s,
               float(np.median(result.solve_time) * 1e6), float(np.max(result.ee_error)))


def print_table(rows: Sequence[Row]) -> None:
    header = (f"{'scenario':>12} {'method':>10} {'steps':>6} {'wall [s]':>9} {'ticks/s':>8} "
              f"{'step med [µs]':>13} {'ee max [mm]':>11}")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r.scenario:>12} {r.method:>10} {r.steps:>6} {r.wall_time_s:>9.2f} {r.ticks_per_s:>8.0f} "
              f"{r.step_median_us:>13.0f} {r.ee_error_max_m * 1e3:>11.2f}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=Path, nargs="+", default=list(DEFAULT_SCENARIOS),
                        help="scenario YAML files (default: configs/torus13.yaml configs/prototype5.yaml)")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS),
                        help=f"solvers (default: {' '.join(DEFAULT_METHODS)}; "
                             f"any of {', '.join(hk.available_solvers())})")
    parser.add_argument("--json", action="store_true", help="print one JSON list of rows")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.methods) - set(hk.available_solvers()))
    if unknown:
        parser.error(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(hk.available_solvers())}")
    rows: list[Row] = []
    for path in args.scenarios:
        for method in args.methods:
            rows.append(measure(path, method))
            r = rows[-1]
            print(f"{r.scenario}/{r.method}: {r.steps} steps in {r.wall_time_s:.2f} s = {r.ticks_per_s:.0f} ticks/s",
                  file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=1))
    else:
        print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
