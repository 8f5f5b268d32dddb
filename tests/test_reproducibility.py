"""Reproducibility across processes: the same closed loop gives the same bits.

Two fresh interpreters run the same closed loops (:func:`hyperik_pin.testing.run_checked`
on :func:`hyperik_pin.testing.random_world`'s worlds), each after leaving different garbage
in the freed heap (NaN in one, 1e300 in the other) and shifting later allocations by a
different amount, with different string hash seeds. A kernel that read memory it never
wrote (an ``np.empty`` entry left unset) or depended on an array's address would give
different bits in the two.

- ``exact``, ``successive`` and ``hqp`` with the daqp backend: identical to the bit.
- ``hqp`` with proxsuite (the default backend): close, not equal. Proxsuite's results
  change in their last bits from one process to another on the same problem, and a last
  bit can change its iterations, within its own tolerance (1e-10 a solve), which the loop
  then carries. Measured: on a 40-tick loop of the review's, q 4e-17 apart after the first
  handed-over tick and 6e-14 three ticks later; in the three planar worlds below, ten
  processes spread by 7e-12, 9e-10 and 0 in q (the third by 6e-17 in q̇ only). The same
  loops with daqp were identical in every run. The test allows proxsuite 1e-6: far above
  what was measured, so that it does not fail on proxsuite's spread, and far below a
  wrong solve.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from hyperik_pin.testing import CheckedRun

#: The worlds (``WorldParameters`` seed, joints, plane, obstacles, target) and the (method,
#: backend) of each loop. In the planar ones ``hqp`` hands ticks to the Python cascade and
#: its QP backend (daqp and proxsuite part there, by 2e-14 to 2e-10 in q); in the 3-D one the
#: levels conflict over a target inside an obstacle.
WORLDS = ((22, 12, "xz", 8, "unreachable"), (25, 12, "xz", 8, "unreachable"),
          (28, 9, "xz", 6, "reachable"), (12, 7, "3d", 5, "inside_obstacle"))
METHODS = (("exact", None), ("successive", None), ("hqp", "daqp"), ("hqp", "proxsuite"))
STEPS = 40

CHILD = r"""
import dataclasses, sys
import numpy as np
garbage, shift, cache, out = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
for size in (3, 13, 40, 169, 600, 2500, 10000, 40000):  # freed blocks left dirty
    for _ in range(8):
        block = np.full(size, garbage)
        del block
keep = np.empty(shift)  # later allocations land elsewhere
sys.path.insert(0, sys.argv[5])
from test_reproducibility import METHODS, STEPS, WORLDS
from hyperik_pin.testing import WorldParameters, random_world, run_checked
for seed, joints, plane, count, target in WORLDS:
    world = random_world(WorldParameters(seed, joints, plane, count, target), cache)
    for method, backend in METHODS:
        settings = world.settings if backend is None else dataclasses.replace(
            world.settings, qp_backend=backend)
        run = run_checked(dataclasses.replace(world, settings=settings), method, STEPS)
        np.savez(f"{out}/{seed}-{method}-{backend}.npz", q=run.q, qdot=run.qdot,
                 clearance=run.clearance, declared=run.declared, level_status=run.level_status)
"""


def _run(garbage: float, shift: int, hash_seed: str, cache: Path, out: Path
         ) -> dict[str, CheckedRun]:
    """The loops of one fresh interpreter, by ``seed-method-backend``."""
    out.mkdir()
    done = subprocess.run(
        [sys.executable, "-c", CHILD, repr(garbage), str(shift), str(cache), str(out),
         str(Path(__file__).parent)],
        capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED=hash_seed),
        timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = {}
    for path in sorted(out.glob("*.npz")):
        with np.load(path) as saved:
            runs[path.stem] = CheckedRun(path.stem, saved["q"], saved["qdot"],
                                         saved["clearance"], saved["declared"],
                                         level_status=saved["level_status"])
    return runs


def test_closed_loops_are_the_same_in_two_processes(tmp_path: Path) -> None:
    first = _run(float("nan"), 1, "1", tmp_path, tmp_path / "first")
    second = _run(1e300, 4099, "2", tmp_path, tmp_path / "second")
    assert first.keys() == second.keys() and len(first) == len(WORLDS) * len(METHODS)
    for name, run in first.items():
        assert run.q.shape == (STEPS + 1, run.q.shape[1]) and np.isfinite(run.q).all(), name
        if name.endswith("proxsuite"):  # the states only: a status may sit on a threshold
            for field in ("q", "qdot", "clearance"):
                np.testing.assert_allclose(getattr(run, field), getattr(second[name], field),
                                           rtol=0.0, atol=1e-6, err_msg=f"{name} {field}")
        else:
            assert run.same_as(second[name]), (
                f"{name}: the two processes differ, q by up to "
                f"{np.max(np.abs(run.q - second[name].q)):.3g}")
    # the QP backend was called: daqp and proxsuite part somewhere
    assert any(not first[f"{w[0]}-hqp-daqp"].same_as(first[f"{w[0]}-hqp-proxsuite"])
               for w in WORLDS)
