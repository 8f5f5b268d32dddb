"""Shared fixtures: floating-point errors as failures, random snakes and configurations."""

from __future__ import annotations

import os

# One BLAS thread: small LAPACK calls are several times slower threaded on 2 shared cores,
# and threaded reductions can change the last bits between identical runs.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hyperik_pin import RobotModel  # noqa: E402
from hyperik_pin.urdf import SnakeSpec, snake_urdf_path  # noqa: E402

#: make_random_snake(rng, plane, joints=None) -> RobotModel
RandomSnake = Callable[..., RobotModel]
#: random_q(rng, robot, margin=0.0) -> q, shape (nv,)
RandomQ = Callable[..., np.ndarray]


@pytest.fixture(autouse=True)
def _floating_point_errors_raise() -> Iterator[None]:
    """numpy overflow, invalid operations and division by zero fail the test."""
    with np.errstate(all="raise", under="ignore"):
        yield


@pytest.fixture(scope="session")
def snake_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One URDF cache folder for the whole session (renders each spec once)."""
    return tmp_path_factory.mktemp("urdf_cache")


@pytest.fixture(autouse=True, scope="session")
def _urdf_cache_of_the_session(snake_cache: Path) -> Iterator[None]:
    """``HYPERIK_CACHE`` is the session's folder, so code that renders into the default cache
    (the benchmarks' robots, a scenario's snake, the CLI in a subprocess) never writes into
    the user's ``~/.cache``."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HYPERIK_CACHE", str(snake_cache))
        yield


def _random_spec(rng: np.random.Generator, plane: str, joints: int | None) -> SnakeSpec:
    n = int(rng.integers(3, 21)) if joints is None else joints
    lengths = tuple(float(x) for x in rng.uniform(0.1, 0.6, n))
    limits = tuple(None if rng.random() < 0.3 else float(rng.uniform(0.5, 2.5))
                   for _ in range(n))
    return SnakeSpec(joints=n, plane=plane, link_lengths=lengths,  # type: ignore[arg-type]
                     link_radius=float(rng.uniform(0.005, 0.03)), limits=limits)


@pytest.fixture(scope="session")
def make_random_snake(snake_cache: Path) -> RandomSnake:
    """A snake with random joint count (3..20), link lengths, radius and limits."""

    def build(rng: np.random.Generator, plane: str = "xz", joints: int | None = None) -> RobotModel:
        spec = _random_spec(rng, plane, joints)
        return RobotModel.from_urdf(snake_urdf_path(spec, cache_dir=snake_cache))

    return build


@pytest.fixture(scope="session")
def make_snake(snake_cache: Path) -> Callable[[SnakeSpec], RobotModel]:
    """``make_snake(spec)`` -> RobotModel, rendered into the session cache."""

    def build(spec: SnakeSpec) -> RobotModel:
        return RobotModel.from_urdf(snake_urdf_path(spec, cache_dir=snake_cache))

    return build


@pytest.fixture(scope="session")
def random_q() -> RandomQ:
    """A configuration strictly inside the limits (unlimited joints drawn in [-pi, pi])."""

    def draw(rng: np.random.Generator, robot: RobotModel, margin: float = 0.0) -> np.ndarray:
        lo = np.where(np.isfinite(robot.lower), robot.lower + margin, -np.pi)
        hi = np.where(np.isfinite(robot.upper), robot.upper - margin, np.pi)
        return rng.uniform(lo, hi)

    return draw
