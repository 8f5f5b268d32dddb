"""Tests of hyperik_pin.plots: the thesis figures hold the data they claim to show."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin.cli import main
from hyperik_pin.plots import (
    LIMIT_LABEL_PREFIX,
    THESIS_PLOT_FILES,
    plot_clearance,
    plot_ee_error,
    plot_joint_angles,
    run_arrays,
    save_thesis_plots,
)

pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def result() -> hk.RunResult:
    scenario = hk.load_scenario(ROOT / "configs" / "prototype5.yaml")
    return hk.run_scenario(scenario, max_steps=80)


@pytest.fixture(scope="module")
def saved(result: hk.RunResult, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return result.save(tmp_path_factory.mktemp("run") / "run.npz")


def _lines(ax: Any, label: str) -> list[Any]:
    return [line for line in ax.get_lines() if line.get_label() == label]


def _all_lines(fig: Any, label: str) -> list[Any]:
    return [line for ax in fig.axes for line in _lines(ax, label)]


def test_run_arrays_accepts_result_and_file(result: hk.RunResult, saved: Path) -> None:
    from_result, from_file = run_arrays(result), run_arrays(hk.load_run(saved))
    for key in ("t", "q", "ee_error", "clearance", "joint_lower", "obstacle_names"):
        np.testing.assert_array_equal(from_result[key], from_file[key])


def test_run_arrays_names_missing_arrays(result: hk.RunResult) -> None:
    arrays = run_arrays(result)
    del arrays["clearance"]
    with pytest.raises(hk.HyperIKError, match="clearance"):
        run_arrays(arrays)


def test_ee_error_plot_shows_the_error(result: hk.RunResult) -> None:
    fig = plot_ee_error(result)
    (ax,) = fig.axes
    (line,) = _lines(ax, "|e|")
    np.testing.assert_array_equal(line.get_xdata(), result.t)
    np.testing.assert_array_equal(line.get_ydata(), result.ee_error)
    texts = " ".join(t.get_text() for t in ax.texts)
    assert "max" in texts and "final" in texts
    assert "[m]" in ax.get_ylabel() and "[s]" in ax.get_xlabel()
    assert "prototype5" in ax.get_title() and result.method in ax.get_title()


def test_joint_plot_has_every_joint_and_its_limits(result: hk.RunResult) -> None:
    n = result.q.shape[1]
    fig = plot_joint_angles(result)
    (ax,) = fig.axes  # every joint of the prototype is limited: one panel
    assert len([ln for ln in ax.get_lines() if str(ln.get_label()).startswith("q")]) == n
    for i in range(n):
        (line,) = _lines(ax, f"q{i + 1}")
        np.testing.assert_array_equal(line.get_ydata(), result.q[:, i])
        limits = _lines(ax, f"{LIMIT_LABEL_PREFIX}q{i + 1}")
        assert len(limits) == 2
        assert sorted(float(lim.get_ydata()[0]) for lim in limits) == [result.joint_lower[i],
                                                                         result.joint_upper[i]]
        assert all(lim.get_linestyle() == "--" for lim in limits)
        assert all(lim.get_color() == line.get_color() for lim in limits)
    assert "[rad]" in ax.get_ylabel()
    assert "prototype5" in fig.get_suptitle()


def test_joint_plot_skips_infinite_limits(result: hk.RunResult) -> None:
    arrays = run_arrays(result)
    arrays["joint_lower"] = arrays["joint_lower"].copy()
    arrays["joint_upper"] = arrays["joint_upper"].copy()
    arrays["joint_lower"][0], arrays["joint_upper"][0] = -np.inf, np.inf
    n = arrays["q"].shape[1]
    fig = plot_joint_angles(arrays)
    limited, unlimited = fig.axes  # the unlimited joint gets its own panel
    assert [ln.get_label() for ln in unlimited.get_lines()] == ["q1"]
    assert [ln.get_label() for ln in limited.get_lines() if not str(ln.get_label()).startswith("_")
            ] == [f"q{i + 1}" for i in range(1, n)] + ["limits"]
    assert _all_lines(fig, f"{LIMIT_LABEL_PREFIX}q1") == []
    all_limits = [ln for ax in fig.axes for ln in ax.get_lines()
                  if str(ln.get_label()).startswith(LIMIT_LABEL_PREFIX)]
    assert len(all_limits) == 2 * (n - 1)
    assert all(np.all(np.isfinite(ln.get_ydata())) for ln in all_limits)
    np.testing.assert_array_equal(_all_lines(fig, "q1")[0].get_ydata(), arrays["q"][:, 0])


def test_clearance_plot_has_one_panel_per_obstacle(result: hk.RunResult) -> None:
    fig = plot_clearance(result)
    assert len(fig.axes) == len(result.obstacle_names) == 2
    for k, (ax, name) in enumerate(zip(fig.axes, result.obstacle_names, strict=True)):
        assert name in ax.get_title(loc="left")
        (line,) = _lines(ax, "clearance")
        np.testing.assert_array_equal(line.get_ydata(), result.clearance[:, k])
        (d_m,) = _lines(ax, "d_m")
        (d_i,) = _lines(ax, "d_i")
        np.testing.assert_array_equal(d_m.get_ydata(), [result.critical_distance[k]] * 2)
        np.testing.assert_array_equal(d_i.get_ydata(), [result.influence_distance[k]] * 2)
        (zero,) = _lines(ax, "_zero")
        np.testing.assert_array_equal(zero.get_ydata(), [0.0, 0.0])
        low, high = ax.get_ylim()
        assert low <= 0.0 and high >= result.influence_distance[k]
    assert fig.axes[-1].get_xlabel() == "t [s]"


def test_save_thesis_plots_writes_pngs_atomically(result: hk.RunResult, tmp_path: Path) -> None:
    written = save_thesis_plots(result, tmp_path / "figs")
    assert [p.name for p in written] == list(THESIS_PLOT_FILES)
    for path in written:
        assert path.read_bytes().startswith(PNG_MAGIC)
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(THESIS_PLOT_FILES)


def test_plot_command_writes_three_pngs(saved: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plots"
    assert main(["plot", str(saved), "-o", str(out)]) == 0
    for name in THESIS_PLOT_FILES:
        data = (out / name).read_bytes()
        assert len(data) > 1000 and data.startswith(PNG_MAGIC)
    assert str(out / "clearance.png") in capsys.readouterr().out


def test_plot_command_defaults_to_the_run_folder(saved: Path, tmp_path: Path) -> None:
    copy = tmp_path / "run.npz"
    copy.write_bytes(saved.read_bytes())
    assert main(["plot", str(copy), "--quiet"]) == 0
    assert all((tmp_path / name).is_file() for name in THESIS_PLOT_FILES)


def test_plot_command_redraws_the_snapshots_of_the_recorded_scenario(
        saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The run file records its scenario file: ``plot`` redraws ``snapshots.png`` from it
    too, the same figure as :func:`save_snapshots` of that scenario and run."""
    from hyperik_pin.simulation import load_run
    from hyperik_pin.snapshots import save_snapshots

    out = tmp_path / "plots"
    assert main(["plot", str(saved), "-o", str(out)]) == 0
    assert str(out / "snapshots.png") in capsys.readouterr().out
    run = load_run(saved)
    reference = save_snapshots(hk.load_scenario(str(run["scenario_path"].item())), run,
                               tmp_path / "reference.png")
    assert (out / "snapshots.png").read_bytes() == reference.read_bytes()
    assert sorted(p.name for p in out.iterdir()) == sorted([*THESIS_PLOT_FILES, "snapshots.png"])


def test_plot_command_without_its_scenario_says_so_and_takes_config(
        saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A run whose recorded scenario file is gone: the three plots, and a line on stderr
    that names the missing snapshots and ``--config``; with ``--config`` all four. A
    ``--config`` that does not load, or is not the run's robot, is an error and writes
    nothing."""
    arrays = dict(np.load(saved, allow_pickle=False))
    arrays["scenario_path"] = np.array(str(tmp_path / "moved.yaml"))
    moved = tmp_path / "moved_run.npz"
    np.savez(moved, **arrays)
    three, four = tmp_path / "three", tmp_path / "four"
    assert main(["plot", str(moved), "-o", str(three)]) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in three.iterdir()) == sorted(THESIS_PLOT_FILES)
    assert "snapshots.png not written" in captured.err and "--config" in captured.err
    config = ROOT / "configs" / "prototype5.yaml"
    assert main(["plot", str(moved), "-o", str(four), "--config", str(config)]) == 0
    assert (four / "snapshots.png").read_bytes().startswith(PNG_MAGIC)
    for bad, fragment in ((tmp_path / "absent.yaml", "absent.yaml"),
                          (ROOT / "configs" / "torus13.yaml", "not a run of this scenario")):
        target = tmp_path / f"none_{bad.stem}"
        assert main(["plot", str(moved), "-o", str(target), "--config", str(bad)]) != 0
        assert fragment in capsys.readouterr().err
        assert not target.exists() or list(target.iterdir()) == []


def test_plot_command_refuses_a_missing_file(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(tmp_path / "nothing.npz")]) == 2
    assert "nothing.npz" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
