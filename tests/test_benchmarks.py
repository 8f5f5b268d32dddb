"""The benchmark scripts' own bookkeeping (their timings are read, never tested)."""

from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hyperik_pin as hk

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _benchmark(name: str):  # type: ignore[no-untyped-def]
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    return importlib.import_module(name)


def _step_latency():  # type: ignore[no-untyped-def]
    return _benchmark("step_latency")


def test_latency_slices_do_not_time_their_first_tick() -> None:
    """A timed slice runs one tick more than it times, the first (cold after the other
    runners' slices), whose tip error and clearance it still records; untimed runs record
    nothing; the tick count runs on through all."""
    step_latency = _step_latency()
    runner_class: Any = step_latency.Runner

    class Counting(runner_class):
        def tick(self) -> tuple[float, float, float]:
            return float(self.k), 0.1 * self.k, 1.0

    runner = Counting()
    runner.run(3, timed=False)
    assert runner.k == 3 and runner.samples == []
    runner.run(4)
    assert runner.k == 8
    assert runner.samples == [4.0, 5.0, 6.0, 7.0]
    assert runner.errors == pytest.approx([0.3, 0.4, 0.5, 0.6, 0.7])
    assert runner.clearances == [1.0] * 5
    step_latency.interleave([runner], ticks=5, warmup=2, rounds=2)
    assert runner.k == 8 + 2 + (1 + 3) + (1 + 2)  # the warm-up, then each slice's first
    assert runner.samples[4:] == [11.0, 12.0, 13.0, 15.0, 16.0]


def test_latency_near_counts_are_recorded_with_the_timed_ticks() -> None:
    """The near counts are taken after every timed tick (not after a slice's untimed
    first, nor in an untimed run), and their medians reach the timing; a runner without
    obstacles has none (nan)."""
    step_latency = _step_latency()
    runner_class: Any = step_latency.Runner

    class Counting(runner_class):
        def tick(self) -> tuple[float, float, float]:
            return 1e-6 * self.k, 0.0, 1.0

        def near_counts(self) -> tuple[int, int]:
            return self.k, 2 * self.k

    runner = Counting()
    runner.run(2, timed=False)
    runner.run(3)
    assert runner.near == [(4, 8), (5, 10), (6, 12)]
    runner.run(2)
    assert runner.near[3:] == [(8, 16), (9, 18)]
    timing = runner.timing()
    assert (timing.near_obstacles, timing.near_pairs) == (6.0, 12.0)

    class Plain(runner_class):
        def tick(self) -> tuple[float, float, float]:
            return 1e-6, 0.0, 1.0

    plain = Plain()
    plain.run(3)
    assert plain.near == []
    assert math.isnan(plain.timing().near_obstacles) and math.isnan(plain.timing().near_pairs)


def test_latency_growth_lines_compare_each_count_with_the_fewest() -> None:
    """The growth summary divides each larger obstacle count's median by the smallest
    count's, per joint count and method, whatever order the rows come in."""
    step_latency = _step_latency()

    def row(joints: int, obstacles: int, method: str, median: float, near: float):  # type: ignore[no-untyped-def]
        return step_latency.Row(joints, obstacles, method, median, 2 * median, 100.0,
                                median / 100.0, 150.0, near, 2 * near)

    rows = [row(50, 100, "exact", 150.0, 10), row(50, 20, "exact", 100.0, 2),
            row(50, 20, "hqp", 80.0, 2), row(13, 5, "exact", 40.0, 1),
            row(50, 60, "exact", 120.0, 6)]
    lines = step_latency.growth(rows)
    assert len(lines) == 2  # hqp and 13 joints have one count each
    assert lines[0].startswith("50 joints, exact: 20 -> 60 obstacles, tick 1.20x (100 -> 120 µs)")
    assert lines[1].startswith("50 joints, exact: 20 -> 100 obstacles, tick 1.50x (100 -> 150 µs)")
    assert lines[1].endswith("near obstacles 2 -> 10, near pairs 4 -> 20")


def _small_world(near: int, count: int, seed: int = 3):  # type: ignore[no-untyped-def]
    """A 6-joint benchmark snake, its kinematics at the nominal posture, its target and a world
    of ``count`` spheres, ``near`` of them within d_i at the start."""
    step_latency = _step_latency()
    bench = step_latency.make_robot(6)
    kin = hk.Kinematics(bench.robot)
    kin.update(bench.q_nominal)
    return step_latency, bench, kin, bench.target(), bench.world(count, seed, near)


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_latency_near_counts_match_the_clearances_of_the_tick_start(method: str) -> None:
    """``OurRunner.near_counts`` counts what its name says: on a 6-joint snake, after each
    of several ticks, the obstacles and the (obstacle, link) pairs within d_i of the body
    at the tick's start, checked against the benchmark's own numpy clearance
    (:func:`pair_clearance`) at that configuration; for both compiled paths
    of the controller (``exact``'s and ``hqp``'s)."""
    step_latency, bench, kin, target, obstacles = _small_world(4, 8, seed=1)
    runner = step_latency.OurRunner(bench, obstacles, method, target)
    centers = np.array([o.center for o in obstacles])
    radii = np.array([o.radius for o in obstacles])
    influence = np.array([o.influence_distance for o in obstacles])
    seen = set()
    for _ in range(25):
        q = runner.q.copy()
        runner.tick()
        runner.k += 1
        kin.update(q)
        starts, ends = kin.segment_start, kin.segment_end
        per_link = step_latency.pair_clearance(centers, radii, starts, ends)  # (O, L)
        expected = (int(np.count_nonzero(per_link.min(axis=1) < influence)),
                    int(np.count_nonzero(per_link < influence[:, None])))
        assert runner.near_counts() == expected
        seen.add(expected)
    assert any(pairs > obstacles_near > 0 for obstacles_near, pairs in seen)  # pairs != obstacles


def test_latency_worlds_with_fixed_near_count_are_nested() -> None:
    """With ``--near K`` more obstacles add only far spheres to the same world: the world of
    20 is the first 20 spheres of the world of 100, exactly K of them start within d_i of
    the body and the rest beyond it (the benchmark's own numpy clearance); with the default
    share every count draws a world of its own."""
    step_latency = _step_latency()
    bench = step_latency.make_robot(12)
    starts, ends = bench.segment_start, bench.segment_end

    def world(count: int, near: int | None) -> tuple[hk.Obstacle, ...]:
        return bench.world(count, step_latency.world_seed(0, 12, count, near), near)

    small, large = world(20, 2), world(100, 2)
    for a, b in zip(small, large[:20], strict=True):
        assert a.name == b.name and a.radius == b.radius
        np.testing.assert_array_equal(a.center, b.center)
    centers = np.array([o.center for o in large])
    radii = np.array([o.radius for o in large])
    clearance = step_latency.body_clearance(centers, radii, starts, ends)
    assert np.count_nonzero(clearance < step_latency.INFLUENCE_DISTANCE) == 2
    assert np.all(clearance[:2] >= step_latency.NEAR_CLEARANCE[0])
    assert np.all(clearance[2:] >= step_latency.FAR_CLEARANCE[0])
    default_small, default_large = world(20, None), world(100, None)
    assert not np.array_equal(default_small[0].center, default_large[0].center)


@pytest.mark.parametrize("near", [2, None])
@pytest.mark.parametrize("plane", [None, "3d"])
def test_latency_main_places_the_worlds_with_the_near_option(
        near: int | None, plane: str | None, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """``main`` hands ``--near`` to the placement and its seed: with ``--near 2`` the runners
    of 5 and 20 obstacles get nested worlds (the first 5 spheres of the larger one),
    without it worlds of their own; and ``--plane`` to the snakes (3d: the second joint
    yaws, about z; else every joint pitches about -y). The runners are stand-ins that
    record their world and robot (pink is not needed)."""
    step_latency = _step_latency()
    runner_class: Any = step_latency.Runner
    worlds: dict[int, tuple[hk.Obstacle, ...]] = {}
    second_joints: list[str] = []

    class Ours(runner_class):
        def __init__(self, bench: Any, obstacles: tuple[hk.Obstacle, ...], method: str,
                     target: Any, qp_backend: str | None = None) -> None:
            super().__init__()
            worlds[len(obstacles)] = obstacles
            second_joints.append(bench.robot.model.joints[2].shortname())

        def tick(self) -> tuple[float, float, float]:
            return 1e-6, 0.0, 1.0

    class Pink(runner_class):
        def __init__(self, bench: Any, target: Any, solver: str) -> None:
            super().__init__()

        def tick(self) -> tuple[float, float, float]:
            return 2e-6, 0.0, math.inf

    monkeypatch.setattr(step_latency, "OurRunner", Ours)
    monkeypatch.setattr(step_latency, "PinkRunner", Pink)
    argv = ["--joints", "12", "--obstacles", "5", "20", "--methods", "exact", "--ticks", "2",
            "--warmup", "0", "--rounds", "1"] + ([] if near is None else ["--near", str(near)])
    argv += [] if plane is None else ["--plane", plane]
    assert step_latency.main(argv) == 0
    assert second_joints == ["JointModelRZ" if plane == "3d" else "JointModelRevoluteUnaligned"] * 2
    assert "ours/pink" in capsys.readouterr().out
    small, large = worlds[5], worlds[20]
    nested = all(np.array_equal(a.center, b.center) and a.radius == b.radius
                 for a, b in zip(small, large[:5], strict=True))
    assert nested == (near is not None)


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_latency_far_cost_compares_like_with_like(method: str,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """``OurRunner.ever_near`` marks the obstacles within d_i of the body at the start of any
    tick (checked against the benchmark's numpy clearance along a run whose measured q is
    set twice, so that one more sphere comes within d_i for a while), and
    ``far_cost`` runs the world against itself without the others: the same q to the bit at
    the end, each run as many ticks as the first, the near-only world the near obstacles in
    their order."""
    step_latency, bench, kin, target, obstacles = _small_world(2, 10)
    assert len(obstacles) == 10
    runner = step_latency.OurRunner(bench, obstacles, method, target)
    centers = np.array([o.center for o in obstacles])
    radii = np.array([o.radius for o in obstacles])
    influence = np.array([o.influence_distance for o in obstacles])
    expected = np.zeros(len(obstacles), dtype=bool)
    for k in range(30):
        if k in (10, 20):  # the body curled 2 % more (one more sphere near), then back
            runner.q = bench.q_nominal * (1.02 if k == 10 else 1.0)
        kin.update(runner.q)
        now = step_latency.body_clearance(centers, radii, kin.segment_start,
                                          kin.segment_end) < influence
        expected |= now
        runner.tick()
        runner.k += 1
    np.testing.assert_array_equal(runner.ever_near, expected)
    assert np.count_nonzero(now) < np.count_nonzero(expected) < len(obstacles)
    built: list[tuple[hk.Obstacle, ...]] = []
    runners: list[Any] = []
    original = step_latency.OurRunner

    class Recording(original):  # type: ignore[misc, valid-type]
        def __init__(self, bench: Any, world: tuple[hk.Obstacle, ...], *args: Any) -> None:
            super().__init__(bench, world, *args)
            built.append(world)
            runners.append(self)

    monkeypatch.setattr(step_latency, "OurRunner", Recording)
    cost = step_latency.far_cost(bench, obstacles, method, target, runner.ever_near,
                                 ticks=20, warmup=3, rounds=2)
    assert cost is not None and cost.same_q
    assert cost.far == len(obstacles) - np.count_nonzero(expected)
    assert built[0] == obstacles
    assert [o.name for o in built[1]] == [o.name for o, e in zip(obstacles, expected, strict=True) if e]
    assert runners[0].k == runners[1].k == 3 + 20 + 2  # warm-up, ticks, each slice's first
    np.testing.assert_array_equal(runners[0].q, runners[1].q)
    line = step_latency.far_cost_line(cost)
    assert f"without the {cost.far} that never came within d_i" in line
    assert "the same q to the bit" in line
    assert step_latency.far_cost(bench, obstacles, method, target,
                                 np.ones(len(obstacles), dtype=bool), 2, 0, 1) is None


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_a_snake_controller_makes_no_pinocchio_data(method: str, plane: str) -> None:
    """``controller_making.py``'s counts: a controller of a snake, planar or spatial, with
    its world and (``hqp``) its hand-over preload, and its first ticks create no Pinocchio
    ``Data`` (each holds nv³ tensors: 4 GB at 500 joints); three at the making before
    276ffb0, one before the data was made when read."""
    row = _benchmark("controller_making").measure(6, 5, method, repeat=1, ticks=5, plane=plane)
    assert row["data_made"] == 0 and row["tick_data_made"] == 0


def test_first_ticks_run_changes_its_near_pairs() -> None:
    """``first_ticks.py``'s world does what it is for: its near pairs go between one and
    two."""
    row = _benchmark("first_ticks").run_method("exact", 120)
    assert row["near_pairs_min"] <= 1 and row["near_pairs_max"] >= 2
    assert row["pair_changes"] >= 1
