"""The thesis figures of a run: tip error, joint angles against their limits, clearances.

Each ``plot_*`` function takes a :class:`~hyperik_pin.simulation.RunResult` or the dict
returned by :func:`~hyperik_pin.simulation.load_run` and returns a matplotlib
:class:`~matplotlib.figure.Figure`, built without pyplot: no backend is selected, no global
figure registry is touched, so the functions work headless and inside notebooks alike.
:func:`save_thesis_plots` writes the three figures as PNG files, atomically.

matplotlib is an optional dependency (``pip install matplotlib`` or the ``viz`` extra).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .atomic import atomic_open
from .exceptions import HyperIKError
from .simulation import RunResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "REQUIRED_ARRAYS",
    "THESIS_PLOT_FILES",
    "plot_clearance",
    "plot_ee_error",
    "plot_joint_angles",
    "require_matplotlib",
    "run_arrays",
    "save_thesis_plots",
]

#: Arrays a run must hold to be plotted (names of :class:`RunResult` fields).
REQUIRED_ARRAYS: tuple[str, ...] = (
    "scenario", "method", "t", "q", "ee_error", "clearance", "obstacle_names",
    "critical_distance", "influence_distance", "joint_lower", "joint_upper",
)

#: File names written by :func:`save_thesis_plots`, in order.
THESIS_PLOT_FILES: tuple[str, ...] = ("ee_error.png", "joint_angles.png", "clearance.png")

#: Label prefix of the joint-limit lines; the leading underscore keeps them out of the legend.
LIMIT_LABEL_PREFIX = "_limit "

_DPI = 110


def require_matplotlib() -> None:
    """Raise HyperIKError with the install line when matplotlib is missing."""
    try:
        import matplotlib  # noqa: F401
    except ImportError as exc:
        raise HyperIKError("the figures need matplotlib: pip install matplotlib "
                           "(or pip install 'hyperik-pin[viz]')") from exc


def _new_figure(width: float, height: float) -> Figure:
    require_matplotlib()
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def run_arrays(run: RunResult | Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The run's records as numpy arrays keyed by :class:`RunResult` field names.

    Args:
        run: A RunResult, or the dict of :func:`~hyperik_pin.simulation.load_run`.

    Raises:
        HyperIKError: An array of :data:`REQUIRED_ARRAYS` is missing.
    """
    items = run.__dict__ if isinstance(run, RunResult) else run
    arrays = {str(k): np.asarray(v) for k, v in items.items()}
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise HyperIKError(f"the run lacks the arrays {', '.join(missing)} "
                           f"(a run file holds: {', '.join(sorted(arrays)) or 'nothing'})")
    return arrays


def _title(arrays: Mapping[str, np.ndarray], what: str) -> str:
    return f"{arrays['scenario'].item()} ({arrays['method'].item()}): {what}"


def plot_ee_error(run: RunResult | Mapping[str, Any]) -> Figure:
    """Tip position error :math:`\\|e(t)\\| = \\|x_d(t) - x(t)\\|` [m] against t [s].

    Thesis Figs. 4.12 and 5.6. The maximum and the final error are annotated.
    """
    a = run_arrays(run)
    t, err = a["t"], a["ee_error"]  # (T,), (T,)
    fig = _new_figure(8.0, 4.0)
    ax = fig.add_subplot()
    ax.plot(t, err, color="C0", linewidth=1.4, label="|e|")
    if err.size:
        k = int(np.argmax(err))
        ax.plot([t[k]], [err[k]], "o", color="C3", label="_max", clip_on=False)
        ax.plot([t[-1]], [err[-1]], "s", color="C2", label="_final", clip_on=False)
        # The label goes on the side of the plot with more room.
        right = t.size < 2 or t[k] < 0.5 * (t[0] + t[-1])
        ax.annotate(f"max {err[k]:.3g} m at t = {t[k]:.2f} s", (t[k], err[k]),
                    xytext=(12 if right else -12, -4), textcoords="offset points", va="top",
                    ha="left" if right else "right", color="C3")
        ax.annotate(f"final {err[-1]:.3g} m", (t[-1], err[-1]), xytext=(-8, 14),
                    textcoords="offset points", ha="right", color="C2")
        ax.set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    ax.set_ylim(bottom=0.0, top=max(float(np.max(err, initial=0.0)) * 1.15, 1e-9))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|e| [m]")
    ax.set_title(_title(a, "tip position error"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def _joint_colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_joint_angles(run: RunResult | Mapping[str, Any]) -> Figure:
    """Joint angles :math:`q_i(t)` [rad] with dashed lines at each finite limit.

    Thesis Figs. 4.13 and 5.7. One line per joint labelled ``q1`` .. ``qn``; a limited joint
    gets two dashed horizontal lines (lower, upper) in its colour, labelled
    ``"_limit q<i>"`` (hidden from the legend); unlimited bounds (``±inf``) are not drawn.
    When some joints are limited and others not (the torus snake's joint 1 winds through
    several turns), the unlimited ones get a panel of their own below, so that their range
    does not flatten the limited joints against their limits.
    """
    a = run_arrays(run)
    t, q = a["t"], a["q"]  # (T,), (T, n)
    lower, upper = a["joint_lower"], a["joint_upper"]  # (n,), (n,)
    n = q.shape[1]
    is_limited = np.isfinite(lower) | np.isfinite(upper)  # (n,)
    groups = [g for g in (np.flatnonzero(is_limited), np.flatnonzero(~is_limited)) if g.size]
    fig = _new_figure(9.0, 5.0 if len(groups) == 1 else 6.5)
    colors = _joint_colors(n)
    axes: list[Axes] = []
    for g, joints in enumerate(groups):
        ax = fig.add_subplot(len(groups), 1, g + 1, sharex=axes[0] if axes else None)
        axes.append(ax)
        for i in joints:
            ax.plot(t, q[:, i], color=colors[i], linewidth=1.3, label=f"q{i + 1}")
        limited_here = bool(is_limited[joints[0]])
        for i in joints if limited_here else ():
            for bound in (lower[i], upper[i]):
                if np.isfinite(bound):
                    # below the angles (zorder 2): a joint held on its limit stays visible
                    ax.axhline(float(bound), color=colors[i], linestyle="--", linewidth=0.9,
                               alpha=0.8, label=f"{LIMIT_LABEL_PREFIX}q{i + 1}", zorder=1.5)
        if limited_here:
            # A proxy entry explains the dashed lines once.
            ax.plot([], [], color="0.4", linestyle="--", linewidth=0.9, label="limits")
        if len(groups) > 1:
            ax.set_title("limited joints" if limited_here else "unlimited joints", loc="left",
                         fontsize="medium")
        ax.set_ylabel("q [rad]")
        ax.margins(y=0.08)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), ncols=1 if joints.size <= 14 else 2,
                  fontsize="small", frameon=False)
    if not axes:  # a robot without joints
        axes.append(fig.add_subplot())
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("t [s]")
    if t.size:
        axes[-1].set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    fig.suptitle(_title(a, f"joint angles ({int(is_limited.sum())} of {n} joints limited)"))
    return fig


def plot_clearance(run: RunResult | Mapping[str, Any]) -> Figure:
    """Signed clearance :math:`d_j(t)` [m] to each obstacle, one panel per obstacle.

    Thesis Figs. 4.14 and 5.8. Each panel (titled with the obstacle's name) draws the
    critical distance :math:`d_m` (label ``d_m``), the influence distance :math:`d_i`
    (label ``d_i``) and :math:`d = 0` (contact; below it, penetration).
    """
    a = run_arrays(run)
    t, clearance = a["t"], a["clearance"]  # (T,), (T, O)
    names = [str(s) for s in a["obstacle_names"]]
    d_m, d_i = a["critical_distance"], a["influence_distance"]  # (O,), (O,)
    count = len(names)
    fig = _new_figure(8.0, 1.0 + 1.9 * max(count, 1))
    if count == 0:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no obstacles", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        fig.suptitle(_title(a, "clearance to obstacles"))
        return fig
    axes: list[Axes] = [fig.add_subplot(count, 1, 1)]
    for k in range(1, count):
        axes.append(fig.add_subplot(count, 1, k + 1, sharex=axes[0]))
    for k, (ax, name) in enumerate(zip(axes, names, strict=True)):
        d = clearance[:, k]
        ax.plot(t, d, color="C0", linewidth=1.4, label="clearance")
        ax.axhline(float(d_i[k]), color="C1", linestyle=":", linewidth=1.2, label="d_i")
        ax.axhline(float(d_m[k]), color="C3", linestyle="--", linewidth=1.2, label="d_m")
        ax.axhline(0.0, color="black", linewidth=0.8, label="_zero")
        low = min(float(np.min(d, initial=0.0)), 0.0)
        high = max(float(np.max(d, initial=0.0)), float(d_i[k]))
        pad = 0.08 * (high - low if high > low else 1.0)
        ax.set_ylim(low - pad, high + pad)
        minimum = float(np.min(d)) if d.size else float("nan")
        ax.set_title(f"{name}: min {minimum:.3g} m", loc="left", fontsize="medium")
        ax.set_ylabel("d [m]")
        ax.grid(True, alpha=0.3)
        if k < count - 1:
            ax.tick_params(labelbottom=False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize="small",
               frameon=False)
    axes[-1].set_xlabel("t [s]")
    if t.size:
        axes[-1].set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    fig.suptitle(_title(a, "clearance to obstacles"))
    return fig


def _save_atomic(fig: Figure, path: Path) -> None:
    """``fig.savefig`` as PNG to ``path`` atomically."""
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=_DPI)


def save_thesis_plots(run: RunResult | Mapping[str, Any], out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write ``ee_error.png``, ``joint_angles.png`` and ``clearance.png`` into ``out_dir``.

    Each file is written atomically; ``out_dir`` is created if needed.

    Returns:
        The written paths, in the order of :data:`THESIS_PLOT_FILES`.
    """
    arrays = run_arrays(run)
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in zip(THESIS_PLOT_FILES, (plot_ee_error, plot_joint_angles, plot_clearance),
                          strict=True):
        path = folder / name
        _save_atomic(make(arrays), path)
        written.append(path)
    return written
