"""Tests of the ``hyperik`` command (hyperik_pin.cli)."""

from __future__ import annotations

import json
import logging
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "configs" / "prototype5.yaml"
SHIPPED_13 = ROOT / "models" / "urdf" / "snake13_planar.urdf"

#: Keys that issue 2 requires in the JSON summary.
SUMMARY_KEYS = {
    "scenario", "method", "steps", "dt", "ee_error_max_m", "ee_error_final_m", "ee_error_rms_m",
    "joint_limit_violation_max_rad", "clearance_min_m", "below_critical_steps",
    "step_time_median_us", "step_time_p99_us", "wall_time_s",
}
#: Arrays that issue 2 requires in run.npz.
RUN_ARRAYS = {"t", "q", "ee_position", "ee_target", "clearance", "obstacle_names", "joint_lower",
              "joint_upper"}


def hyperik(*args: str) -> subprocess.CompletedProcess[str]:
    """Run the command in a fresh interpreter, as a user would."""
    return subprocess.run([sys.executable, "-m", "hyperik_pin.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=300, check=False)


@pytest.fixture()
def bad_config(tmp_path: Path) -> Path:
    """prototype5.yaml with ``obstacles:`` misspelt (and the URDF path made absolute)."""
    text = PROTOTYPE.read_text()
    assert "\nobstacles:\n" in text and "../models/urdf/snake5_planar.urdf" in text
    text = text.replace("\nobstacles:\n", "\nobstacels:\n")
    text = text.replace("../models/urdf/snake5_planar.urdf",
                        str(ROOT / "models" / "urdf" / "snake5_planar.urdf"))
    path = tmp_path / "typo.yaml"
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------ run
def test_run_json_prints_exactly_one_object() -> None:
    proc = hyperik("run", str(PROTOTYPE), "--json", "--max-steps", "60")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)  # fails on anything but one JSON document
    assert isinstance(summary, dict)
    assert proc.stdout.strip().count("\n") == 0
    assert SUMMARY_KEYS <= summary.keys()
    assert summary["scenario"] == "prototype5" and summary["method"] == "exact"
    assert summary["steps"] == 60 and summary["dt"] == 0.01
    assert summary["joint_limit_violation_max_rad"] == 0
    assert set(summary["clearance_min_m"]) == set(summary["below_critical_steps"]) == {"obstacle",
                                                                                        "ceiling"}
    assert all(v >= 0 for v in summary["clearance_min_m"].values())
    assert "\r" not in proc.stderr and "step/s" not in proc.stderr  # no progress bar


def test_run_prints_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(PROTOTYPE), "--max-steps", "20", "--method", "successive"]) == 0
    out = capsys.readouterr().out
    for text in ("prototype5", "successive", "EE error max [m]", "joint limit violation",
                 "obstacle", "ceiling", "steps < d_m", "step time p99 [us]", "wall time [s]"):
        assert text in out


def test_run_out_writes_run_file_plots_and_summary(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "nested" / "out"
    assert main(["run", str(PROTOTYPE), "--max-steps", "50", "--out", str(out), "--json"]) == 0
    stdout = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == OUT_FILES  # no staging folder left
    run = hk.load_run(out / "run.npz")
    assert RUN_ARRAYS <= run.keys()
    steps, n_obs, n = 50, 2, 5
    assert run["t"].shape == (steps,) and run["q"].shape == (steps, n)
    assert run["ee_position"].shape == run["ee_target"].shape == (steps, 3)
    assert run["clearance"].shape == (steps, n_obs)
    assert run["obstacle_names"].tolist() == ["obstacle", "ceiling"]
    np.testing.assert_allclose(run["joint_upper"], [0.9, 1.3, 0.95, 1.1, 1.3])
    np.testing.assert_allclose(run["joint_lower"], -run["joint_upper"])
    for name in ("ee_error.png", "joint_angles.png", "clearance.png"):
        assert (out / name).read_bytes().startswith(b"\x89PNG")
    assert json.loads((out / "summary.json").read_text()) == json.loads(stdout)


OUT_FILES = sorted(["run.npz", "summary.json", "ee_error.png", "joint_angles.png",
                    "clearance.png", "snapshots.png", "replay.html"])


@pytest.mark.parametrize("interrupt", [KeyboardInterrupt, SystemExit])
def test_an_interrupted_run_leaves_no_partial_output(tmp_path: Path, interrupt: type,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Interrupted while writing (after run.npz, the plots and the snapshots): a new --out
    folder is not left behind, and an existing one keeps its old files, with nothing new
    and no staging or temporary files."""
    import hyperik_pin.viz

    staged: list[list[str]] = []

    def broken(scenario: object, result: object, path: Path, *args: object,
               **kwargs: object) -> None:
        staged.append(sorted(p.name for p in path.parent.iterdir()))
        raise interrupt()

    monkeypatch.setattr(hyperik_pin.viz, "write_replay", broken)
    fresh = tmp_path / "fresh" / "out"
    argv = ["run", str(PROTOTYPE), "--max-steps", "20", "--json", "--out"]
    if interrupt is KeyboardInterrupt:
        assert main([*argv, str(fresh)]) == 130
    else:
        with pytest.raises(SystemExit):
            main([*argv, str(fresh)])
    assert not fresh.exists() and (tmp_path / "fresh").exists()
    old = tmp_path / "old"
    old.mkdir()
    (old / "run.npz").write_bytes(b"the old run")
    if interrupt is KeyboardInterrupt:
        assert main([*argv, str(old)]) == 130
    else:
        with pytest.raises(SystemExit):
            main([*argv, str(old)])
    # both runs had written the run file, the plots and the snapshots when interrupted
    written = ["clearance.png", "ee_error.png", "joint_angles.png", "run.npz", "snapshots.png"]
    assert staged == [written, written]
    assert [p.name for p in old.iterdir()] == ["run.npz"]  # hidden files included
    assert (old / "run.npz").read_bytes() == b"the old run"


def test_sigterm_while_writing_leaves_all_or_nothing(tmp_path: Path) -> None:
    """SIGTERM as soon as the outputs are being written (their staging folder exists), at
    whatever point of the writing that falls: exit status 143 and no output folder, or,
    if the run got there first, all of it; never a staging folder or a temporary file."""
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "hyperik_pin.cli", "run", str(PROTOTYPE),
                             "--max-steps", "200", "--json", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sent = False
    deadline = time.monotonic() + 240
    while proc.poll() is None and time.monotonic() < deadline:
        if out.exists() and any(p.name.startswith(".staging-") for p in out.iterdir()):
            proc.send_signal(signal.SIGTERM)
            sent = True
            break
        time.sleep(0.005)
    try:
        _, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert sent, f"the run ended (status {proc.returncode}) before its staging folder was seen"
    names = sorted(p.name for p in out.iterdir()) if out.exists() else []
    assert names in ([], OUT_FILES), names
    if proc.returncode in (0, -signal.SIGTERM):  # done, or out of main, before the signal
        assert names == OUT_FILES, (proc.returncode, names)
    else:
        assert proc.returncode == 143, stderr
        assert "terminated" in stderr and "Traceback" not in stderr


def test_sigterm_in_the_middle_of_the_writes_exits_143_with_nothing(tmp_path: Path) -> None:
    """The same, deterministic: the child stops inside its replay writer (after the run
    file, the plots and the snapshots) until the signal comes."""
    out, marker = tmp_path / "out", tmp_path / "writing"
    child = textwrap.dedent(f"""
        import pathlib, sys, time
        import hyperik_pin.viz as viz
        def stalled(*args, **kwargs):
            pathlib.Path({str(marker)!r}).write_text("")
            time.sleep(120)
        viz.write_replay = stalled
        from hyperik_pin.cli import main
        sys.exit(main(sys.argv[1:]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", child, "run", str(PROTOTYPE), "--max-steps",
                             "20", "--json", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert marker.exists(), proc.communicate(timeout=10)[1] if proc.poll() is not None else ""
    proc.send_signal(signal.SIGTERM)
    try:
        _, stderr = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 143, stderr
    assert "terminated" in stderr and "Traceback" not in stderr
    assert not out.exists()


def test_sigterm_inside_a_writer_that_replaces_the_exit_still_exits_143(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The SIGTERM handler's SystemExit raised inside numpy's zip writer comes out as the
    writer's own ValueError (seen in 2 of 32 runs of the test above): still exit 143,
    "terminated", and no output folder."""
    import hyperik_pin.cli as cli
    import hyperik_pin.simulation

    def save(self: object, path: object) -> None:
        try:
            cli._terminate(signal.SIGTERM, None)
        except SystemExit:
            raise ValueError("Can't close the ZIP file while there is an open writing "
                             "handle on it") from None

    monkeypatch.setattr(hyperik_pin.simulation.RunResult, "save", save)
    out = tmp_path / "out"
    assert main(["run", str(PROTOTYPE), "--max-steps", "20", "--json", "--out", str(out)]) == 143
    assert "terminated" in capsys.readouterr().err
    assert not out.exists()
    # the next call starts afresh: its error is an error, not a termination
    assert main(["run", str(tmp_path / "missing.yaml")]) == 2


def test_sigterm_leaves_no_traceback_of_what_it_cut_off(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """A writer that SIGTERM cuts off inside its constructor (zipfile's: its ``__del__``
    then fails on a missing attribute) is freed before the exit, its complaint logged, not
    printed as an ignored exception's traceback after "terminated" (seen once in CI)."""
    import gc

    import hyperik_pin.cli as cli
    import hyperik_pin.simulation

    class HalfBuilt:
        def __init__(self) -> None:
            cli._terminate(signal.SIGTERM, None)  # the signal, before the attribute is set
            self._writing = False

        def __del__(self) -> None:
            if self._writing:
                pass

    def save(self: object, path: object) -> None:
        HalfBuilt()

    ignored: list[object] = []
    monkeypatch.setattr(sys, "unraisablehook", ignored.append)
    monkeypatch.setattr(hyperik_pin.simulation.RunResult, "save", save)
    out = tmp_path / "out"
    caplog.set_level(logging.DEBUG, logger="hyperik_pin.cli")
    assert main(["run", str(PROTOTYPE), "--max-steps", "20", "--json", "--out", str(out)]) == 143
    gc.collect()
    assert ignored == []
    assert "Traceback" not in capsys.readouterr().err
    assert any("_writing" in r.getMessage() for r in caplog.records)
    assert not out.exists()


def test_bad_config_exits_2_and_writes_nothing(bad_config: Path, tmp_path: Path) -> None:
    out = tmp_path / "never"
    proc = hyperik("run", str(bad_config), "--out", str(out))
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert str(bad_config) in proc.stderr
    assert "obstacels" in proc.stderr and "did you mean 'obstacles'" in proc.stderr
    assert proc.stderr.startswith("hyperik: error: ")
    assert not out.exists()


def test_missing_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_unknown_method_exits_2_listing_methods(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "never"
    assert main(["run", str(PROTOTYPE), "--method", "exakt", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "exakt" in err
    for name in hk.available_solvers():
        assert name in err
    assert not out.exists()


def test_bad_arguments_exit_2() -> None:
    for argv in (["run"], ["run", str(PROTOTYPE), "--max-steps", "0"], ["frobnicate"], []):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2


def test_methods_lists_the_registry(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["methods"]) == 0
    assert capsys.readouterr().out.split() == list(hk.available_solvers())


# ------------------------------------------------------------------------ build-urdf
def test_build_urdf_writes_a_loadable_snake(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "snake7.urdf"
    argv = ["build-urdf", "--joints", "7", "--plane", "3d", "--link-length", "0.3", "--radius",
            "0.02", "--limits", "none", "1", "pi/4", "none", "0.5", "0.5", "0.5",
            "--base-rpy", "0", "0", "pi/2", "--name", "seven", "-o", str(path), "--quiet"]
    assert main(argv) == 0
    robot = hk.RobotModel.from_urdf(path)
    assert robot.nv == 7
    assert np.isinf(robot.upper[0]) and np.isinf(robot.upper[3])
    np.testing.assert_allclose(robot.upper[[1, 2, 4]], [1.0, math.pi / 4, 0.5])
    assert '<robot name="seven">' in path.read_text()


def test_build_urdf_reproduces_the_shipped_13_joint_model(tmp_path: Path) -> None:
    path = tmp_path / "snake13_planar.urdf"
    limit = repr(math.pi / 3)
    proc = hyperik("build-urdf", "--joints", "13", "--plane", "xz", "--limits", "none",
                   *[limit] * 12, "--name", "snake13_planar", "-o", str(path))
    assert proc.returncode == 0, proc.stderr
    assert path.read_bytes() == SHIPPED_13.read_bytes()


@pytest.mark.parametrize("argv", [
    ["--joints", "3", "--link-length", "-0.5"],
    ["--joints", "3", "--link-lengths", "0.5", "0.5"],
    ["--joints", "2", "--limits", "1.0", "-1.0"],
    ["--joints", "2", "--name", "bad name"],
])
def test_build_urdf_refuses_bad_arguments(argv: list[str], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "x.urdf"
    assert main(["build-urdf", *argv, "-o", str(path)]) == 2
    assert capsys.readouterr().err.startswith("hyperik: error: ")
    assert not path.exists()


def test_build_urdf_refuses_a_non_number() -> None:
    with pytest.raises(SystemExit) as info:
        main(["build-urdf", "--joints", "2", "--limit", "wide", "-o", "x.urdf"])
    assert info.value.code == 2


# ------------------------------------------------------------------------- plumbing
def test_console_script_points_at_main() -> None:
    from importlib.metadata import entry_points

    (script,) = [ep for ep in entry_points(group="console_scripts") if ep.name == "hyperik"]
    assert script.value == "hyperik_pin.cli:main"


def test_progress_bar_counts_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from hyperik_pin.cli import _progress_bar

    pytest.importorskip("tqdm")
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    with _progress_bar(True, "test") as progress:
        assert progress is not None
        for step in range(1, 11):
            progress(step, 10)
    with _progress_bar(False, "test") as progress:
        assert progress is None
