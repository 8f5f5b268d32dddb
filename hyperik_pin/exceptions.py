"""Exceptions of hyperik_pin: one root, specific subclasses that carry context."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class HyperIKError(Exception):
    """Root of every error raised by hyperik_pin on purpose."""


class ConfigError(HyperIKError):
    """A scenario file, or a value given in place of one, is invalid.

    Attributes:
        path: File the value came from (``"<python>"`` when built in code).
        key: Dotted key of the offending value, e.g. ``obstacles[2].radius``.
        reason: What is wrong and what would be valid.
    """

    def __init__(self, path: str, key: str, reason: str) -> None:
        self.path = path
        self.key = key
        self.reason = reason
        super().__init__(f"{path}: {key}: {reason}")


class UnknownKeyError(ConfigError):
    """A key that the schema does not know, with the nearest valid one."""

    def __init__(self, path: str, key: str, valid: Iterable[str],
                 required: str | None = None) -> None:
        """``required``: the key is a misspelling of this required key, which is missing
        (``valid`` then holds it alone, and the message says it is required rather than
        listing it as the only valid key)."""
        valid = sorted(valid)
        leaf = key.rsplit(".", 1)[-1]
        near = difflib.get_close_matches(leaf, valid, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        rest = (f"{required!r} is required here and missing" if required is not None
                else f"valid keys: {', '.join(valid)}")
        super().__init__(path, key, f"unknown key{hint}; {rest}")


class ModelError(HyperIKError):
    """A robot model cannot be built: missing URDF, missing frame, bad limits."""


class XacroError(ModelError):
    """A xacro template failed to render (bad argument, untrusted template)."""


class ObstacleError(HyperIKError):
    """An obstacle definition is impossible (negative radius, d_m >= d_i, ...)."""


class StartStateError(HyperIKError):
    """The start state is unusable: outside the joint limits or inside an obstacle."""


class TargetError(HyperIKError):
    """A target is unusable (non-finite, wrong shape, or out of reach)."""


class VelocityError(HyperIKError):
    """A joint velocity handed to the controller is unusable (wrong shape, not finite)."""


class SolverError(HyperIKError):
    """A solver failed or was asked for something it cannot do."""


class UnknownSolverError(SolverError):
    """No solver of that name is registered."""

    def __init__(self, name: str, valid: Iterable[str]) -> None:
        self.name = name
        self.valid = sorted(valid)
        super().__init__(f"unknown method {name!r}; valid methods: {', '.join(self.valid)}")


class BackendNotInstalledError(SolverError):
    """A QP backend is known but its package is not installed."""

    def __init__(self, backend: str, pip_line: str) -> None:
        self.backend = backend
        super().__init__(f"QP backend {backend!r} is not installed; install it with: {pip_line}")


class UnknownBackendError(SolverError):
    """No QP backend of that name exists."""

    def __init__(self, backend: str, valid: str | Iterable[str]) -> None:
        """``valid``: the valid names, or their description as
        :func:`hyperik_pin.solvers.qp_backends.describe_backends` words it (the installed
        ones first)."""
        self.backend = backend
        text = valid if isinstance(valid, str) else ", ".join(sorted(valid))
        super().__init__(f"unknown QP backend {backend!r}; valid backends: {text}")
