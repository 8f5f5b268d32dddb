"""meshcat scenes of a scenario: a live view on localhost and a self-contained offline replay.

The scene holds the robot (one capsule per link segment of :class:`~hyperik_pin.model.RobotModel`,
placed with the joint frames of Pinocchio), every obstacle drawn by kind (repulsive: opaque
red; attractive: translucent blue; entrance zones: translucent green; half-spaces: a large
thin slab on the solid side), the planned tip path, the moving target and, while an obstacle
is within its influence distance :math:`d_i`, the critical pair :math:`(p_0, p_{obs})` as a
dark segment (thesis §3.1.2).

Two ways to show it:

* :class:`LiveViewer` starts meshcat's server on 127.0.0.1, streams configurations to it and
  stops the server process in :meth:`LiveViewer.close` (meshcat's ``Visualizer`` has none).
* :func:`replay_html` / :func:`write_replay` record the scene and a decimated
  ``meshcat.animation.Animation`` with a :class:`SceneRecorder` -- a stand-in for meshcat's
  ``ViewerWindow`` that keeps the commands instead of sending them, so no server process
  is started -- and return one HTML file that embeds meshcat's viewer (three.js included):
  it plays offline, from disk, in any browser. ``replay.html#t=12.5`` opens it paused at
  t = 12.5 s of simulated time.

Planar robots (every link in the plane y = 0) are looked at along +y, x to the right and z
up, like the thesis's figures; other robots from an oblique direction. Links are drawn at
least ``extent / 250`` thick so that a 1 cm snake stays visible in a 5 m scene.

meshcat is an optional dependency (``pip install meshcat`` or the ``viz`` extra).
"""

from __future__ import annotations

import base64
import contextlib
import functools
import html as html_escape
import io
import logging
import math
import os
import re
import subprocess
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .atomic import write_text_atomic
from .exceptions import HyperIKError
from .kinematics import Kinematics
from .obstacles import DistanceEngine, Obstacle, ObstacleState
from .scenario import Scenario
from .simulation import RunResult
from .stack import FloatArray

if TYPE_CHECKING:
    import meshcat

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_FPS",
    "FramePose",
    "LiveViewer",
    "PoseSampler",
    "Replay",
    "ReplayFile",
    "SceneLayout",
    "SceneRecorder",
    "build_scene",
    "notebook_replay",
    "planned_path",
    "replay_html",
    "require_meshcat",
    "scene_layout",
    "show_pose",
    "write_replay",
]

#: Frames per second of simulated time in a replay (runs are decimated to about this rate).
DEFAULT_FPS = 25.0

#: Colours (0xRRGGBB) of the scene's parts.
COLORS: Mapping[str, int] = {
    "robot": 0xE8730C,
    "repulsive": 0xC0392B,
    "attractive": 0x2E86DE,
    "entrance_zone": 0x27AE60,
    "half_space": 0x7F8C8D,
    "path": 0x555555,
    "target": 0x8E44AD,
    "critical": 0x1B1B1B,
    "base": 0x34495E,
}

#: Vertical field of view of the camera [deg] (meshcat's is 75: strong perspective).
CAMERA_FOV_DEG = 20.0

#: Root of everything this module draws (its transform centres the scene for the camera).
ROOT = "hyperik"

_Y_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])  # R_x(+90 deg)


def require_meshcat() -> None:
    """Import meshcat, or raise HyperIKError with the install line when it is missing.

    meshcat 0.3 imports ``zmq.eventloop.ioloop``, which pyzmq >= 17 deprecates with a
    DeprecationWarning at import; that one warning is silenced here (every entry point of
    this module calls this function first, so the import happens here).
    """
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"zmq\.eventloop\.ioloop is deprecated",
                                    category=DeprecationWarning)
            import meshcat  # noqa: F401
    except ImportError as exc:
        raise HyperIKError("the 3D view needs meshcat: pip install meshcat "
                           "(or pip install 'hyperik-pin[viz]')") from exc


def _node_name(text: str) -> str:
    """A meshcat path element from a user name (no slashes, no spaces)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text) or "_"


# --------------------------------------------------------------------------- geometry
def planned_path(scenario: Scenario, samples: int = 400) -> FloatArray:
    """The tip trajectory as world points [m], shape (samples, 3); untracked axes are 0."""
    traj = scenario.trajectory
    ts = np.linspace(0.0, traj.duration, max(samples, 2))
    positions = traj.sample_many(ts).positions  # (m, d)
    out = np.zeros((ts.size, 3))
    out[:, list(scenario.pose_task.position_axes)] = positions
    return out


def _frame_along(a: FloatArray, b: FloatArray) -> FloatArray:
    """Homogeneous transform at the midpoint of [a, b] whose y axis points from a to b, (4, 4)."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    y = axis / length if length > 1e-12 else np.array([0.0, 1.0, 0.0])
    helper = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(y, helper)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    out = np.eye(4)
    out[:3, :3] = np.column_stack([x, y, z])
    out[:3, 3] = 0.5 * (a + b)
    return out


def _quaternions_xyzw(rotations: FloatArray) -> FloatArray:
    """Unit quaternions (x, y, z, w) of rotation matrices, shape (..., 3, 3) -> (..., 4)."""
    r = rotations
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # Each component from its own diagonal combination, sign fixed by the off-diagonals.
    w = 0.5 * np.sqrt(np.maximum(0.0, 1.0 + m00 + m11 + m22))
    x = 0.5 * np.sqrt(np.maximum(0.0, 1.0 + m00 - m11 - m22))
    y = 0.5 * np.sqrt(np.maximum(0.0, 1.0 - m00 + m11 - m22))
    z = 0.5 * np.sqrt(np.maximum(0.0, 1.0 - m00 - m11 + m22))
    x = np.copysign(x, r[..., 2, 1] - r[..., 1, 2])
    y = np.copysign(y, r[..., 0, 2] - r[..., 2, 0])
    z = np.copysign(z, r[..., 1, 0] - r[..., 0, 1])
    quat = np.stack([x, y, z, w], axis=-1)
    return quat / np.linalg.norm(quat, axis=-1, keepdims=True)


class FramePose(NamedTuple):
    """Everything the scene moves, at one configuration (L links, O obstacles).

    Attributes:
        link_transforms: World transform of each link's drawing frame (origin at the
            segment's midpoint, y along the segment), shape (L, 4, 4).
        segment_start, segment_end: Link segments [m], shape (L, 3).
        tip: Tip position [m], shape (3,).
        link_points, obstacle_points: Critical pair of each obstacle [m], shape (O, 3).
        clearance: Minimum clearance to each obstacle [m], shape (O,).
        active: Obstacles within their influence distance :math:`d_i`, shape (O,).
    """

    link_transforms: FloatArray
    segment_start: FloatArray
    segment_end: FloatArray
    tip: FloatArray
    link_points: FloatArray
    obstacle_points: FloatArray
    clearance: FloatArray
    active: np.ndarray


class PoseSampler:
    """Forward kinematics and critical pairs of a scenario's robot, one configuration at a time.

    Uses the library's own :class:`~hyperik_pin.Kinematics` and
    :class:`~hyperik_pin.obstacles.DistanceEngine`, so what is drawn is what the controller saw.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        robot = scenario.robot
        segs = robot.segments
        self.kinematics = Kinematics(robot)
        self.distances = DistanceEngine(scenario.obstacles, segs.radius)
        self._influence = np.array([o.influence_distance for o in scenario.obstacles])
        # Drawing frame of each link in its joint's frame, (L, 4, 4).
        self._local = np.array([_frame_along(a, b) for a, b in
                                zip(segs.start_local, segs.end_local, strict=True)])
        self.lengths = np.linalg.norm(segs.end_local - segs.start_local, axis=1)  # (L,)

    def pose(self, q: FloatArray) -> FramePose:
        """The pose at ``q`` [rad], shape (nv,)."""
        kin = self.kinematics
        kin.update(np.asarray(q, dtype=float))
        links = kin.segment_placements() @ self._local  # (L, 4, 4)
        state = ObstacleState.from_pairs(self.distances.compute(kin.segment_start,
                                                                kin.segment_end))
        active = state.clearance < self._influence
        return FramePose(links, kin.segment_start.copy(), kin.segment_end.copy(),
                         kin.tip_position.copy(), state.link_point, state.obstacle_point,
                         state.clearance, active)


class SceneLayout(NamedTuple):
    """Where the scene is and how it is looked at.

    Attributes:
        center: Centre of the scene's bounding box [m], shape (3,) (moved to the origin).
        half_size: Half sizes of that box [m], shape (3,).
        planar: All link points lie in the plane y = 0 (the view is then along +y).
        camera_distance: Distance from the camera to the centre [m].
        visual_radius: Radius the links are drawn with [m] (>= their collision radius).
    """

    center: FloatArray
    half_size: FloatArray
    planar: bool
    camera_distance: float
    visual_radius: float

    @property
    def extent(self) -> float:
        """The largest half size [m]."""
        return float(np.max(self.half_size))


def _obstacle_bounds(obs: Obstacle) -> FloatArray:
    """Corner points of a box containing a bounded obstacle, shape (k, 3) (k = 0: unbounded)."""
    if obs.kind == "half_space":
        return np.zeros((0, 3))
    r = obs.bounding_radius()
    pts = [obs.center - r, obs.center + r]
    for zone in obs.entrance_zones:
        pts += [zone.center - zone.radius, zone.center + zone.radius]
    return np.array(pts)


def scene_layout(scenario: Scenario, link_points: FloatArray) -> SceneLayout:
    """Bounding box of obstacles, planned path and ``link_points`` (m, 3), and a camera for it.

    The camera (vertical field of view :data:`CAMERA_FOV_DEG`) is placed so that the box
    fills about 90 % of a 4:3 view.
    """
    pts = [link_points.reshape(-1, 3), planned_path(scenario, 200)]
    pts += [_obstacle_bounds(o) for o in scenario.obstacles]
    allp = np.vstack(pts)
    # Half-spaces: their plane and a band of the solid side, under the scene's centre.
    centre, size = 0.5 * (allp.min(axis=0) + allp.max(axis=0)), float(np.ptp(allp, axis=0).max())
    for obs in scenario.obstacles:
        if obs.kind == "half_space":
            foot = centre - float(obs.normal @ (centre - obs.center)) * obs.normal
            allp = np.vstack([allp, foot, foot - 0.08 * size * obs.normal])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    center = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), 0.05)
    planar = bool(np.all(np.abs(link_points[..., 1]) < 1e-6))
    tan = math.tan(math.radians(0.5 * CAMERA_FOV_DEG))
    if planar:
        distance = max(half[2], half[0] * 3 / 4) / (0.92 * tan) + half[1]
    else:
        distance = float(np.linalg.norm(half)) / (0.92 * tan)
    radius = float(np.max(scenario.robot.segments.radius, initial=0.0))
    visual = max(radius, float(np.max(half)) * 2 / 250)
    return SceneLayout(center, half, planar, float(distance), visual)


# --------------------------------------------------------------------------- recording
class SceneRecorder:
    """A stand-in for meshcat's ``ViewerWindow`` that records commands instead of sending them.

    ``meshcat.Visualizer(window=SceneRecorder())`` draws as usual without starting a server
    process; :meth:`get_scene` (what ``Visualizer.static_html`` calls) returns one HTML page
    with meshcat's viewer and the recorded scene, its animation included. The scene tree is
    kept like meshcat's server keeps it (a later ``set_object`` on a path replaces the
    earlier one), and the commands are packed with single-precision floats (half the size;
    plenty for positions in metres).

    Args:
        title: Caption shown over the view (HTML-escaped).
    """

    def __init__(self, title: str = "") -> None:
        require_meshcat()
        from meshcat.servers.tree import SceneTree

        self.title = title
        self.tree = SceneTree()
        self.animation: bytes | None = None

    def send(self, command: Any) -> None:
        import umsgpack
        from meshcat.servers.tree import SceneTree, find_node

        data = command.lower()
        kind = data["type"]
        packed = umsgpack.packb(data, force_float_precision="single")
        path = [p for p in data["path"].split("/") if p]
        if kind == "set_animation":
            self.animation = packed
        elif kind == "set_object":
            node = find_node(self.tree, path)
            node.object, node.properties = packed, []
        elif kind == "set_transform":
            find_node(self.tree, path).transform = packed
        elif kind == "set_property":
            find_node(self.tree, path).properties.append(packed)
        elif kind == "delete":
            if not path:
                self.tree = SceneTree()
            else:
                find_node(self.tree, path[:-1]).pop(path[-1], None)
        else:  # capture_image and the like need a browser
            raise HyperIKError(f"a recorded scene cannot run meshcat's {kind!r} command")

    def commands(self) -> list[bytes]:
        """The packed commands that rebuild the scene, in order (animation last)."""
        from meshcat.servers.tree import walk

        out: list[bytes] = []
        for node in walk(self.tree):
            if node.object is not None:
                out.append(node.object)
            out += node.properties
            if node.transform is not None:
                out.append(node.transform)
        if self.animation is not None:
            out.append(self.animation)
        return out

    def get_scene(self) -> str:
        """One self-contained HTML page: meshcat's viewer, the scene and its animation."""
        import meshcat

        viewer_js = Path(meshcat.viewer_assets_path(), "dist", "main.min.js").read_text(
            encoding="utf-8")
        commands = ",\n".join(f'"{base64.b64encode(c).decode("ascii")}"' for c in self.commands())
        caption = html_escape.escape(self.title)
        return (_PAGE_HEAD.replace("@TITLE@", caption or "meshcat")
                + "<script>\n" + viewer_js + "\n</script>\n"
                + _PAGE_TAIL.replace("@CAPTION@", caption).replace("@COMMANDS@", commands))


_PAGE_HEAD = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>@TITLE@</title>
<style>
  body { margin: 0; overflow: hidden; font-family: sans-serif;
         background: linear-gradient(#ffffff, #dde4ec); }
  #meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; }
  #hyperik-caption { position: absolute; left: 8px; top: 6px; font-size: 13px; color: #222;
                     background: rgba(255, 255, 255, 0.75); padding: 3px 6px; border-radius: 3px;
                     pointer-events: none; }
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="hyperik-caption">@TITLE@ &mdash; t = <span id="hyperik-time">0.00</span> s</div>
"""

_PAGE_TAIL = r"""<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var hyperikCommands = [
@COMMANDS@
];
for (const text of hyperikCommands) {
  const raw = atob(text);
  const bytes = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) { bytes[i] = raw.charCodeAt(i); }
  viewer.handle_command_bytearray(bytes);
}
hyperikCommands = null;
// replay.html#t=12.5 shows the run paused at t = 12.5 s (simulated time).
function hyperikSeek() {
  const found = /(?:^#|&)t=([0-9]*\.?[0-9]+)/.exec(location.hash);
  if (found === null) { return; }
  const t = parseFloat(found[1]);
  viewer.animator.pause();
  viewer.animator.seek(t);
  viewer.animator.display_progress(Math.min(t, viewer.animator.duration));
}
hyperikSeek();
window.addEventListener("hashchange", hyperikSeek);
const hyperikTime = document.getElementById("hyperik-time");
function hyperikShowTime() {
  hyperikTime.textContent = viewer.animator.time.toFixed(2);
  requestAnimationFrame(hyperikShowTime);
}
hyperikShowTime();
</script>
</body>
</html>
"""


# ------------------------------------------------------------------------- the scene
@functools.cache
def _smooth_sphere_class() -> type:
    import meshcat.geometry as g

    class SmoothSphere(g.Sphere):  # type: ignore[misc]
        """meshcat's sphere with 48 segments around (its 20 look faceted at this size)."""

        def lower(self, object_data: Any) -> dict[str, Any]:
            data: dict[str, Any] = super().lower(object_data)
            data["widthSegments"], data["heightSegments"] = 48, 24
            return data

    return SmoothSphere


def _sphere(radius: float) -> Any:
    return _smooth_sphere_class()(radius)


def _material(color: int, opacity: float = 1.0, **extra: Any) -> Any:
    import meshcat.geometry as g

    if opacity < 1.0:
        extra.setdefault("depthWrite", False)
    return g.MeshPhongMaterial(color=color, opacity=opacity, **extra)


def _capsule(node: Any, length: float, radius: float, color: int, opacity: float = 1.0) -> None:
    """A capsule along the node's y axis, centred on its origin."""
    import meshcat.geometry as g
    import meshcat.transformations as tf

    material = _material(color, opacity)
    node["body"].set_object(g.Cylinder(max(length, 1e-6), radius), material)
    for name, sign in (("cap_a", -1.0), ("cap_b", 1.0)):
        node[name].set_object(g.Sphere(radius), material)
        node[name].set_transform(tf.translation_matrix([0.0, sign * 0.5 * length, 0.0]))


def _draw_obstacle(parent: Any, obs: Obstacle, layout: SceneLayout) -> None:
    import meshcat.geometry as g

    node = parent[_node_name(obs.name)]
    pose = np.eye(4)
    pose[:3, 3] = obs.center
    if obs.kind == "repulsive_sphere":
        node.set_object(_sphere(obs.radius), _material(COLORS["repulsive"]))
    elif obs.kind == "attractive_sphere":
        node.set_object(_sphere(obs.radius), _material(COLORS["attractive"], 0.16))
    elif obs.kind == "repulsive_box":
        pose[:3, :3] = obs.rotation
        node.set_object(g.Box(list(2.0 * obs.half_extents)), _material(COLORS["repulsive"]))
    elif obs.kind == "repulsive_capsule":
        pose[:3, :3] = obs.rotation
        pose = pose @ _Y_TO_Z
        _capsule(node, 2.0 * float(obs.half_extents[2]), obs.radius, COLORS["repulsive"])
    elif obs.kind == "half_space":
        # A slab on the solid side {x : n.(x - c) <= 0}, its free face on the plane, under
        # the scene centre. Seen edge-on in a planar view, it is shallow along y, so that
        # perspective does not show its underside over the scene.
        n = obs.normal
        view = np.array([0.0, 1.0, 0.0])
        across = view - float(view @ n) * n
        if not layout.planar or float(np.linalg.norm(across)) < 1e-6:
            across = _frame_along(np.zeros(3), n)[:3, 0]
        across /= np.linalg.norm(across)
        side = 6.0 * layout.extent
        thickness = 0.12 * layout.extent
        depth = 0.1 * layout.extent if layout.planar else side
        pose[:3, :3] = np.column_stack([np.cross(across, n), across, n])
        foot = layout.center - float(n @ (layout.center - obs.center)) * n
        pose[:3, 3] = foot - 0.5 * thickness * n
        node.set_object(g.Box([side, depth, thickness]), _material(COLORS["half_space"], 0.55))
    else:  # pragma: no cover - the kinds are validated by Obstacle
        raise HyperIKError(f"obstacle {obs.name!r}: no drawing for kind {obs.kind!r}")
    node.set_transform(pose)
    for k, zone in enumerate(obs.entrance_zones):
        zone_node = parent[f"{_node_name(obs.name)}_zone{k}"]
        zone_node.set_object(_sphere(zone.radius), _material(COLORS["entrance_zone"], 0.35))
        zone_pose = np.eye(4)
        zone_pose[:3, 3] = zone.center
        zone_node.set_transform(zone_pose)


def build_scene(vis: meshcat.Visualizer, scenario: Scenario, layout: SceneLayout, *,
                critical_points: bool = True) -> None:
    """Draw the scenario's static scene and the moving parts at rest under ``vis[ROOT]``.

    Also sets the camera, a light background, and hides meshcat's grid and axes (the
    scene's own base marker shows the world origin).
    """
    require_meshcat()
    import meshcat.geometry as g
    import meshcat.transformations as tf

    # No three.js background: the canvas is transparent over the page (white), which also
    # avoids meshcat's gradient texture (black in some WebGL implementations).
    vis["/Background"].set_property("visible", False)
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    # The camera orbits the world origin, so the scene is moved there.
    root = vis[ROOT]
    root.set_transform(tf.translation_matrix(-layout.center))
    direction = np.array([0.0, -1.0, 0.0]) if layout.planar else np.array([0.55, -1.0, 0.45])
    offset = layout.camera_distance * direction / np.linalg.norm(direction)
    # The camera sits in meshcat's y-up frame: (x, y, z) world -> (x, z, -y). A narrow
    # field of view from far away is nearly orthographic: spheres show their true size.
    camera = vis["/Cameras/default/rotated/<object>"]
    camera.set_property("fov", CAMERA_FOV_DEG)
    camera.set_property("far", 10.0 * layout.camera_distance)
    camera.set_property("position", [float(offset[0]), float(offset[2]), float(-offset[1])])

    for obs in scenario.obstacles:
        _draw_obstacle(root["obstacles"], obs, layout)

    path = planned_path(scenario).astype(np.float32)  # (m, 3)
    root["path"].set_object(g.Line(g.PointsGeometry(path.T),
                                   g.LineBasicMaterial(color=COLORS["path"])))
    r = layout.visual_radius
    root["base"].set_object(g.Box([6 * r, 6 * r, 6 * r]), _material(COLORS["base"]))
    root["target"].set_object(g.Sphere(2.2 * r), _material(COLORS["target"]))

    sampler_lengths = np.linalg.norm(scenario.robot.segments.end_local
                                     - scenario.robot.segments.start_local, axis=1)
    for link, length in enumerate(sampler_lengths):
        _capsule(root["robot"][f"link{link:02d}"], float(length), r, COLORS["robot"])
    if critical_points:
        for obs in scenario.obstacles:
            node = root["critical"][_node_name(obs.name)]
            node["segment"].set_object(g.Cylinder(1.0, 0.45 * r), _material(COLORS["critical"]))
            node.set_property("visible", False)


def _critical_frame(a: FloatArray, b: FloatArray) -> tuple[FloatArray, float]:
    """Drawing frame of the segment [a, b] (unit cylinder stretched along y) and its length."""
    return _frame_along(a, b), float(np.linalg.norm(b - a))


def show_pose(vis: meshcat.Visualizer, scenario: Scenario, pose: FramePose, target: FloatArray,
              *, critical_points: bool = True) -> None:
    """Move the robot, the target and the critical segments of a scene of :func:`build_scene`."""
    root = vis[ROOT]
    for link in range(pose.link_transforms.shape[0]):
        root["robot"][f"link{link:02d}"].set_transform(pose.link_transforms[link])
    target_pose = np.eye(4)
    target_pose[:3, 3] = target
    root["target"].set_transform(target_pose)
    if not critical_points:
        return
    for k, obs in enumerate(scenario.obstacles):
        node = root["critical"][_node_name(obs.name)]
        active = bool(pose.active[k])
        if active:
            frame, length = _critical_frame(pose.link_points[k], pose.obstacle_points[k])
            node.set_transform(frame @ np.diag([1.0, max(length, 1e-6), 1.0, 1.0]))
        node.set_property("visible", active)


# ---------------------------------------------------------------------------- replay
class _Frames(NamedTuple):
    rows: np.ndarray  # (F,) rows of the run (the last is T: the final state)
    times: FloatArray  # (F,) [s]
    q: FloatArray  # (F, n)
    targets: FloatArray  # (F, 3)


#: Arrays a replay needs besides those of :data:`hyperik_pin.plots.REQUIRED_ARRAYS`.
REPLAY_ARRAYS: tuple[str, ...] = ("dt", "ee_target", "q_final")


def _run_arrays(run: RunResult | Mapping[str, Any]) -> dict[str, np.ndarray]:
    from .plots import run_arrays

    arrays = run_arrays(run)
    missing = [k for k in REPLAY_ARRAYS if k not in arrays]
    if missing:
        raise HyperIKError(f"the run lacks the arrays {', '.join(missing)} needed for a replay")
    return arrays


def _check_run_matches(scenario: Scenario, arrays: Mapping[str, np.ndarray]) -> None:
    q = arrays["q"]
    if q.ndim != 2 or q.shape[1] != scenario.robot.nv:
        raise HyperIKError(f"the run has {q.shape[-1]} joints, scenario {scenario.name!r} has "
                           f"{scenario.robot.nv}: not a run of this scenario")
    names = [str(s) for s in arrays["obstacle_names"]]
    if names != [o.name for o in scenario.obstacles]:
        raise HyperIKError(f"the run's obstacles {names} are not those of scenario "
                           f"{scenario.name!r} ({[o.name for o in scenario.obstacles]})")


def _decimate(arrays: Mapping[str, np.ndarray], fps: float) -> tuple[_Frames, float]:
    """Frames about ``fps`` per simulated second, the final state included; the exact rate."""
    if not (math.isfinite(fps) and fps > 0):
        raise HyperIKError(f"fps must be > 0, got {fps!r}")
    t, q = np.asarray(arrays["t"], dtype=float), np.asarray(arrays["q"], dtype=float)
    if t.size == 0:
        raise HyperIKError("the run has no steps: nothing to replay")
    dt = float(arrays["dt"])
    stride = max(1, round(1.0 / (fps * dt)))
    index = np.arange(0, t.size, stride)
    # The last frame is the state after the last step (q_final), one step later.
    index = np.append(index, t.size)
    times = np.append(t[index[:-1]], t[-1] + dt)
    qs = np.vstack([q[index[:-1]], np.asarray(arrays["q_final"], dtype=float)[None]])
    targets = np.asarray(arrays["ee_target"], dtype=float)
    targets = np.vstack([targets[index[:-1]], targets[-1:]])
    return _Frames(index, times, qs, targets), 1.0 / (stride * dt)


def _animation(scenario: Scenario, poses: list[FramePose], frames: _Frames, fps: float,
               critical_points: bool) -> Any:
    """A meshcat Animation of the robot, the target and the critical segments."""
    from meshcat.animation import Animation, AnimationClip, AnimationTrack
    from meshcat.path import Path as MeshcatPath

    keys = [float(v) for v in frames.times * fps]  # key times in frames of the clip
    base = ("meshcat", ROOT)

    def clip(tracks: list[Any]) -> Any:
        return AnimationClip(tracks={t.name: t for t in tracks}, fps=fps)

    def rigid(frame_times: list[float], transforms: FloatArray) -> list[Any]:
        quats = _quaternions_xyzw(transforms[:, :3, :3])  # (F, 4)
        flip = np.cumprod(np.where(np.sum(quats[1:] * quats[:-1], axis=1) < 0, -1.0, 1.0))
        quats[1:] *= flip[:, None]  # continuous signs: no spin between frames
        return [AnimationTrack("position", "vector3", list(frame_times),
                               transforms[:, :3, 3].tolist()),
                AnimationTrack("quaternion", "quaternion", list(frame_times), quats.tolist())]

    clips: dict[Any, Any] = {}
    links = np.array([p.link_transforms for p in poses])  # (F, L, 4, 4)
    for link in range(links.shape[1]):
        clips[MeshcatPath((*base, "robot", f"link{link:02d}"))] = clip(rigid(keys, links[:, link]))
    target = np.tile(np.eye(4), (len(poses), 1, 1))
    target[:, :3, 3] = frames.targets
    clips[MeshcatPath((*base, "target"))] = clip(rigid(keys, target)[:1])
    if critical_points:
        active = np.array([p.active for p in poses])  # (F, O)
        for k, obs in enumerate(scenario.obstacles):
            on = np.flatnonzero(active[:, k])
            changes = np.flatnonzero(np.diff(active[:, k].astype(int))) + 1
            switch = np.concatenate([[0], changes])
            tracks = [AnimationTrack("visible", "bool", [keys[i] for i in switch],
                                     [bool(active[i, k]) for i in switch])]
            if on.size:
                pairs = [_critical_frame(poses[i].link_points[k], poses[i].obstacle_points[k])
                         for i in on]
                frames_on = np.array([p[0] for p in pairs])
                on_keys = [keys[i] for i in on]
                tracks += rigid(on_keys, frames_on)
                tracks.append(AnimationTrack("scale", "vector3", on_keys,
                                             [[1.0, max(p[1], 1e-6), 1.0] for p in pairs]))
            clips[MeshcatPath((*base, "critical", _node_name(obs.name)))] = clip(tracks)
    return Animation(clips=clips, default_framerate=fps)


class Replay(NamedTuple):
    """An offline replay: the HTML page, how many frames it holds and at what rate.

    Attributes:
        html: The self-contained page.
        frames: Number of animation frames.
        fps: Frames per simulated second.
        duration: Simulated time covered [s].
    """

    html: str
    frames: int
    fps: float
    duration: float


class ReplayFile(NamedTuple):
    """A replay written to disk: its path, size [bytes], frames and rate."""

    path: Path
    size_bytes: int
    frames: int
    fps: float


def replay_html(scenario: Scenario, run: RunResult | Mapping[str, Any], *,
                fps: float = DEFAULT_FPS, critical_points: bool = True) -> Replay:
    """A self-contained HTML page that plays ``run`` in ``scenario``'s scene, offline.

    Args:
        scenario: The scenario the run was made in (its robot and obstacles are drawn).
        run: A RunResult or the dict of :func:`~hyperik_pin.load_run`.
        fps: Frames per simulated second; the run's ticks are decimated to the nearest
            whole stride (dt = 0.01 s and 25 fps: every 4th tick).
        critical_points: Draw the critical pair of each obstacle within :math:`d_i`.

    Raises:
        HyperIKError: meshcat is missing, or the run does not belong to the scenario.
    """
    require_meshcat()
    import meshcat

    arrays = _run_arrays(run)
    _check_run_matches(scenario, arrays)
    frames, rate = _decimate(arrays, fps)
    sampler = PoseSampler(scenario)
    poses = [sampler.pose(q) for q in frames.q]
    points = np.concatenate([np.array([p.segment_start for p in poses]),
                             np.array([p.segment_end for p in poses])], axis=1)
    layout = scene_layout(scenario, points)
    title = f"{arrays['scenario'].item()} ({arrays['method'].item()})"
    recorder = SceneRecorder(title)
    vis = meshcat.Visualizer(window=recorder)
    build_scene(vis, scenario, layout, critical_points=critical_points)
    show_pose(vis, scenario, poses[0], frames.targets[0], critical_points=critical_points)
    vis.set_animation(_animation(scenario, poses, frames, rate, critical_points),
                      play=True, repetitions=1)
    duration = float(frames.times[-1] - frames.times[0])
    return Replay(vis.static_html(), len(poses), rate, duration)


def write_replay(scenario: Scenario, run: RunResult | Mapping[str, Any],
                 path: str | os.PathLike[str], *, fps: float = DEFAULT_FPS,
                 critical_points: bool = True) -> ReplayFile:
    """Write :func:`replay_html` to ``path`` atomically (temporary file, then ``os.replace``)."""
    replay = replay_html(scenario, run, fps=fps, critical_points=critical_points)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(replay.html, target)
    return ReplayFile(target, target.stat().st_size, replay.frames, replay.fps)


def notebook_replay(html: str, height: int = 480) -> Any:
    """The replay page inline in a notebook (an ``iframe`` with ``srcdoc``)."""
    from IPython.display import HTML

    escaped = html.replace("&", "&amp;").replace('"', "&quot;")
    return HTML(f'<div style="width: 100%; height: {int(height)}px"><iframe srcdoc="{escaped}" '
                'style="width: 100%; height: 100%; border: none"></iframe></div>')


# ------------------------------------------------------------------------------ live
class LiveViewer:
    """A meshcat server on 127.0.0.1 showing a scenario; :meth:`close` stops the server.

    Use as a context manager::

        with LiveViewer(scenario) as live:
            print(live.url)          # open it in a browser
            live.play(result)        # stream the run at the speed of simulated time

    Args:
        scenario: The scenario to draw.
        critical_points: Draw the critical pairs of active obstacles.
    """

    def __init__(self, scenario: Scenario, *, critical_points: bool = True) -> None:
        require_meshcat()
        import meshcat

        self.scenario = scenario
        self.critical_points = critical_points
        self.sampler = PoseSampler(scenario)
        start = self.sampler.pose(scenario.q0)
        self.layout = scene_layout(scenario, np.vstack([start.segment_start, start.segment_end]))
        # meshcat prints the URL on stdout; it is logged instead (stdout may carry JSON).
        with contextlib.redirect_stdout(io.StringIO()):
            self.vis = meshcat.Visualizer()  # its server binds 127.0.0.1
        self._closed = False
        logger.info("meshcat server at %s", self.url)
        build_scene(self.vis, scenario, self.layout, critical_points=critical_points)
        self.show(scenario.q0, 0.0)

    @property
    def url(self) -> str:
        """The page to open in a browser."""
        return str(self.vis.url())

    @property
    def server_process(self) -> Any:
        """meshcat's server process (``subprocess.Popen``)."""
        return self.vis.window.server_proc

    def show(self, q: FloatArray, t: float) -> None:
        """Show configuration ``q`` [rad] and the target at time ``t`` [s]."""
        target, _ = self.scenario.target(float(t))
        show_pose(self.vis, self.scenario, self.sampler.pose(q), target,
                  critical_points=self.critical_points)

    def play(self, run: RunResult | Mapping[str, Any], *, speed: float = 1.0,
             fps: float = DEFAULT_FPS) -> int:
        """Stream ``run`` frame by frame, paced by simulated time / ``speed``, then load it
        as an animation (so that a browser opened late can replay it). Returns the frames sent.
        """
        if not (math.isfinite(speed) and speed > 0):
            raise HyperIKError(f"speed must be a finite number > 0, got {speed!r}")
        arrays = _run_arrays(run)
        _check_run_matches(self.scenario, arrays)
        frames, rate = _decimate(arrays, fps)
        poses = []
        start = time.perf_counter()
        for k in range(frames.q.shape[0]):
            pose = self.sampler.pose(frames.q[k])
            poses.append(pose)
            delay = (frames.times[k] - frames.times[0]) / speed - (time.perf_counter() - start)
            if delay > 0:
                time.sleep(delay)
            show_pose(self.vis, self.scenario, pose, frames.targets[k],
                      critical_points=self.critical_points)
        self.vis.set_animation(_animation(self.scenario, poses, frames, rate,
                                          self.critical_points), play=False, repetitions=1)
        return len(poses)

    def close(self) -> None:
        """Stop the server process and close the connection to it (idempotent)."""
        if self._closed:
            return
        self._closed = True
        window = self.vis.window
        window.zmq_socket.close(linger=0)
        proc = window.server_proc
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - tornado ignores SIGTERM
                proc.kill()
                proc.wait()
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()
        logger.info("meshcat server stopped")

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
