"""Snake robots as URDF: the xacro template, its arguments, rendering, caching.

A snake is described by a :class:`SnakeSpec` (joint count, link lengths [m], radius [m],
joint limits [rad], base rotation [rad]) and rendered from ``xacro/snake.urdf.xacro`` with
the PyPI ``xacro`` package (no ROS). The URDF follows SPEC §2: in the zero configuration
the snake is stretched along +x from the origin and a positive joint angle turns the next
link from +x toward +z (a rotation about -y). For a planar snake the tip is therefore at

.. math::

    x = \\sum_k L_k \\cos\\theta_k, \\quad z = \\sum_k L_k \\sin\\theta_k,
    \\quad \\theta_k = \\sum_{j \\le k} q_j .

Every joint is ``revolute`` (Pinocchio makes ``continuous`` joints 2-dimensional); an
unlimited joint is written with the limits ``[-1e6, 1e6]`` and any ``|limit| >= 1e5``
(:data:`UNLIMITED_THRESHOLD`) read back from a URDF means "unlimited".

xacro evaluates Python expressions found in the template, so only templates under
:data:`TEMPLATE_DIR` are rendered unless the caller passes ``trusted=True``. xacro keeps
its state in module globals, so rendering is serialised by a lock.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import io
import json
import logging
import math
import numbers
import os
import re
import threading
import xml.dom.minidom
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Literal, cast

from hyperik_pin.atomic import write_text_atomic
from hyperik_pin.exceptions import XacroError

__all__ = [
    "SHIPPED_MODELS",
    "SHIPPED_MODELS_DIR",
    "SNAKE_TEMPLATE",
    "TEMPLATE_DIR",
    "UNLIMITED",
    "UNLIMITED_THRESHOLD",
    "SnakeSpec",
    "default_cache_dir",
    "render_shipped_models",
    "render_snake_urdf",
    "render_xacro",
    "snake_urdf_path",
    "write_urdf",
]

logger = logging.getLogger(__name__)

#: Folder of the xacro templates shipped with the repository. It lies next to the package,
#: not inside it, so it is found only when the package is installed editable
#: (``pip install -e .``) or run from a checkout.
TEMPLATE_DIR: Path = Path(__file__).resolve().parents[1] / "xacro"

#: The snake template rendered by :func:`render_snake_urdf`.
SNAKE_TEMPLATE: Path = TEMPLATE_DIR / "snake.urdf.xacro"

#: Folder of the pre-rendered URDF files kept in the repository (see :data:`SHIPPED_MODELS`).
SHIPPED_MODELS_DIR: Path = Path(__file__).resolve().parents[1] / "models" / "urdf"

#: Bound [rad] written for a joint without limit: the joint spans ``[-UNLIMITED, UNLIMITED]``.
UNLIMITED: float = 1e6

#: A limit read from a URDF with ``|limit| >= UNLIMITED_THRESHOLD`` [rad] means "unlimited".
UNLIMITED_THRESHOLD: float = 1e5

Plane = Literal["xz", "3d"]
_PLANES: tuple[str, ...] = ("xz", "3d")
_NAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*")
# Bump when the post-processing of xacro's output changes, to invalidate cached files.
_RENDER_FORMAT = 1
_XACRO_LOCK = threading.Lock()


def _finite_float(value: object, argument: str, expected: str) -> float:
    """Return ``value`` as a Python float, or raise XacroError naming ``argument``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise XacroError(f"{argument}: expected {expected}, got {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise XacroError(f"{argument}: expected {expected}, got {value!r}")
    return result


def _check_joints(joints: object) -> int:
    """Return ``joints`` as an int >= 1, or raise XacroError."""
    if isinstance(joints, bool) or not isinstance(joints, numbers.Integral) or int(joints) < 1:
        raise XacroError(f"joints: expected an integer >= 1, got {joints!r}")
    return int(joints)


def _as_tuple(values: object, argument: str) -> tuple[object, ...]:
    """Return a sequence (list, tuple, 1-D array) as a tuple, or raise XacroError."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise XacroError(f"{argument}: expected a sequence, got {values!r}")
    return tuple(values)


@dataclass(frozen=True, kw_only=True)
class SnakeSpec:
    """Arguments of the snake template, validated.

    Attributes:
        joints: Number N >= 1 of revolute joints (and of links).
        plane: ``"xz"``: every joint turns about -y, the snake stays in the x-z plane;
            ``"3d"``: odd joints (1, 3, ...) pitch about -y, even joints yaw about +z.
        link_lengths: Length L_k > 0 [m] of each link, shape (N,).
        link_radius: Radius r >= 0 [m] of every link's cylinder.
        limits: Per joint, ``None`` (unlimited) or L > 0 meaning ``[-L, L]`` [rad], shape (N,).
        base_rpy: Fixed roll, pitch, yaw [rad] of joint 1 with respect to ``base_link``.
        name: Robot name written in the URDF (letters, digits, ``_``, ``.``, ``-``).

    Raises:
        XacroError: An argument is invalid; the message names it and what would be valid.
    """

    joints: int
    plane: Plane = "xz"
    link_lengths: tuple[float, ...]
    link_radius: float = 0.01
    limits: tuple[float | None, ...]
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "snake"

    def __post_init__(self) -> None:
        joints = _check_joints(self.joints)
        if self.plane not in _PLANES:
            raise XacroError(f"plane: expected one of {', '.join(_PLANES)}, got {self.plane!r}")

        lengths = _as_tuple(self.link_lengths, "link_lengths")
        if len(lengths) != joints:
            raise XacroError(f"link_lengths: expected {joints} values (one per joint), got {len(lengths)}")
        link_lengths = tuple(
            _finite_float(length, f"link_lengths[{k}]", "a finite length > 0 [m]")
            for k, length in enumerate(lengths)
        )
        for k, length in enumerate(link_lengths):
            if length <= 0.0:
                raise XacroError(f"link_lengths[{k}]: expected a finite length > 0 [m], got {length!r}")

        radius = _finite_float(self.link_radius, "link_radius", "a finite radius >= 0 [m]")
        if radius < 0.0:
            raise XacroError(f"link_radius: expected a finite radius >= 0 [m], got {radius!r}")

        raw_limits = _as_tuple(self.limits, "limits")
        if len(raw_limits) != joints:
            raise XacroError(
                f"limits: expected {joints} values (one per joint, None for unlimited), got {len(raw_limits)}"
            )
        limits: list[float | None] = []
        for k, limit in enumerate(raw_limits):
            expected = "None (unlimited) or a finite limit L > 0 [rad] meaning [-L, L]"
            if limit is None:
                limits.append(None)
                continue
            value = _finite_float(limit, f"limits[{k}]", expected)
            if value <= 0.0:
                raise XacroError(f"limits[{k}]: expected {expected}, got {value!r}")
            limits.append(value)

        rpy = _as_tuple(self.base_rpy, "base_rpy")
        if len(rpy) != 3:
            raise XacroError(f"base_rpy: expected 3 finite angles (roll, pitch, yaw) [rad], got {len(rpy)}")
        base_rpy = tuple(_finite_float(a, f"base_rpy[{k}]", "a finite angle [rad]") for k, a in enumerate(rpy))

        if not isinstance(self.name, str) or _NAME_PATTERN.fullmatch(self.name) is None:
            raise XacroError(
                f"name: expected a non-empty name of letters, digits, '_', '.', '-' "
                f"not starting with a digit, '.' or '-', got {self.name!r}"
            )

        # Store canonical Python types: repr() of numpy scalars is not a number in numpy 2.
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "link_lengths", link_lengths)
        object.__setattr__(self, "link_radius", radius)
        object.__setattr__(self, "limits", tuple(limits))
        object.__setattr__(self, "base_rpy", cast("tuple[float, float, float]", base_rpy))

    @classmethod
    def uniform(
        cls,
        joints: int,
        link_length: float = 0.5,
        limit: float | Sequence[float | None] | None = None,
        plane: Plane = "xz",
        link_radius: float = 0.01,
        base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
        name: str = "snake",
    ) -> SnakeSpec:
        """A snake of ``joints`` equal links.

        Args:
            joints: Number N >= 1 of joints.
            link_length: Length [m] of every link.
            limit: ``None`` (every joint unlimited), one limit L [rad] for every joint, or a
                sequence of N entries (``None`` or L).
            plane: ``"xz"`` or ``"3d"`` (see :class:`SnakeSpec`).
            link_radius: Radius [m] of every link.
            base_rpy: Fixed roll, pitch, yaw [rad] of the base.
            name: Robot name.

        Raises:
            XacroError: An argument is invalid.
        """
        n = _check_joints(joints)
        limits: tuple[object, ...]
        if limit is None or isinstance(limit, numbers.Real):
            limits = (limit,) * n
        else:
            limits = _as_tuple(limit, "limit")
        return cls(
            joints=n,
            plane=plane,
            link_lengths=(link_length,) * n,
            link_radius=link_radius,
            limits=cast("tuple[float | None, ...]", limits),  # validated by __post_init__
            base_rpy=base_rpy,
            name=name,
        )

    @property
    def total_length(self) -> float:
        """Sum of the link lengths [m]: the reach of the stretched snake."""
        return math.fsum(self.link_lengths)

    def xacro_mappings(self) -> dict[str, str]:
        """The template arguments as xacro mappings (strings; floats by ``repr``, exact)."""
        return {
            "name": self.name,
            "joints": str(self.joints),
            "plane": self.plane,
            "link_lengths": " ".join(repr(length) for length in self.link_lengths),
            "link_radius": repr(self.link_radius),
            "limits": " ".join("none" if limit is None else repr(limit) for limit in self.limits),
            "base_rpy": " ".join(repr(angle) for angle in self.base_rpy),
        }


def _is_under(path: Path, directory: Path) -> bool:
    """True when the resolved ``path`` lies inside the resolved ``directory``."""
    return path.resolve().is_relative_to(directory.resolve())


def _replace_banner(doc: xml.dom.minidom.Document, source: str, mappings: Mapping[str, str]) -> None:
    """Replace xacro's banner (it holds an absolute path) by one naming ``source``.

    Every comment before the root element is removed, then one comment is inserted that
    names the template and the arguments, so the output depends on nothing but them.
    """
    for node in list(doc.childNodes):
        if node is doc.documentElement:
            break
        if node.nodeType == node.COMMENT_NODE:
            doc.removeChild(node)
    arguments = " ".join(f"{key}={value!r}" for key, value in sorted(mappings.items()))
    text = f" Generated by hyperik_pin.urdf from {source} with {arguments or 'no arguments'}; do not edit. "
    # "--" may not appear inside an XML comment (xacro does the same for its banner).
    doc.insertBefore(doc.createComment(re.sub(r"-{2,}", "-", text)), doc.documentElement)


def render_xacro(path: str | os.PathLike[str], mappings: Mapping[str, str], *, trusted: bool = False) -> str:
    """Render a xacro file to URDF text.

    Args:
        path: The xacro file.
        mappings: Values of its ``xacro:arg`` arguments (strings); missing ones take the
            template's default.
        trusted: xacro evaluates the Python expressions in ``${...}``, so a file outside
            :data:`TEMPLATE_DIR` is rendered only when the caller vouches for it.

    Returns:
        The URDF, pretty-printed with two-space indent, deterministic for given inputs.

    Raises:
        XacroError: The file is missing, is untrusted, or fails to render (the message
            names the file, the arguments and xacro's reason).
    """
    file = Path(path).expanduser().absolute()
    if not file.is_file():
        raise XacroError(f"xacro file not found: {file}")
    inside = _is_under(file, TEMPLATE_DIR)
    if not inside and not trusted:
        raise XacroError(
            f"refusing to render {file}: xacro evaluates the Python expressions it contains, and only "
            f"templates under {TEMPLATE_DIR} are trusted; pass trusted=True if you trust this file"
        )
    arguments = {str(key): str(value) for key, value in mappings.items()}
    # process_file stores the mapping and adds the defaults to it: give it a copy.
    xacro_args = dict(arguments)
    captured = io.StringIO()
    # Imported by name: the repository's own xacro/ folder (the templates) would otherwise
    # shadow the package for mypy, which sees it as a namespace package.
    xacro = importlib.import_module("xacro")

    with _XACRO_LOCK:
        try:
            # xacro reports warnings with print(file=sys.stderr); they go to the log instead.
            with contextlib.redirect_stderr(captured):
                doc = xacro.process_file(str(file), mappings=xacro_args)
        except Exception as error:  # xacro raises XacroException, ExpatError, ...
            reason = str(error).strip() or repr(error)
            raise XacroError(f"xacro failed on {file} with arguments {_brief(arguments)}: "
                             f"{reason}") from error
        finally:
            for line in captured.getvalue().splitlines():
                if line.strip():
                    logger.warning("xacro (%s): %s", file.name, line)
    source = file.resolve().relative_to(TEMPLATE_DIR.resolve()).as_posix() if inside else file.name
    _replace_banner(doc, source, arguments)
    text: str = doc.toprettyxml(indent="  ")
    logger.debug("rendered %s with %s (%d characters)", file, arguments, len(text))
    return text


def _brief(arguments: Mapping[str, str], width: int = 60) -> str:
    """``arguments`` for a message, each value cut to about ``width`` characters (a
    500-joint snake's lengths and limits run to thousands)."""
    def cut(value: str) -> str:
        if len(value) <= width:
            return repr(value)
        return f"{value[:width]!r}... ({len(value.split())} tokens)"

    return "{" + ", ".join(f"{key!r}: {cut(value)}" for key, value in arguments.items()) + "}"


def render_snake_urdf(spec: SnakeSpec) -> str:
    """Render the snake template :data:`SNAKE_TEMPLATE` for ``spec``.

    Returns:
        URDF text with links ``base_link, link_1..link_N, tip``, revolute joints
        ``joint_1..joint_N`` and the fixed ``tip_joint``; byte-identical for equal specs.

    Raises:
        XacroError: The template is missing or fails to render.
    """
    return render_xacro(SNAKE_TEMPLATE, spec.xacro_mappings())


def write_urdf(text: str, path: str | os.PathLike[str]) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8), creating the parent folders.

    The text goes to a temporary file in the same folder, which then replaces ``path``
    (``os.replace``), so a reader sees either the old file or the whole new one.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(text, target)


def default_cache_dir() -> Path:
    """The URDF cache folder: ``$HYPERIK_CACHE`` if set, else ``~/.cache/hyperik_pin``."""
    configured = os.environ.get("HYPERIK_CACHE")
    return Path(configured).expanduser() if configured else Path.home() / ".cache" / "hyperik_pin"


def _cache_key(spec: SnakeSpec) -> str:
    """sha256 (hex) of the template text, the arguments, the xacro version and our format."""
    digest = hashlib.sha256()
    try:
        digest.update(SNAKE_TEMPLATE.read_bytes())
    except OSError as error:
        raise XacroError(f"cannot read the snake template {SNAKE_TEMPLATE}: {error}") from error
    header = {"mappings": spec.xacro_mappings(), "xacro": metadata.version("xacro"), "format": _RENDER_FORMAT}
    digest.update(b"\0")
    digest.update(json.dumps(header, sort_keys=True).encode("utf-8"))
    return digest.hexdigest()


def snake_urdf_path(spec: SnakeSpec, cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """Path of the URDF of ``spec``, rendered on first use and cached.

    The file name is ``<name>-<sha256[:16]>.urdf`` where the hash covers the template text
    and the arguments, so editing the template or changing any argument renders anew.

    Args:
        spec: The snake.
        cache_dir: Cache folder; default :func:`default_cache_dir`.

    Returns:
        Path of the cached URDF file (it exists).

    Raises:
        XacroError: Rendering failed.
    """
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    path = folder / f"{spec.name}-{_cache_key(spec)[:16]}.urdf"
    if path.is_file():
        logger.debug("URDF cache hit: %s", path)
        return path
    write_urdf(render_snake_urdf(spec), path)
    logger.info("rendered %s into the cache: %s", spec.name, path)
    return path


#: The URDF files kept in ``models/urdf/`` (file name -> spec). The torus robot of the thesis
#: (joint 1 unlimited, the others within ±pi/3) and the five-joint prototype.
SHIPPED_MODELS: dict[str, SnakeSpec] = {
    "snake13_planar.urdf": SnakeSpec(
        joints=13,
        plane="xz",
        link_lengths=(0.5,) * 13,
        link_radius=0.01,
        limits=(None,) + (math.pi / 3,) * 12,
        name="snake13_planar",
    ),
    "snake5_planar.urdf": SnakeSpec(
        joints=5,
        plane="xz",
        link_lengths=(0.5,) * 5,
        link_radius=0.01,
        limits=(0.9, 1.3, 0.95, 1.1, 1.3),
        name="snake5_planar",
    ),
}


def render_shipped_models(directory: str | os.PathLike[str] = SHIPPED_MODELS_DIR) -> list[Path]:
    """Render every entry of :data:`SHIPPED_MODELS` into ``directory``.

    Returns:
        The written paths, in the order of :data:`SHIPPED_MODELS`.
    """
    folder = Path(directory)
    written = []
    for file_name, spec in SHIPPED_MODELS.items():
        path = folder / file_name
        write_urdf(render_snake_urdf(spec), path)
        logger.info("wrote %s", path)
        written.append(path)
    return written
