"""Snapshot strip: the robot in its scene at chosen instants, in the x–z plane.

The figure of the thesis's Figs. 4.4–4.11 (torus) and 5.2–5.5 (prototype): one panel per
instant, each with the obstacles (repulsive: red discs; attractive: light blue disc with a
blue rim; entrance zones: dashed green circles; half-spaces: a grey shaded region on the
solid side), the planned tip path (dashed), the tip's trace so far, the target and the robot
(its link segments as one polyline, joints dotted). 3D robots are projected on x–z.

Like :mod:`hyperik_pin.plots`, figures are built without pyplot (no backend, no global
registry). Artists carry ``gid`` tags so that tests can count them: ``"robot"``,
``"obstacle:<name>"``, ``"entrance_zone:<name>:<k>"``.

matplotlib is an optional dependency (``pip install matplotlib`` or the ``viz`` extra).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .atomic import atomic_open
from .exceptions import HyperIKError
from .kinematics import Kinematics
from .obstacles import Obstacle
from .plots import require_matplotlib, run_arrays
from .scenario import Scenario
from .simulation import RunResult
from .stack import FloatArray

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "DEFAULT_SNAPSHOTS",
    "SNAPSHOTS_FILE",
    "plot_snapshots",
    "save_snapshots",
    "snapshot_times",
]

#: Number of instants of the default strip.
DEFAULT_SNAPSHOTS = 6

#: File name written by ``hyperik run --out DIR``.
SNAPSHOTS_FILE = "snapshots.png"

#: Gid prefixes of the artists (see the module docstring).
ROBOT_GID = "robot"
OBSTACLE_GID = "obstacle:"
ZONE_GID = "entrance_zone:"

_DPI = 110
_X, _Z = 0, 2


#: Arrays the strip needs besides those of :data:`hyperik_pin.plots.REQUIRED_ARRAYS`.
SNAPSHOT_ARRAYS: tuple[str, ...] = ("dt", "q_final", "ee_position", "ee_target")


def _arrays(run: RunResult | Mapping[str, Any]) -> dict[str, np.ndarray]:
    arrays = run_arrays(run)
    missing = [k for k in SNAPSHOT_ARRAYS if k not in arrays]
    if missing:
        raise HyperIKError(f"the run lacks the arrays {', '.join(missing)} needed for snapshots")
    if arrays["t"].size == 0:
        raise HyperIKError("the run has no steps: no snapshots")
    return arrays


def _states(arrays: Mapping[str, np.ndarray]) -> tuple[FloatArray, FloatArray]:
    """Times [s] (T + 1,) and configurations (T + 1, n) of a run, its final state included."""
    t, q = np.asarray(arrays["t"], dtype=float), np.asarray(arrays["q"], dtype=float)
    times = np.append(t, t[-1] + float(arrays["dt"]))
    return times, np.vstack([q, np.asarray(arrays["q_final"], dtype=float)[None]])


def snapshot_times(run: RunResult | Mapping[str, Any], count: int = DEFAULT_SNAPSHOTS) -> FloatArray:
    """``count`` instants [s] evenly spaced from the start to the end of the run (both included)."""
    if count < 1:
        raise HyperIKError(f"count must be >= 1, got {count}")
    times, _ = _states(_arrays(run))
    return np.linspace(times[0], times[-1], count)


def _convex_hull(points: FloatArray) -> FloatArray:
    """Convex hull of 2D points, counter-clockwise (Andrew's monotone chain), shape (h, 2)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) < 3:
        return np.array(pts)

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _outline_xz(obs: Obstacle) -> FloatArray:
    """x–z outline of a capsule or a box (its projection's convex hull), shape (h, 2)."""
    if obs.kind == "repulsive_box":
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        corners = obs.center + (signs * obs.half_extents) @ obs.rotation.T  # (8, 3)
        return _convex_hull(corners[:, [_X, _Z]])
    # capsule: the projected end spheres are discs; sample them
    axis = obs.rotation[:, 2] * float(obs.half_extents[2])
    angles = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    disc = obs.radius * np.column_stack([np.cos(angles), np.sin(angles)])
    ends = [(obs.center + s * axis)[[_X, _Z]] for s in (-1.0, 1.0)]
    return _convex_hull(np.vstack([e + disc for e in ends]))


def _clip_half_plane(box: FloatArray, normal: FloatArray, point: FloatArray) -> FloatArray:
    """The part of polygon ``box`` (k, 2) where ``normal . (p - point) <= 0`` (one clip plane)."""
    out: list[FloatArray] = []
    side = (box - point) @ normal  # (k,)
    for i in range(len(box)):
        j = (i + 1) % len(box)
        if side[i] <= 0:
            out.append(box[i])
        if (side[i] <= 0) != (side[j] <= 0):
            s = side[i] / (side[i] - side[j])
            out.append(box[i] + s * (box[j] - box[i]))
    return np.array(out).reshape(-1, 2)


def _scene_limits(scenario: Scenario, robot_points: FloatArray,
                  path: FloatArray) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and z limits [m] holding the bounded obstacles, the path and the robot, with margins."""
    pts = [robot_points[:, [_X, _Z]], path[:, [_X, _Z]]]
    for obs in scenario.obstacles:
        if obs.kind == "half_space":
            continue
        r = obs.bounding_radius()
        c = obs.center[[_X, _Z]]
        pts += [np.array([c - r, c + r])]
        pts += [np.array([z.center[[_X, _Z]] - z.radius, z.center[[_X, _Z]] + z.radius])
                for z in obs.entrance_zones]
    allp = np.vstack(pts)
    # Half-spaces: a band of the solid side beyond the plane, under the scene's centre.
    centre, size = 0.5 * (allp.min(axis=0) + allp.max(axis=0)), float(np.ptp(allp, axis=0).max())
    for obs in scenario.obstacles:
        n = obs.normal[[_X, _Z]]
        if obs.kind == "half_space" and float(np.linalg.norm(n)) > 1e-9:
            n = n / np.linalg.norm(n)
            foot = centre - float(n @ (centre - obs.center[[_X, _Z]])) * n
            allp = np.vstack([allp, foot, foot - 0.08 * size * n])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.06 * max(float(np.max(hi - lo)), 0.1)
    return (float(lo[0] - pad), float(hi[0] + pad)), (float(lo[1] - pad), float(hi[1] + pad))


def _draw_obstacles(ax: Axes, scenario: Scenario, xlim: tuple[float, float],
                    zlim: tuple[float, float]) -> None:
    from matplotlib.patches import Circle, Polygon

    # Attractive regions first, so that repulsive ones inside them stay visible.
    ordered = sorted(scenario.obstacles, key=lambda o: o.kind != "attractive_sphere")
    for obs in ordered:
        gid = f"{OBSTACLE_GID}{obs.name}"
        c = (float(obs.center[_X]), float(obs.center[_Z]))
        patch: Any
        if obs.kind == "repulsive_sphere":
            patch = Circle(c, obs.radius, facecolor="#C0392B", edgecolor="#7B241C", alpha=0.85,
                           linewidth=0.8, label="repulsive")
        elif obs.kind == "attractive_sphere":
            patch = Circle(c, obs.radius, facecolor="#D6EAF8", edgecolor="#2E86DE",
                           linewidth=1.4, label="attractive (keep inside)")
        elif obs.kind in ("repulsive_capsule", "repulsive_box"):
            patch = Polygon(_outline_xz(obs), closed=True, facecolor="#C0392B",
                            edgecolor="#7B241C", alpha=0.85, linewidth=0.8, label="repulsive")
        else:  # half-space: shade the solid side within (generous) limits
            n = obs.normal[[_X, _Z]]
            if float(np.linalg.norm(n)) < 1e-9:
                continue  # parallel to the x–z plane: nothing to draw in it
            wx, wz = xlim[1] - xlim[0], zlim[1] - zlim[0]
            box = np.array([[xlim[0] - wx, zlim[0] - wz], [xlim[1] + wx, zlim[0] - wz],
                            [xlim[1] + wx, zlim[1] + wz], [xlim[0] - wx, zlim[1] + wz]])
            region = _clip_half_plane(box, n, obs.center[[_X, _Z]])
            patch = Polygon(region, closed=True, facecolor="#95A5A6", edgecolor="#566573",
                            alpha=0.45, hatch="//", linewidth=1.0, label="half-space")
        patch.set_gid(gid)
        ax.add_patch(patch)
        for k, zone in enumerate(obs.entrance_zones):
            ring = Circle((float(zone.center[_X]), float(zone.center[_Z])), zone.radius,
                          fill=False, edgecolor="#1E8449", linestyle="--", linewidth=1.2,
                          label="entrance zone")
            ring.set_gid(f"{ZONE_GID}{obs.name}:{k}")
            ax.add_patch(ring)


def plot_snapshots(scenario: Scenario, run: RunResult | Mapping[str, Any],
                   times: Sequence[float] | None = None, *, count: int = DEFAULT_SNAPSHOTS,
                   columns: int | None = None) -> Figure:
    """The robot in the scene at ``times`` [s] (default: ``count`` evenly spaced instants).

    Each instant shows the nearest recorded state (the final state counts as one step
    after the last tick).

    Args:
        scenario: The scenario of the run (robot and obstacles).
        run: A RunResult or the dict of :func:`~hyperik_pin.load_run`.
        times: Instants [s]; each must lie within the run.
        count: Number of evenly spaced instants when ``times`` is None.
        columns: Panels per row (default: all in one row up to 6, then rows of 6).

    Raises:
        HyperIKError: an instant outside the run, or a run of another robot.
    """
    require_matplotlib()
    from matplotlib.figure import Figure

    arrays = _arrays(run)
    all_times, all_q = _states(arrays)
    if all_q.shape[1] != scenario.robot.nv:
        raise HyperIKError(f"the run has {all_q.shape[1]} joints, scenario {scenario.name!r} "
                           f"has {scenario.robot.nv}: not a run of this scenario")
    instants = (snapshot_times(arrays, count) if times is None
                else np.asarray(list(times), dtype=float))
    if instants.size == 0:
        raise HyperIKError("no instants given")
    tol = 0.5 * (all_times[1] - all_times[0]) if all_times.size > 1 else 0.0
    bad = instants[(instants < all_times[0] - tol) | (instants > all_times[-1] + tol)]
    if bad.size:
        raise HyperIKError(f"instant {bad[0]:g} s is outside the run "
                           f"[{all_times[0]:g}, {all_times[-1]:g}] s")
    rows_idx = np.abs(all_times[None, :] - instants[:, None]).argmin(axis=1)  # (k,)

    kin = Kinematics(scenario.robot)
    chains = []
    for i in rows_idx:
        kin.update(all_q[i])
        # start0, end0, start1, end1, ...: one polyline through every link, (2L, 3)
        chains.append(np.stack([kin.segment_start, kin.segment_end], axis=1).reshape(-1, 3))
    from .viz import planned_path

    path = planned_path(scenario)
    xlim, zlim = _scene_limits(scenario, np.vstack(chains), path)
    tips = np.asarray(arrays["ee_position"], dtype=float)  # (T, 3)
    targets = np.asarray(arrays["ee_target"], dtype=float)  # (T, 3)

    ncols = min(instants.size, 6) if columns is None else max(1, columns)
    nrows = math.ceil(instants.size / ncols)
    aspect = (zlim[1] - zlim[0]) / (xlim[1] - xlim[0])
    panel_w = 2.5
    panel_h = float(np.clip(panel_w * aspect, 1.6, 4.8))
    fig = Figure(figsize=(panel_w * ncols + 0.4, panel_h * nrows + 1.0), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
    for k, ax in enumerate(axes.flat):
        if k >= instants.size:
            ax.set_axis_off()
            continue
        i = int(rows_idx[k])
        _draw_obstacles(ax, scenario, xlim, zlim)
        ax.plot(path[:, _X], path[:, _Z], color="0.35", linestyle="--", linewidth=0.8,
                label="planned path")
        last = min(i, tips.shape[0] - 1)
        ax.plot(tips[: last + 1, _X], tips[: last + 1, _Z], color="#8E44AD", linewidth=0.9,
                alpha=0.8, label="tip trace")
        ax.plot([targets[last, _X]], [targets[last, _Z]], marker="x", color="#8E44AD",
                markersize=6, markeredgewidth=1.6, linestyle="none", label="target")
        chain = chains[k]
        (robot,) = ax.plot(chain[:, _X], chain[:, _Z], color="#E8730C", linewidth=2.2,
                           marker="o", markersize=2.6, markerfacecolor="#5D2E05",
                           markeredgewidth=0, solid_capstyle="round", label="robot", zorder=5)
        robot.set_gid(ROBOT_GID)
        ax.scatter([chain[0, _X]], [chain[0, _Z]], marker="s", s=28, color="#34495E", zorder=6,
                   label="base")
        ax.set_title(f"t = {all_times[i]:.1f} s", fontsize="medium")
        ax.set_xlim(*xlim)
        ax.set_ylim(*zlim)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.25)
        ax.set_xlabel("x [m]")
        if k % ncols == 0:
            ax.set_ylabel("z [m]")
    handles: dict[str, Any] = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center",
               ncols=min(len(handles), 8), fontsize="small", frameon=False)
    fig.suptitle(f"{arrays['scenario'].item()} ({arrays['method'].item()}): snapshots")
    return fig


def save_snapshots(scenario: Scenario, run: RunResult | Mapping[str, Any],
                   path: str | os.PathLike[str], **options: Any) -> Path:
    """Write :func:`plot_snapshots` as PNG to ``path`` atomically; returns the path."""
    fig = plot_snapshots(scenario, run, **options)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(target, "wb") as handle:
        fig.savefig(handle, format="png", dpi=_DPI)
    return target
