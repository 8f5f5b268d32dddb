"""The compiled kernels' disk cache goes stale with any kernel file, not only its own.

numba keys a function's cache on its own source file alone, and a cached function carries
the machine code of the functions it calls, so ``hqp``'s compiled cascade
(``_cascade.py``) kept the code of ``_kernels.py``'s functions as they were when it was
compiled after ``_kernels.py`` changed. Seen in a checkout: 53 of the review's 96 ``hqp``
closed loops differed between the cached cascade and a fresh compile of the same source.
Here a copy of the package compiles a cascade function that calls into ``_kernels.py``,
loads it from the cache in a second process, and must compile it again in a third after
``_kernels.py`` changed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import hyperik_pin

CHILD = r"""
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
import hyperik_pin._cascade as cascade
assert cascade.__file__.startswith(sys.argv[1]), cascade.__file__
basis = np.zeros((3, 4))
assert cascade._eliminate(np.eye(4)[:2].copy(), basis, 0, 1e-10) == 2
stats = cascade._eliminate.stats
print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


def _hits_and_misses(root: Path) -> tuple[int, int]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    done = subprocess.run([sys.executable, "-c", CHILD, str(root)], capture_output=True,
                          text=True, env=env, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    hits, misses = done.stdout.split()
    return int(hits), int(misses)


def test_a_kernel_file_change_recompiles_the_kernels_of_the_other(tmp_path: Path) -> None:
    package = Path(hyperik_pin.__file__).parent
    shutil.copytree(package, tmp_path / "hyperik_pin",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(package.parent / "xacro", tmp_path / "xacro")
    shutil.copytree(package.parent / "models", tmp_path / "models")
    assert _hits_and_misses(tmp_path) == (0, 1)  # compiled
    assert _hits_and_misses(tmp_path) == (1, 0)  # loaded
    kernels = tmp_path / "hyperik_pin" / "_kernels.py"
    with kernels.open("a") as file:
        file.write("\n# changed\n")
    assert _hits_and_misses(tmp_path) == (0, 1)  # compiled again, not the stale code
