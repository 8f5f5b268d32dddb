"""``hqp`` and ``exact`` agree where they must: no conflict, no active inequality."""

from __future__ import annotations

import numpy as np
import pytest

from hyperik_pin import Level, StackProblem, get_solver


@pytest.mark.parametrize("seed", range(12))
def test_hqp_equals_exact_without_active_inequalities(seed: int) -> None:
    rng = np.random.default_rng(90_000 + seed)
    n = int(rng.integers(5, 41))
    sizes = rng.integers(1, max(2, n // 4), 3)
    levels = tuple(Level.from_equalities(f"level{k}", rng.normal(size=(m, n)), rng.normal(size=m))
                   for k, m in enumerate(sizes, start=1))
    # bounds far away: nothing binds, so both solve the same lexicographic least-norm problem
    problem = StackProblem(np.full(n, -1e3), np.full(n, 1e3), levels)
    exact = get_solver("exact").solve(problem).qdot
    hqp = get_solver("hqp").solve(problem).qdot
    np.testing.assert_allclose(hqp, exact, rtol=1e-6, atol=1e-6 * np.linalg.norm(exact))
