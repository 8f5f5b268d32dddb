"""Closed-loop runs (Euler integration, eq. 2.3) and the measurements of SPEC §7."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_open
from .scenario import Scenario
from .stack import FloatArray

logger = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class RunResult:
    """Per-step records of one run (shapes: T steps, n joints, O obstacles, L levels).

    Attributes:
        scenario, method, dt: What was run.
        t: (T,). q, qdot: (T, n) [rad, rad/s] (q before the step at t).
        ee_position, ee_target: (T, 3) [m]. ee_error: (T,) [m].
        clearance: (T, O) [m]. critical_link: (T, O). obstacle_activation: (T, O).
        joint_activation: (T, n). level_residual: (T, L). level_names: (L,).
        level_status: (T, L) strings. solve_time: (T,) [s]. wall_time_s: whole run [s].
        obstacle_names, critical_distance, influence_distance: (O,).
        joint_lower, joint_upper: (n,). clearance_infeasible: (T,) bool.
        step_scale: (T,), the factor of the step check (1 = not scaled).
        q_final: q after the last step (n,). scenario_path: the scenario file it ran.
    """

    scenario: str
    method: str
    dt: float
    t: FloatArray
    q: FloatArray
    qdot: FloatArray
    ee_position: FloatArray
    ee_target: FloatArray
    ee_error: FloatArray
    clearance: FloatArray
    critical_link: np.ndarray
    obstacle_activation: FloatArray
    joint_activation: FloatArray
    level_names: tuple[str, ...]
    level_residual: FloatArray
    level_status: np.ndarray
    solve_time: FloatArray
    wall_time_s: float
    obstacle_names: tuple[str, ...]
    critical_distance: FloatArray
    influence_distance: FloatArray
    joint_lower: FloatArray
    joint_upper: FloatArray
    clearance_infeasible: np.ndarray
    q_final: FloatArray
    scenario_path: str = ""
    step_scale: FloatArray = field(default_factory=lambda: np.zeros(0))

    def summary(self) -> dict[str, Any]:
        """The per-run figures of SPEC §7 as a JSON-ready dict."""
        q_all = np.vstack([self.q, self.q_final[None]])
        over = np.maximum(q_all - self.joint_upper, self.joint_lower - q_all)
        violation = float(np.max(np.where(np.isfinite(over), over, -np.inf), initial=0.0))
        clear_min = np.min(self.clearance, axis=0) if self.clearance.size else np.zeros(0)
        below = np.sum(self.clearance < self.critical_distance, axis=0)
        infeasible_levels = {name: int(np.sum(self.level_status[:, k] == "infeasible"))
                             for k, name in enumerate(self.level_names)}
        return {
            "scenario": self.scenario,
            "method": self.method,
            "steps": int(self.t.size),
            "dt": self.dt,
            "duration_s": float(self.t[-1]) if self.t.size else 0.0,
            "ee_error_max_m": float(np.max(self.ee_error)),
            "ee_error_max_time_s": float(self.t[int(np.argmax(self.ee_error))]),
            "ee_error_final_m": float(self.ee_error[-1]),
            "ee_error_rms_m": float(np.sqrt(np.mean(self.ee_error ** 2))),
            "joint_limit_violation_max_rad": max(violation, 0.0),
            "clearance_min_m": {n: float(c) for n, c in zip(self.obstacle_names, clear_min,
                                                            strict=True)},
            "below_critical_steps": {n: int(b) for n, b in zip(self.obstacle_names, below,
                                                               strict=True)},
            "clearance_infeasible_steps": int(np.sum(self.clearance_infeasible)),
            "scaled_steps": int(np.sum(self.step_scale < 1.0)),
            "infeasible_steps_per_level": infeasible_levels,
            "step_time_median_us": float(np.median(self.solve_time) * 1e6),
            "step_time_p99_us": float(np.percentile(self.solve_time, 99) * 1e6),
            "wall_time_s": self.wall_time_s,
        }

    def save(self, path: str | Path) -> Path:
        """Write ``run.npz`` atomically (temporary file, then ``os.replace``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.asarray(v) for k, v in self.__dict__.items()}
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, allow_pickle=True, **arrays)
        return path


def load_run(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``run.npz`` written by :meth:`RunResult.save` (no pickles)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def run_scenario(scenario: Scenario, method: str | None = None, *,
                 progress: ProgressCallback | None = None, max_steps: int | None = None,
                 **overrides: Any) -> RunResult:
    """Run the closed loop over the scenario's whole trajectory.

    Args:
        scenario: The scenario.
        method: Solver name (default: the scenario's).
        progress: Called as ``progress(step, total)``.
        max_steps: Stop early (short runs in tests).
        overrides: ControllerSettings fields.
    """
    controller = scenario.controller(method, **overrides)
    times = scenario.times()
    if max_steps is not None:
        times = times[:max_steps]
    n, n_obs = scenario.robot.nv, len(scenario.obstacles)
    steps = times.size
    rec_q, rec_qdot = np.zeros((steps, n)), np.zeros((steps, n))
    rec_tip, rec_target = np.zeros((steps, 3)), np.zeros((steps, 3))
    rec_err, rec_time = np.zeros(steps), np.zeros(steps)
    rec_clear, rec_link = np.zeros((steps, n_obs)), np.zeros((steps, n_obs), dtype=int)
    rec_alpha, rec_h = np.zeros((steps, n_obs)), np.zeros((steps, n))
    rec_infeasible = np.zeros(steps, dtype=bool)
    rec_scale = np.ones(steps)
    level_names: tuple[str, ...] = ()
    rec_res: FloatArray = np.zeros((steps, 0))
    rec_status = np.zeros((steps, 0), dtype="<U10")
    rng = np.random.default_rng(scenario.seed)
    locks = sorted(scenario.joint_locks, key=lambda lk: lk.from_time)
    q = scenario.q0.copy()
    wall = time.perf_counter()
    for k, t in enumerate(times):
        while locks and t >= locks[0].from_time:
            controller.lock_joint(locks.pop(0).joint)
        measured = q
        if scenario.q_noise_std > 0:
            measured = np.clip(q + rng.normal(0.0, scenario.q_noise_std, n),
                               scenario.robot.lower, scenario.robot.upper)
        qdot, report = controller.step(measured, float(t))
        if k == 0:
            level_names = tuple(r.name for r in report.solution.levels)
            rec_res = np.zeros((steps, len(level_names)))
            rec_status = np.zeros((steps, len(level_names)), dtype="<U10")
        rec_q[k], rec_qdot[k] = q, qdot
        rec_tip[k], rec_target[k] = report.tip_position, report.target_position
        rec_err[k], rec_time[k] = report.ee_error, report.solve_time_s
        rec_clear[k], rec_link[k] = report.clearance, report.critical_link
        rec_alpha[k], rec_h[k] = report.obstacle_activation, report.joint_activation
        rec_res[k] = [r.residual for r in report.solution.levels]
        rec_status[k] = [report.level_status.get(r.name, r.status)
                         for r in report.solution.levels]
        rec_infeasible[k] = report.clearance_infeasible
        rec_scale[k] = report.step_scale
        q = controller.integrate(q, qdot)
        if progress is not None:
            progress(k + 1, steps)
    wall = time.perf_counter() - wall
    logger.info("%s/%s: %d steps in %.2f s", scenario.name, controller.method, steps, wall)
    return RunResult(
        scenario.name, controller.method, scenario.dt, times, rec_q, rec_qdot, rec_tip,
        rec_target, rec_err, rec_clear, rec_link, rec_alpha, rec_h, level_names, rec_res,
        rec_status, rec_time, wall, tuple(o.name for o in scenario.obstacles),
        np.array([o.critical_distance for o in scenario.obstacles]),
        np.array([o.influence_distance for o in scenario.obstacles]),
        scenario.robot.lower.copy(), scenario.robot.upper.copy(), rec_infeasible, q,
        str(scenario.path.resolve()), rec_scale)
