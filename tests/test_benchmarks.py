"""The benchmark scripts' own bookkeeping (their timings are read, never tested)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _step_latency():  # type: ignore[no-untyped-def]
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    return importlib.import_module("step_latency")


def test_latency_slices_do_not_time_their_first_tick() -> None:
    """A timed slice runs one tick more than it times, the first (cold after the other
    runners' slices), whose tip error and clearance it still records; untimed runs record
    nothing; the tick count runs on through all."""
    step_latency = _step_latency()

    class Counting(step_latency.Runner):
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
