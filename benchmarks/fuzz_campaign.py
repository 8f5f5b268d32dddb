"""Fuzz campaign: the guarantees over many random robots, worlds and targets (issue 6).

::

    python benchmarks/fuzz_campaign.py --scenarios N --steps M [--solvers exact,hqp,...]
                                       [--seed S] [--workers 2] [--timeout 300] [--json]

Runs N random scenarios (the generator of the property tests, :mod:`hyperik_pin.testing`:
planar and 3D snakes of 3-40 joints, 0-30 obstacles of every kind, random starts and
targets, random controller settings) for M steps with each solver, checks the rules of
:func:`hyperik_pin.testing.run_checked` after every step, and prints per solver: runs,
steps, limit violations, velocity-bound violations, non-finite values, penetrations (ticks
x obstacles) split into feasible (undeclared: a broken guarantee) and declared infeasible,
and exceptions by type. A run that exceeds ``--timeout`` seconds is stopped and counted as
exception ``Timeout``; a worker that dies (a crash in native code) as ``WorkerCrash``.
``--json`` prints the same as one JSON object. The library's WARNING log records (an
``hqp`` level whose QP failed, a non-finite command held at zero) are counted per solver
rather than printed. The exit status is 1 when any guarantee was
broken or any exception raised, else 0.

Scenario ``i`` of seed ``S`` is ``scenario_parameters(S, i)``; a failure is reproduced with
``run_checked(random_world(params, cache), solver, M)`` (the parameters are printed).
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass, field
from typing import Any

DEFAULT_SOLVERS = ("exact", "successive", "hqp")
COUNTS = ("limit_violations", "velocity_violations", "nonfinite", "penetrations_feasible",
          "penetrations_unguarded", "penetrations_declared")


def scenario_parameters(seed: int, index: int) -> Any:
    """The WorldParameters of scenario ``index`` of campaign ``seed`` (same law as the tests)."""
    import numpy as np

    from hyperik_pin.testing import TARGET_KINDS, WorldParameters

    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    return WorldParameters(
        seed=int(rng.integers(0, 2**32)),
        joints=int(rng.integers(3, 41)),
        plane="xz" if rng.random() < 0.5 else "3d",
        obstacles=int(rng.integers(0, 31)),
        target=str(TARGET_KINDS[int(rng.integers(len(TARGET_KINDS)))]),
    )


@dataclass
class RunOutcome:
    """What one (scenario, solver) run gave, as sent back by a worker."""

    index: int
    solver: str
    steps: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    exception: str | None = None
    detail: str = ""
    seconds: float = 0.0
    warnings: int = 0
    events: dict[str, int] = field(default_factory=dict)


# ---------------------------------------------------------------------------- worker
def _worker(wid: int, tasks: Any, results: Any, seed: int, steps: int, cache: str) -> None:
    """Run (index, solvers) tasks until a ``None`` arrives; one message per solver run."""
    import numpy as np

    from hyperik_pin.testing import random_world, run_checked

    np.seterr(all="raise", under="ignore")  # as in the tests: FP errors are exceptions
    import logging
    import warnings

    warnings.simplefilter("error")

    class _Count(logging.Handler):
        """Counts the library's WARNING records (e.g. an hqp level whose QP failed)."""

        count = 0

        def emit(self, record: logging.LogRecord) -> None:
            _Count.count += 1

    library = logging.getLogger("hyperik_pin")
    library.addHandler(_Count(logging.WARNING))
    library.propagate = False  # counted, not printed
    while True:
        task = tasks.get()
        if task is None:
            return
        index, solvers = task
        params = scenario_parameters(seed, index)
        world = None
        for solver in solvers:
            results.put((wid, "start", solver))
            start = time.perf_counter()
            _Count.count = 0
            outcome = RunOutcome(index, solver)
            try:
                if world is None:
                    world = random_world(params, cache)
                run = run_checked(world, solver, steps)
                outcome.steps = steps
                outcome.counts = {name: int(getattr(run, name)) for name in COUNTS}
                for _tick, o, unguarded in run.feasible_events:
                    key = (f"{world.obstacle_recipes[o]}/{world.parameters.plane}/"
                           f"{'unguarded' if unguarded else 'guarded'}")
                    outcome.events[key] = outcome.events.get(key, 0) + 1
                if not run.guarantees_kept:
                    outcome.detail = "; ".join(f"tick {v.step}: {v.rule}: {v.detail}"
                                               for v in run.violations[:3])
            except Exception as exc:  # every exception is a finding, reported by type
                outcome.exception = type(exc).__name__
                outcome.detail = f"{exc}"[:300] + " | " + traceback.format_exc(limit=-2)[-400:]
            outcome.seconds = time.perf_counter() - start
            outcome.warnings = _Count.count
            results.put((wid, "done", asdict(outcome)))


# ---------------------------------------------------------------------------- parent
@dataclass
class _Slot:
    wid: int
    process: Any
    tasks: Any
    task: tuple[int, list[str]] | None = None
    running: str | None = None
    since: float = 0.0


def run_campaign(scenarios: int, steps: int, solvers: list[str], seed: int, workers: int,
                 timeout: float, progress: bool) -> dict[str, Any]:
    """Run the campaign with ``workers`` processes; returns the figures as a dict."""
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    pending: collections.deque[tuple[int, list[str]]] = collections.deque(
        (i, list(solvers)) for i in range(scenarios))
    outcomes: list[RunOutcome] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hyperik-fuzz-") as cache:

        next_wid = iter(range(1 << 30))

        def spawn() -> _Slot:
            wid = next(next_wid)
            tasks = ctx.Queue()
            process = ctx.Process(target=_worker,
                                  args=(wid, tasks, results, seed, steps, cache), daemon=True)
            process.start()
            return _Slot(wid, process, tasks)

        slots = [spawn() for _ in range(max(1, workers))]
        try:
            _drive(slots, spawn, pending, results, outcomes, timeout, progress,
                   scenarios * len(solvers), started)
        finally:  # also on Ctrl-C / SIGTERM: stop our workers, by their handles
            for slot in slots:
                if slot.process.is_alive():
                    slot.tasks.put(None)
            for slot in slots:
                slot.process.join(10)
                if slot.process.is_alive():
                    slot.process.kill()
    wall = time.perf_counter() - started
    return summarise(outcomes, scenarios, steps, solvers, seed, workers, wall)


def _drive(slots: list[_Slot], spawn: Any, pending: collections.deque[tuple[int, list[str]]],
           results: Any, outcomes: list[RunOutcome], timeout: float, progress: bool,
           total_runs: int, started: float) -> None:
    """Feed tasks to the workers and collect their results; replace hung or dead workers."""
    done_runs = 0

    def feed(slot: _Slot) -> None:
        slot.task = pending.popleft() if pending else None
        slot.running, slot.since = None, time.perf_counter()
        if slot.task is not None:
            slot.tasks.put(slot.task)

    def lost(slot: _Slot, kind: str, why: str) -> None:
        """The worker hung or died during ``slot.running``: record it, requeue the rest."""
        assert slot.task is not None
        index, remaining = slot.task
        solver = slot.running or remaining[0]
        outcomes.append(RunOutcome(index, solver, exception=kind, detail=why,
                                   seconds=time.perf_counter() - slot.since))
        rest = remaining[remaining.index(solver) + 1:]
        if rest:
            pending.appendleft((index, rest))

    for slot in slots:
        feed(slot)
    while any(s.task is not None for s in slots):
        try:
            message = results.get(timeout=1.0)
        except queue.Empty:
            message = None
        if message is not None:
            wid, kind, payload = message
            owner = next((s for s in slots if s.wid == wid and s.task is not None), None)
            if owner is None:
                pass  # a late message of a worker that was stopped
            elif kind == "start":
                owner.running, owner.since = payload, time.perf_counter()
            else:
                outcome = RunOutcome(**payload)
                outcomes.append(outcome)
                done_runs += 1
                assert owner.task is not None
                owner.task[1].remove(outcome.solver)
                if not owner.task[1]:
                    feed(owner)
                else:
                    owner.running = None
                if progress and done_runs % 50 == 0:
                    rate = done_runs / (time.perf_counter() - started)
                    print(f"  {done_runs}/{total_runs} runs, {rate:.2f} runs/s",
                          file=sys.stderr, flush=True)
        for k, slot in enumerate(slots):
            if slot.task is None:
                continue
            dead = not slot.process.is_alive()
            # Only a started run can be late (a fresh worker spends a second on imports).
            late = slot.running is not None and time.perf_counter() - slot.since > timeout
            if dead or late:
                why = (f"worker exited with code {slot.process.exitcode}" if dead
                       else f"no result after {timeout:g} s")
                lost(slot, "WorkerCrash" if dead else "Timeout", why)
                if not dead:
                    slot.process.kill()  # our own worker process, by its handle
                slot.process.join(5)
                slots[k] = spawn()
                feed(slots[k])


def summarise(outcomes: list[RunOutcome], scenarios: int, steps: int, solvers: list[str],
              seed: int, workers: int, wall: float) -> dict[str, Any]:
    per_solver: dict[str, dict[str, Any]] = {}
    failures: list[dict[str, Any]] = []
    for solver in solvers:
        mine = [o for o in outcomes if o.solver == solver]
        row: dict[str, Any] = {"runs": len(mine), "steps": sum(o.steps for o in mine)}
        for name in COUNTS:
            row[name] = sum(o.counts.get(name, 0) for o in mine)
        row["runs_with_feasible_penetration"] = sum(
            1 for o in mine if o.counts.get("penetrations_feasible", 0))
        row["exceptions"] = dict(collections.Counter(o.exception for o in mine if o.exception))
        row["library_warnings"] = sum(o.warnings for o in mine)
        events: collections.Counter[str] = collections.Counter()
        for o in mine:
            events.update(o.events)
        row["feasible_penetration_events"] = dict(sorted(events.items()))
        row["seconds"] = round(sum(o.seconds for o in mine), 2)
        per_solver[solver] = row
    for o in sorted(outcomes, key=lambda o: (o.index, o.solver)):
        broken = o.exception or any(o.counts.get(n, 0) for n in COUNTS
                                    if n not in ("penetrations_declared", "penetrations_unguarded"))
        if broken and len(failures) < 50:
            failures.append({"scenario": o.index, "solver": o.solver,
                             "parameters": asdict(scenario_parameters(seed, o.index)),
                             "exception": o.exception, "detail": o.detail})
    totals = {name: sum(r[name] for r in per_solver.values()) for name in COUNTS}
    totals["exceptions"] = sum(sum(r["exceptions"].values()) for r in per_solver.values())
    return {"scenarios": scenarios, "steps_per_run": steps, "solvers": solvers, "seed": seed,
            "workers": workers, "wall_time_s": round(wall, 1), "per_solver": per_solver,
            "totals": totals, "failures": failures}


def format_table(figures: dict[str, Any]) -> str:
    cols = [("runs", "runs"), ("steps", "steps"), ("limit_violations", "limit viol."),
            ("velocity_violations", "|qdot| > max"), ("nonfinite", "non-finite"),
            ("penetrations_feasible", "pen. feasible"), ("penetrations_unguarded", "unguarded"),
            ("penetrations_declared", "pen. declared"),
            ("runs_with_feasible_penetration", "runs w/ feas."), ("library_warnings", "lib. warnings"),
            ("seconds", "CPU s")]
    lines = [f"scenarios: {figures['scenarios']}   steps per run: {figures['steps_per_run']}   "
             f"seed: {figures['seed']}   workers: {figures['workers']}   "
             f"wall time: {figures['wall_time_s']} s", ""]
    header = f"{'solver':<11}" + "".join(f"{title:>14}" for _, title in cols) + "  exceptions"
    lines.append(header)
    for solver, row in figures["per_solver"].items():
        exc = ", ".join(f"{k}: {v}" for k, v in sorted(row["exceptions"].items())) or "0"
        lines.append(f"{solver:<11}" + "".join(f"{row[key]:>14}" for key, _ in cols) + f"  {exc}")
    lines.append("")
    lines.append("penetrations are ticks x obstacles with clearance < -1e-9 m; 'declared' = the "
                 "tick that stepped into it reported the obstacle level infeasible;")
    lines.append("'unguarded' = feasible ones whose links were >= d_i away (or in an entrance "
                 "zone) the tick before, so no obstacle row existed")
    for solver, row in figures["per_solver"].items():
        if row["feasible_penetration_events"]:
            events = ", ".join(f"{k}: {v}" for k, v in row["feasible_penetration_events"].items())
            lines.append(f"feasible penetration events, {solver} (recipe/plane/guard): {events}")
    if figures["failures"]:
        lines.append("")
        lines.append(f"first failures ({len(figures['failures'])} listed):")
        for f in figures["failures"][:15]:
            lines.append(f"  scenario {f['scenario']} {f['solver']}: {f['parameters']}: "
                         f"{f['exception'] or ''} {f['detail'][:240]}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", type=int, default=100, help="random scenarios (default 100)")
    parser.add_argument("--steps", type=int, default=200, help="steps per run (default 200)")
    parser.add_argument("--solvers", default=",".join(DEFAULT_SOLVERS),
                        help=f"comma-separated solvers (default {','.join(DEFAULT_SOLVERS)}; "
                        "'all' for every registered one)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="seconds one run may take before it counts as a Timeout (default 300)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = parser.parse_args(argv)
    # SIGTERM as an exception, so that the workers are stopped on the way out.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    from hyperik_pin import available_solvers

    solvers = list(available_solvers()) if args.solvers == "all" else args.solvers.split(",")
    unknown = [s for s in solvers if s not in available_solvers()]
    if unknown or args.scenarios < 1 or args.steps < 1:
        parser.error(f"unknown solvers {unknown}; valid: {', '.join(available_solvers())}"
                     if unknown else "--scenarios and --steps must be >= 1")
    figures = run_campaign(args.scenarios, args.steps, solvers, args.seed, args.workers,
                           args.timeout, progress=not (args.quiet or args.json))
    if args.json:
        print(json.dumps(figures, allow_nan=False))
    else:
        print(format_table(figures))
    totals = figures["totals"]
    broken = (totals["limit_violations"] or totals["velocity_violations"] or totals["nonfinite"]
              or totals["penetrations_feasible"] or totals["exceptions"])
    return 1 if broken else 0


if __name__ == "__main__":
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")  # one core per worker
    raise SystemExit(main())
