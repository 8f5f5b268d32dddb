"""Tests of hyperik_pin.viz and hyperik_pin.snapshots: what is drawn is what was run.

The replay is rendered in headless Chromium (Debian's ``chromium``; ``.ci/run`` installs it)
at two virtual times: the canvas must show the robot, and the robot must have moved. Without
Chromium the test is skipped, except on CI (``CI`` set), where it fails.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin import viz
from hyperik_pin.cli import main
from hyperik_pin.snapshots import OBSTACLE_GID, ROBOT_GID, ZONE_GID, plot_snapshots, snapshot_times

pytest.importorskip("meshcat")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
TORUS = ROOT / "configs" / "torus13.yaml"
PROTOTYPE = ROOT / "configs" / "prototype5.yaml"
TORUS_STEPS = 300  # 3 s of simulated time: the snake uncoils toward the entrance


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def torus() -> hk.Scenario:
    return hk.load_scenario(TORUS)


@pytest.fixture(scope="module")
def torus_run(torus: hk.Scenario) -> hk.RunResult:
    return hk.run_scenario(torus, max_steps=TORUS_STEPS)


@pytest.fixture(scope="module")
def prototype() -> hk.Scenario:
    return hk.load_scenario(PROTOTYPE)


@pytest.fixture(scope="module")
def prototype_run(prototype: hk.Scenario) -> hk.RunResult:
    return hk.run_scenario(prototype, max_steps=100)


@pytest.fixture(scope="module")
def torus_replay(torus: hk.Scenario, torus_run: hk.RunResult,
                 tmp_path_factory: pytest.TempPathFactory) -> viz.ReplayFile:
    return viz.write_replay(torus, torus_run, tmp_path_factory.mktemp("replay") / "run.html")


def _commands(html: str) -> list[dict[str, Any]]:
    """The meshcat commands embedded in a replay page, decoded."""
    import umsgpack

    block = html[html.index("var hyperikCommands = ["):html.index("];", html.index(
        "var hyperikCommands = ["))]
    return [umsgpack.unpackb(base64.b64decode(b64)) for b64 in re.findall(r'"([A-Za-z0-9+/=]+)"',
                                                                          block)]


def _animation(html: str) -> dict[str, Any]:
    (anim,) = [c for c in _commands(html) if c["type"] == "set_animation"]
    return {a["path"]: a["clip"] for a in anim["animations"]}


# ------------------------------------------------------------------------- geometry
def test_quaternions_match_pinocchio() -> None:
    import pinocchio as pin

    rng = np.random.default_rng(3)
    rotations = np.array([pin.Quaternion(*rng.normal(size=4)).normalized().matrix()
                          for _ in range(50)] + [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]),
                                                 np.diag([-1.0, -1, 1]), np.eye(3)])
    quats = viz._quaternions_xyzw(rotations)
    for r, q in zip(rotations, quats, strict=True):
        expected = pin.Quaternion(r).coeffs()  # (x, y, z, w)
        assert min(np.abs(q - expected).max(), np.abs(q + expected).max()) < 1e-9


def test_drawn_links_are_the_controllers_segments(torus: hk.Scenario,
                                                  torus_run: hk.RunResult) -> None:
    sampler = viz.PoseSampler(torus)
    pose = sampler.pose(torus_run.q[-1])
    kin = hk.Kinematics(torus.robot)
    kin.update(torus_run.q[-1])
    half = 0.5 * sampler.lengths[:, None]
    y_axis = pose.link_transforms[:, :3, 1]
    origin = pose.link_transforms[:, :3, 3]
    np.testing.assert_allclose(origin - half * y_axis, kin.segment_start, atol=1e-12)
    np.testing.assert_allclose(origin + half * y_axis, kin.segment_end, atol=1e-12)
    rot = pose.link_transforms[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape),
                               atol=1e-12)
    # Critical pairs as the controller sees them: the run's clearances at that step.
    np.testing.assert_allclose(pose.clearance, torus_run.clearance[-1], atol=1e-9)


def test_layout_looks_at_the_x_z_plane(torus: hk.Scenario) -> None:
    pose = viz.PoseSampler(torus).pose(torus.q0)
    layout = viz.scene_layout(torus, np.vstack([pose.segment_start, pose.segment_end]))
    assert layout.planar
    outer = next(o for o in torus.obstacles if o.kind == "attractive_sphere")
    # The box holds the outer wall and the coiled start (around the drum at the origin).
    assert layout.center[2] - layout.half_size[2] <= -0.4
    assert layout.center[2] + layout.half_size[2] >= outer.center[2] + outer.radius - 1e-9
    assert layout.visual_radius >= torus.robot.segments.radius.max()


# --------------------------------------------------------------------------- replay
def test_recording_starts_no_server(torus: hk.Scenario, torus_run: hk.RunResult,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import meshcat.servers.zmqserver as server

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a replay must not start meshcat's server")

    monkeypatch.setattr(server, "start_zmq_server_as_subprocess", refuse)
    monkeypatch.setattr("meshcat.visualizer.start_zmq_server_as_subprocess", refuse)
    replay = viz.replay_html(torus, torus_run)
    assert replay.html.startswith("<!DOCTYPE html>")


def test_replay_is_self_contained_and_decimated(torus: hk.Scenario, torus_run: hk.RunResult,
                                                torus_replay: viz.ReplayFile) -> None:
    html = torus_replay.path.read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", html), "loads an external file"
    assert torus_replay.size_bytes == torus_replay.path.stat().st_size
    assert torus_replay.size_bytes < 1.5e6
    # dt = 0.01 s and 25 fps: every 4th tick, plus the final state.
    assert torus_replay.fps == pytest.approx(25.0)
    assert torus_replay.frames == len(range(0, TORUS_STEPS, 4)) + 1
    clips = _animation(html)
    links = [p for p in clips if "/robot/link" in p]
    assert len(links) == torus.robot.segments.count
    for path in [*links, "/meshcat/hyperik/target"]:
        clip = clips[path]
        assert clip["fps"] == pytest.approx(25.0)
        for track in clip["tracks"]:
            times = [k["time"] for k in track["keys"]]
            assert len(times) == torus_replay.frames
            assert np.all(np.diff(times) > 0)
    last = clips[links[-1]]["tracks"][0]["keys"][-1]
    assert last["time"] / 25.0 == pytest.approx(torus_run.t[-1] + torus_run.dt, abs=1e-4)


def test_replay_shows_critical_pairs_of_active_obstacles(torus: hk.Scenario,
                                                         torus_replay: viz.ReplayFile) -> None:
    clips = _animation(torus_replay.path.read_text(encoding="utf-8"))
    shown = {}
    for obs in torus.obstacles:
        clip = clips[f"/meshcat/hyperik/critical/{obs.name}"]
        visible = next(t for t in clip["tracks"] if t["name"] == ".visible")
        shown[obs.name] = any(k["value"] for k in visible["keys"])
    # The snake starts coiled on the drum, within its influence distance.
    assert shown["drum"]
    bare = viz.replay_html(torus, hk.run_scenario(torus, max_steps=8), critical_points=False)
    assert not [c for c in _commands(bare.html) if "/critical" in c["path"]]
    assert not [p for p in _animation(bare.html) if "/critical" in p]


def test_replay_refuses_a_run_of_another_scenario(prototype: hk.Scenario,
                                                  torus_run: hk.RunResult) -> None:
    with pytest.raises(hk.HyperIKError, match="not a run of this scenario"):
        viz.replay_html(prototype, torus_run)


# -------------------------------------------------------------------------- Chromium
def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _screenshot(browser: str, url: str, out: Path, virtual_ms: int) -> np.ndarray:
    from matplotlib.image import imread

    with tempfile.TemporaryDirectory() as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--no-first-run", f"--user-data-dir={profile}", f"--screenshot={out}",
               "--window-size=800,600", f"--virtual-time-budget={virtual_ms}", url]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)
    assert proc.returncode == 0 and out.is_file(), proc.stderr[-2000:]
    image = imread(out)  # (H, W, 3 or 4) floats in [0, 1]
    return np.asarray(np.round(image[..., :3] * 255), dtype=np.int16)


def _robot_mask(image: np.ndarray) -> np.ndarray:
    """Pixels of the robot's orange (0xE8730C, shaded): red >> green >> blue."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 120) & (r - g > 50) & (g - b > 35)


def test_replay_renders_and_moves_in_chromium(torus_replay: viz.ReplayFile,
                                              tmp_path: Path) -> None:
    browser = _chromium()
    if browser is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed on CI (.ci/run installs it)")
        pytest.skip("chromium is not installed (apt-get install chromium): no render test")
    # The page's clock runs on the machine's time while the page loads, so the instants
    # are chosen with the page's #t= (paused at t); the virtual time lets it render.
    page = torus_replay.path.as_uri()
    early = _screenshot(browser, f"{page}#t=0.2", tmp_path / "early.png", 1000)
    late = _screenshot(browser, f"{page}#t=2.8", tmp_path / "late.png", 1000)
    for image in (early, late):
        assert image.shape[:2] == (600, 800)
        colours = np.unique(image.reshape(-1, 3), axis=0).shape[0]
        assert colours > 200, f"only {colours} colours: blank canvas?"
        assert _robot_mask(image).sum() > 800, "the robot is not on the canvas"
        # The obstacles (red) are drawn too.
        red = (image[..., 0] > 120) & (image[..., 0] - image[..., 1] > 80) & \
            (np.abs(image[..., 1] - image[..., 2]) < 40)
        assert red.sum() > 5000
    moved = np.sum(_robot_mask(early) ^ _robot_mask(late))
    assert moved > 500, f"the robot did not move between the two frames ({moved} pixels)"


# ------------------------------------------------------------------------------ live
def test_live_viewer_streams_and_stops_its_server(prototype: hk.Scenario,
                                                  prototype_run: hk.RunResult,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with viz.LiveViewer(prototype) as live:
        assert live.url.startswith("http://127.0.0.1:")
        process = live.server_process
        assert process.poll() is None
        frames = live.play(prototype_run, speed=1000.0)
        assert frames == len(range(0, 100, 4)) + 1
        scene = live.vis.static_html()  # the server holds the streamed scene
        assert "MeshCat" in scene
    assert process.poll() is not None, "the meshcat server is still running"
    live.close()  # idempotent
    assert capsys.readouterr().out == "", "meshcat's URL message must not reach stdout"


# ------------------------------------------------------------------------- snapshots
def test_snapshot_strip_draws_robot_and_obstacles(torus: hk.Scenario,
                                                  torus_run: hk.RunResult) -> None:
    fig = plot_snapshots(torus, torus_run)
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
    assert len(panels) == 6
    robots = [line for ax in panels for line in ax.get_lines() if line.get_gid() == ROBOT_GID]
    assert len(robots) == 6
    times = snapshot_times(torus_run)
    np.testing.assert_allclose(times[[0, -1]], [0.0, torus_run.t[-1] + torus_run.dt])
    zones = sum(len(o.entrance_zones) for o in torus.obstacles)
    for ax in panels:
        gids = [p.get_gid() or "" for p in ax.patches]
        assert sorted(g for g in gids if g.startswith(OBSTACLE_GID)) == sorted(
            f"{OBSTACLE_GID}{o.name}" for o in torus.obstacles)
        assert sum(g.startswith(ZONE_GID) for g in gids) == zones == 1
    # Each polyline is the robot at that instant: 2 points per link, the base first.
    kin = hk.Kinematics(torus.robot)
    kin.update(torus.q0)
    first = np.asarray(robots[0].get_xydata())
    assert first.shape == (2 * torus.robot.segments.count, 2)
    np.testing.assert_allclose(first[1::2], kin.segment_end[:, [0, 2]], atol=1e-12)
    assert not np.allclose(robots[0].get_xydata(), robots[-1].get_xydata())


def test_snapshot_strip_at_chosen_instants(prototype: hk.Scenario,
                                           prototype_run: hk.RunResult) -> None:
    fig = plot_snapshots(prototype, prototype_run, times=[0.0, 0.5], columns=1)
    panels = [ax for ax in fig.axes if ax.axison]
    assert [ax.get_title() for ax in panels] == ["t = 0.0 s", "t = 0.5 s"]
    for ax in panels:
        gids = [p.get_gid() for p in ax.patches]
        assert gids.count(f"{OBSTACLE_GID}ceiling") == 1  # the half-space, shaded
        assert gids.count(f"{OBSTACLE_GID}obstacle") == 1
    with pytest.raises(hk.HyperIKError, match="outside the run"):
        plot_snapshots(prototype, prototype_run, times=[5.0])


# ------------------------------------------------------------------------------- CLI
def test_cli_replay_and_run_replay(prototype_run: hk.RunResult, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    run_file = prototype_run.save(tmp_path / "run.npz")
    out = tmp_path / "replay.html"
    assert main(["replay", str(run_file), "-o", str(out), "--config", str(PROTOTYPE)]) == 0
    assert out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert "26 frames at 25 fps" in capsys.readouterr().out
    assert main(["replay", str(run_file), "-o", str(out), "--config", str(TORUS)]) == 2
    assert "not a run of this scenario" in capsys.readouterr().err

    html = tmp_path / "sub" / "run.html"
    assert main(["run", str(PROTOTYPE), "--max-steps", "20", "--replay", str(html), "--json"]) == 0
    json.loads(capsys.readouterr().out)  # stdout: exactly the JSON document
    assert len(_animation(html.read_text(encoding="utf-8"))) > 0


def test_cli_run_live_stops_the_server(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(PROTOTYPE), "--max-steps", "20", "--live", "--json"]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)
    found = re.search(r"live view at http://127\.0\.0\.1:(\d+)/static/", captured.err)
    assert found, captured.err
    with pytest.raises(ConnectionRefusedError), socket.create_connection(
            ("127.0.0.1", int(found.group(1))), timeout=2.0):
        pass  # the server is gone
