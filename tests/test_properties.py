"""Property tests of the guarantees over random robots and worlds (hypothesis; issue 6).

Worlds come from :mod:`hyperik_pin.testing` (the generator the fuzz campaign uses too):
planar and 3D snakes of 3-40 joints with random link lengths and limits (some joints
unlimited), 0-30 obstacles of every kind (repulsive and attractive spheres, half-spaces,
capsules, boxes, shells with an entrance zone, zoned spheres, spheres on excluded links),
a start inside the limits and clear of every obstacle, and a constant target that is
reachable, unreachable, behind the base, inside an obstacle, at the tip or at the base.

After every step of a short run, for every solver of ``available_solvers()``:

* each limited joint is inside its limits, exactly; q and q̇ are finite;
  ``|q̇| <= max_joint_velocity + 1e-9``;
* the solvers that enforce obstacles (``exact``, ``successive``, ``hqp``) keep every
  clearance ``>= -1e-9`` unless the tick that computed the step declared the obstacle
  level infeasible; the baselines (``pinv``, ``dls``, ``transpose``) ignore obstacles by
  design, and must declare every penetration they cause;
* identical inputs give bit-identical runs.

Profiles: ``ci`` (the default: derandomized, a minute or two on two cores) and ``long``
(``HYPOTHESIS_PROFILE=long``: many more examples, random, with shrinking). The profile is
applied to this module's tests only (``settings(parent=...)``), not loaded globally, so
that the other modules keep their own settings.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

import hyperik_pin as hk
from hyperik_pin.testing import (
    TARGET_KINDS,
    CheckedRun,
    RandomWorld,
    WorldParameters,
    random_world,
    run_checked,
)
from hyperik_pin.urdf import SnakeSpec, snake_urdf_path

settings.register_profile(
    "ci", max_examples=8, deadline=None, derandomize=True, database=None, print_blob=True,
    phases=(Phase.explicit, Phase.generate),  # seeds do not shrink usefully: report, not shrink
    suppress_health_check=(HealthCheck.too_slow,))
settings.register_profile(
    "long", max_examples=200, deadline=None, print_blob=True,
    suppress_health_check=(HealthCheck.too_slow,))
PROFILE_NAME = os.environ.get("HYPOTHESIS_PROFILE", "ci")
PROFILE = settings.get_profile(PROFILE_NAME)
#: Steps per run: 30 in CI, 40 in the long profile.
STEPS = 40 if PROFILE_NAME == "long" else 30

SOLVERS = hk.available_solvers()
GUARDED = ("exact", "hqp", "successive")
BASELINES = tuple(m for m in SOLVERS if m not in GUARDED)

worlds = st.builds(
    WorldParameters,
    seed=st.integers(0, 2**32 - 1),
    joints=st.integers(3, 40),
    plane=st.sampled_from(("xz", "3d")),
    obstacles=st.integers(0, 30),
    target=st.sampled_from(TARGET_KINDS),
)


def _profile(fraction: float = 1.0) -> settings:
    return settings(PROFILE, max_examples=max(1, round(PROFILE.max_examples * fraction)))


def _describe(world: RandomWorld, run: CheckedRun) -> str:
    lines = [f"{run.method}: {world.describe()}"]
    lines += [f"  tick {v.step}: {v.rule}: {v.detail}" for v in run.violations]
    return "\n".join(lines)


def _world(params: WorldParameters, cache: Path) -> RandomWorld:
    world = random_world(params, cache)
    lim = world.robot.limited
    assert np.all(world.q0[lim] >= world.robot.lower[lim])
    assert np.all(world.q0[lim] <= world.robot.upper[lim])
    world.controller("exact").check_start(world.q0)  # the start is clear: refused otherwise
    return world


# ---------------------------------------------------------------- the generator itself
@given(params=worlds)
@_profile(0.5)
def test_random_worlds_are_valid_and_reproducible(params: WorldParameters,
                                                  snake_cache: Path) -> None:
    world = _world(params, snake_cache)
    assert world.robot.nv == params.joints
    assert len(world.obstacles) <= params.obstacles
    again = random_world(params, snake_cache)
    np.testing.assert_array_equal(again.q0, world.q0)
    np.testing.assert_array_equal(again.target_position, world.target_position)
    assert [o.name for o in again.obstacles] == [o.name for o in world.obstacles]
    for a, b in zip(again.obstacles, world.obstacles, strict=True):
        np.testing.assert_array_equal(a.center, b.center)


def test_generator_covers_every_obstacle_recipe_and_target(snake_cache: Path) -> None:
    """Across a few worlds every recipe occurs and survives the start-clearance filter."""
    from hyperik_pin.testing import RANDOM_OBSTACLE_KINDS

    recipes: set[str] = set()
    for seed, target in enumerate(TARGET_KINDS):
        params = WorldParameters(seed, 8 + seed, "xz" if seed % 2 else "3d", 30, target)
        recipes.update(random_world(params, snake_cache).obstacle_recipes)
    assert recipes == set(RANDOM_OBSTACLE_KINDS)


# --------------------------------------------------------- limits, velocity, finiteness
@pytest.mark.parametrize("method", SOLVERS)
@given(params=worlds)
@_profile()
def test_limits_velocity_and_finiteness(method: str, params: WorldParameters,
                                        snake_cache: Path) -> None:
    world = _world(params, snake_cache)
    run = run_checked(world, method, STEPS)
    detail = _describe(world, run)
    assert run.limit_violations == 0, detail
    assert run.velocity_violations == 0, detail
    assert run.nonfinite == 0, detail
    lim = world.robot.limited
    assert np.all(run.q[:, lim] >= world.robot.lower[lim]), detail
    assert np.all(run.q[:, lim] <= world.robot.upper[lim]), detail


# ---------------------------------------------------------------------------- clearance
@pytest.mark.parametrize("method", GUARDED)
# Failures before the step check (campaign seed 0, scenarios 71 and 8; a CI find): exact and
# hqp penetrated a shell / zoned sphere at tick 2-3, successive a sphere at tick 1, hqp an
# attractive sphere: the obstacle rows are first order and only cover pairs within d_i.
@example(params=WorldParameters(seed=376378322, joints=31, plane="3d", obstacles=18,
                                target="unreachable"))
@example(params=WorldParameters(seed=1359923601, joints=31, plane="3d", obstacles=3,
                                target="reachable"))
@example(params=WorldParameters(seed=4685, joints=35, plane="3d", obstacles=9,
                                target="unreachable"))
@given(params=worlds)
@_profile()
def test_clearance_is_kept_unless_declared(method: str, params: WorldParameters,
                                           snake_cache: Path) -> None:
    """No undeclared penetration at all from a clear start (the step check scales a step
    that would land too close; ``ControllerSettings.step_check``)."""
    world = _world(params, snake_cache)
    run = run_checked(world, method, STEPS)
    assert run.penetrations_feasible == 0, _describe(world, run)


@pytest.mark.parametrize("method", GUARDED)
@given(params=worlds)
@_profile()
def test_clearance_is_kept_at_moderate_speed(method: str, params: WorldParameters,
                                             snake_cache: Path) -> None:
    """With no point moving more than d_m / 4 in one tick, no penetration goes undeclared.

    A point beyond joint k moves at most ``vmax dt sum_k r_k`` per tick, ``r_k`` the length
    of the chain after joint k; ``max_joint_velocity`` is lowered to make that d_m / 4, so
    that the first-order obstacle rows are exact enough on their own: with the step check
    off, no penetration goes undeclared.
    """
    world = _world(params, snake_cache)
    lengths = np.array(world.spec.link_lengths)
    lever = float(np.sum(np.cumsum(lengths[::-1])))  # sum over joints of the chain after it
    dm = min((o.critical_distance for o in world.obstacles), default=0.05)
    vmax = min(world.settings.max_joint_velocity, 0.25 * dm / (world.settings.dt * lever))
    world = dataclasses.replace(world, settings=dataclasses.replace(
        world.settings, max_joint_velocity=vmax, step_check=False))
    run = run_checked(world, method, STEPS)
    assert run.velocity_violations == 0
    assert run.penetrations_feasible == 0, _describe(world, run)


@pytest.fixture(scope="module")
def long_snake(snake_cache: Path) -> hk.RobotModel:
    spec = SnakeSpec(joints=10, link_lengths=(0.5,) * 10, limits=(None,) * 10, name="fast10")
    return hk.RobotModel.from_urdf(snake_urdf_path(spec, cache_dir=snake_cache))


@pytest.mark.parametrize("method", GUARDED)
def test_fast_approach_from_beyond_the_influence_distance(long_snake: hk.RobotModel,
                                                          method: str) -> None:
    """The tip of a stretched 5 m snake would move 0.3 m in one tick (dt 0.02 s, 2 rad/s)
    into a sphere 0.15 m away (beyond d_i = 0.1 m, so with no obstacle row): the step
    check scales the step, and says so; without it the sphere is entered undeclared."""
    kin = hk.Kinematics(long_snake)
    kin.update(np.zeros(10))
    tip = kin.tip_position.copy()
    gap = 0.15  # > d_i = 0.1
    sphere = hk.Obstacle("ahead", "repulsive_sphere",
                         tip + np.array([0.0, 0.0, 0.3 + long_snake.segments.radius[-1] + gap]),
                         0.05, 0.1, radius=0.3)
    target = tip + np.array([0.0, 0.0, 1.5])  # straight through the sphere

    def run(step_check: bool) -> tuple[np.ndarray, list[float]]:
        settings_ = hk.ControllerSettings(dt=0.02, step_check=step_check)
        controller = hk.Controller(long_snake, (sphere,), lambda t: (target, np.zeros(3)),
                                   method, settings_)
        assert controller.check_start(np.zeros(10)).clearance[0] == pytest.approx(gap)
        q, clearance, scales = np.zeros(10), [], []
        for k in range(10):
            qdot, report = controller.step(q, k * settings_.dt)
            clearance.append(report.clearance[0])
            scales.append(report.step_scale)
            q = controller.integrate(q, qdot)
        return np.array(clearance), scales

    clearance, scales = run(step_check=True)
    assert scales[0] < 1.0  # the first step would have entered the sphere
    # Never below d_m / 2, declared or not (at tick 1 the stretched chain cannot move its
    # tip back along its axis at first order, and the obstacle level says so).
    assert np.all(clearance >= 0.5 * sphere.critical_distance - 1e-9), clearance
    unchecked, _ = run(step_check=False)
    assert np.min(unchecked) < 0.0  # what the check prevents: first-order rows miss it


# ------------------------------------------------------------------------------ baselines
@pytest.mark.parametrize("method", BASELINES)
@example(params=WorldParameters(seed=14, joints=10, plane="xz", obstacles=18, target="at_base"))
@given(params=worlds)
@_profile(0.5)
def test_baselines_declare_every_penetration(method: str, params: WorldParameters,
                                             snake_cache: Path) -> None:
    """They ignore obstacles by design, so every penetration they cause must be declared."""
    world = _world(params, snake_cache)
    run = run_checked(world, method, STEPS)
    assert run.penetrations_feasible == 0, _describe(world, run)


#: A repulsive obstacle with an entrance zone has a discontinuous clearance: the parts of a
#: link inside the zone are not counted (a link wholly inside has clearance inf), so a link
#: that sits in the zone and inside the obstacle, and slides out of the zone, jumps from inf
#: to a penetration. No obstacle row sees it coming; the step check does. World: one zoned
#: sphere (r = 0.30 m, zone r = 0.36 m centred on its surface) and a 16-joint 3D snake whose
#: last link is in the zone; without the check every solver leaves the zone into the sphere
#: at tick 9-10 (clearance inf -> -0.08 .. -0.12 m), undeclared.
ZONE_WORLD = WorldParameters(seed=211, joints=16, plane="3d", obstacles=1, target="at_base")


@pytest.mark.parametrize("method", SOLVERS)
def test_leaving_an_entrance_zone_inside_the_obstacle_is_seen(method: str,
                                                               snake_cache: Path) -> None:
    world = random_world(ZONE_WORLD, snake_cache)
    assert world.obstacle_recipes == ("zoned_sphere",)
    run = run_checked(world, method, 12)
    assert run.penetrations_feasible == 0, _describe(world, run)
    if method in GUARDED:
        assert run.penetrations_declared == 0, _describe(world, run)
    unchecked = dataclasses.replace(world, settings=dataclasses.replace(world.settings,
                                                                        step_check=False))
    assert run_checked(unchecked, method, 12).penetrations_feasible > 0


# --------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("method", SOLVERS)
@example(params=WorldParameters(seed=3002713, joints=30, plane="xz", obstacles=9,
                                target="inside_obstacle"))
@given(params=worlds)
@_profile(0.25)
def test_identical_inputs_give_identical_runs(method: str, params: WorldParameters,
                                             snake_cache: Path) -> None:
    """Bit-identical runs, except ``hqp`` to 1e-9: proxsuite's dense solver is not
    bit-reproducible (the same inputs to a workspace with the same history give solutions
    that differ by ~1e-13 from one process to another, seen on seed 3002713)."""
    first = run_checked(_world(params, snake_cache), method, STEPS)
    second = run_checked(random_world(params, snake_cache), method, STEPS)
    assert first.same_as(second, atol=1e-9 if method == "hqp" else 0.0), f"{method}: {params}"


# ------------------------------------------------------------------------- step check
@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_the_kept_landing_is_what_a_fresh_tick_computes(method: str, snake_cache: Path) -> None:
    """The step check leaves the kinematics and distances where the step lands, and the
    next tick at that q reuses them: the same as recomputing them (bit-identical
    distances; q̇ bit-identical for exact, to 1e-9 for hqp, whose proxsuite solve is not
    bit-reproducible, see test_identical_inputs_give_identical_runs)."""
    world = random_world(WorldParameters(seed=5, joints=12, plane="3d", obstacles=12,
                                         target="inside_obstacle"), snake_cache)
    reused, fresh = world.controller(method), world.controller(method)
    q = world.q0.copy()
    hits = 0
    for k in range(25):
        hits += reused._landed is not None and np.array_equal(q, reused._landed[0])
        fresh._landed = None
        qdot, report = reused.step(q, k * world.settings.dt)
        qdot_fresh, report_fresh = fresh.step(q, k * world.settings.dt)
        np.testing.assert_allclose(qdot, qdot_fresh, rtol=0,
                                   atol=1e-9 if method == "hqp" else 0.0)
        np.testing.assert_array_equal(report.clearance, report_fresh.clearance)
        q = reused.integrate(q, qdot)
    assert hits >= 20
