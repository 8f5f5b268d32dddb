"""Short closed-loop runs of the shipped scenarios asserting the guarantees (SPEC §4, §7)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin import RunResult, Scenario

REPO = Path(__file__).resolve().parents[1]
CONFIGS = {"torus13": REPO / "configs" / "torus13.yaml",
           "prototype5": REPO / "configs" / "prototype5.yaml"}
STEPS = 300


@cache
def _scenario(name: str) -> Scenario:
    return hk.load_scenario(CONFIGS[name])


@cache
def _run(name: str, method: str) -> RunResult:
    with np.errstate(all="raise", under="ignore"):
        return hk.run_scenario(_scenario(name), method, max_steps=STEPS)


RUNS = [(name, method) for name in CONFIGS for method in ("exact", "successive")]


@pytest.mark.parametrize(("name", "method"), RUNS)
def test_short_run_keeps_the_guarantees(name: str, method: str) -> None:
    scenario = _scenario(name)
    run = _run(name, method)
    n, n_obs = scenario.robot.nv, len(scenario.obstacles)
    assert run.q.shape == (STEPS, n) and run.qdot.shape == (STEPS, n)
    assert run.clearance.shape == (STEPS, n_obs)
    # q and qdot finite
    assert np.all(np.isfinite(run.q)) and np.all(np.isfinite(run.qdot))
    assert np.all(np.isfinite(run.q_final))
    # joint limits: q inside at every step, the violation is exactly 0
    q_all = np.vstack([run.q, run.q_final[None]])
    assert np.all(q_all >= scenario.robot.lower)
    assert np.all(q_all <= scenario.robot.upper)
    assert run.summary()["joint_limit_violation_max_rad"] == 0.0
    # velocity bound
    assert np.all(np.abs(run.qdot) <= scenario.settings.max_joint_velocity)
    # clearance >= 0 to every obstacle at every step
    assert np.all(run.clearance >= 0.0), run.summary()["clearance_min_m"]
    assert not np.any(run.clearance_infeasible)
    # the integration is the Euler step the run reports
    np.testing.assert_allclose(run.q[1:], np.clip(run.q[:-1] + run.qdot[:-1] * scenario.dt,
                                                  scenario.robot.lower, scenario.robot.upper),
                               atol=1e-15)


@pytest.mark.parametrize(("name", "method"), RUNS)
def test_short_run_tracks_the_start_of_the_trajectory(name: str, method: str) -> None:
    run = _run(name, method)
    assert run.ee_error[0] == pytest.approx(0.0, abs=1e-9)  # the trajectory starts at the tip
    assert np.all(np.isfinite(run.ee_error))
    # exact: < 0.05 m. successive (3.19) does not compensate the obstacle level, so on the
    # torus the tip lags while the drum row is active (0.089 m at step ~250 today).
    limit = 0.05 if method == "exact" else 0.15
    assert np.max(run.ee_error) < limit
    np.testing.assert_allclose(run.ee_target[0], run.ee_position[0], atol=1e-9)


def test_torus_exact_error_is_small_at_the_start() -> None:
    run = _run("torus13", "exact")
    assert np.max(run.ee_error) < 0.05
    # the closed loop keeps the error bounded: no growth over the last third
    assert np.max(run.ee_error[-100:]) < 0.05


def test_runs_are_deterministic() -> None:
    scenario = _scenario("torus13")
    first = hk.run_scenario(scenario, "exact", max_steps=150)
    second = hk.run_scenario(scenario, "exact", max_steps=150)
    np.testing.assert_array_equal(first.q, second.q)
    np.testing.assert_array_equal(first.qdot, second.qdot)
    np.testing.assert_array_equal(first.q_final, second.q_final)
    np.testing.assert_array_equal(first.clearance, second.clearance)


def test_summary_names_every_obstacle() -> None:
    run = _run("torus13", "exact")
    summary = run.summary()
    assert set(summary["clearance_min_m"]) == {o.name for o in _scenario("torus13").obstacles}
    assert summary["steps"] == STEPS
    for name, value in summary["clearance_min_m"].items():
        assert value == pytest.approx(float(np.min(run.clearance[:, run.obstacle_names.index(name)])))


def test_prototype_exact_is_not_held_at_the_influence_distance() -> None:
    """With ``activation_projector: weighted`` (the shipped config) exact gets the arm
    past the obstacle: back on the path by t = 25 s, clear of the obstacle and inside the
    limits; with the full projector link 2 is held at d_i and the tip is lost."""
    scenario = _scenario("prototype5")
    assert scenario.settings.activation_projector == "weighted"
    run = hk.run_scenario(scenario, "exact", max_steps=2500)
    assert run.ee_error[-1] < 0.01
    assert np.min(run.clearance) >= 0.0
    assert np.all(run.q <= run.joint_upper) and np.all(run.q >= run.joint_lower)
    held = hk.run_scenario(scenario, "exact", max_steps=2500, activation_projector="full")
    assert held.ee_error[-1] > 0.5
    assert np.min(held.clearance[:, 0]) >= 0.1 - 1e-3  # link 2 never gets inside d_i
