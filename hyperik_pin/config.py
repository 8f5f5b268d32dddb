"""Reading scenario files: safe YAML, strict keys, typed values, errors that name the key.

Every problem raises :class:`~hyperik_pin.exceptions.ConfigError` with the file, the
dotted key and what would be valid. Numbers may be written as short expressions in
``pi`` (``"-pi/3.5"``), evaluated by a whitelist of arithmetic nodes, never ``eval``.
"""

from __future__ import annotations

import ast
import builtins
import difflib
import math
import operator
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import ConfigError, UnknownKeyError

_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_NAMES = {"pi": math.pi, "tau": math.tau, "e": math.e}


def load_yaml(path: Path) -> Any:
    """Parse a YAML file with the safe loader; syntax errors become ConfigError."""
    import yaml

    if not path.is_file():
        raise ConfigError(str(path), "<file>", "file not found")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
        raise ConfigError(str(path), "<yaml>", f"YAML syntax error at {where}: "
                          f"{getattr(exc, 'problem', exc)}") from None


def _eval_node(node: ast.AST) -> float:
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float) \
            and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id in _NAMES:
        return _NAMES[node.id]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        value = _eval_node(node.operand)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        return float(_BINARY[type(node.op)](_eval_node(node.left), _eval_node(node.right)))
    raise ValueError("only numbers, pi, tau, e and + - * / ** are allowed")


class Reader:
    """Walks one mapping of a config file, tracking the dotted key for messages."""

    def __init__(self, path: str, data: Any, key: str = "") -> None:
        self.path = path
        self.key = key
        if not isinstance(data, Mapping):
            raise ConfigError(path, key or "<root>",
                              f"expected a mapping, got {type(data).__name__}")
        self.data: Mapping[str, Any] = data
        self.used: set[str] = set()

    def _k(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def fail(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self._k(name), reason)

    def has(self, name: str) -> bool:
        return name in self.data and self.data[name] is not None

    def raw(self, name: str, default: Any = None) -> Any:
        self.used.add(name)
        return self.data.get(name, default)

    def require(self, name: str) -> Any:
        self.used.add(name)
        if name not in self.data:
            near = difflib.get_close_matches(name, [str(k) for k in self.data], n=1)
            if near and near[0] != name:
                raise UnknownKeyError(self.path, self._k(near[0]), [name], required=name)
            raise self.fail(name, "required key is missing")
        return self.data[name]

    def number(self, value: Any, name: str) -> float:
        if isinstance(value, bool):
            raise self.fail(name, f"expected a number, got {value!r}")
        if isinstance(value, int | float):
            out = float(value)
        elif isinstance(value, str):
            try:
                out = _eval_node(ast.parse(value, mode="eval").body)
            except (SyntaxError, ValueError, ZeroDivisionError, OverflowError) as exc:
                raise self.fail(name, f"expected a number or an expression in pi, got "
                                f"{value!r} ({exc})") from None
        else:
            raise self.fail(name, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(out):
            raise self.fail(name, f"must be finite, got {value!r}")
        return out

    def float(self, name: str, default: float | None = None, *, minimum: float | None = None,
              exclusive_minimum: float | None = None, maximum: float | None = None) -> float:
        value = self.raw(name, default) if default is not None else self.require(name)
        out = self.number(value, name)
        if minimum is not None and out < minimum:
            raise self.fail(name, f"must be >= {minimum}, got {out}")
        if exclusive_minimum is not None and out <= exclusive_minimum:
            raise self.fail(name, f"must be > {exclusive_minimum}, got {out}")
        if maximum is not None and out > maximum:
            raise self.fail(name, f"must be <= {maximum}, got {out}")
        return out

    def int(self, name: str, default: int | None = None, *, minimum: int | None = None) -> int:
        value = self.raw(name, default) if default is not None else self.require(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, f"expected an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(name, f"must be >= {minimum}, got {value}")
        return value

    def str(self, name: str, default: str | None = None,
            choices: Iterable[builtins.str] | None = None) -> str:
        value = self.raw(name, default) if default is not None else self.require(name)
        if not isinstance(value, str):
            raise self.fail(name, f"expected a string, got {value!r}")
        if choices is not None:
            valid = sorted(choices)
            if value not in valid:
                raise self.fail(name, f"{value!r} is not valid; choose one of {', '.join(valid)}")
        return value

    def bool(self, name: builtins.str, default: builtins.bool) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.fail(name, f"expected true or false, got {value!r}")
        return value

    def vector(self, name: builtins.str, length: builtins.int | None = None, *, value: Any = None,
               allow_none: builtins.bool = False) -> np.ndarray:
        value = self.require(name) if value is None else value
        if not isinstance(value, list | tuple):
            raise self.fail(name, f"expected a list of numbers, got {value!r}")
        if length is not None and len(value) != length:
            raise self.fail(name, f"expected {length} numbers, got {len(value)}")
        out = []
        for i, item in enumerate(value):
            if item is None and allow_none:
                out.append(math.nan)
            else:
                out.append(self.number(item, f"{name}[{i}]"))
        return np.array(out, dtype=float)

    def sub(self, name: builtins.str, default: Any = None) -> Reader:
        value = self.raw(name, default) if default is not None else self.require(name)
        return Reader(self.path, value, self._k(name))

    def items(self, name: builtins.str) -> list[Reader]:
        value = self.raw(name, [])
        if value is None:
            return []
        if not isinstance(value, list):
            raise self.fail(name, f"expected a list, got {type(value).__name__}")
        return [Reader(self.path, item, f"{self._k(name)}[{i}]") for i, item in enumerate(value)]

    def finish(self, valid: Iterable[builtins.str]) -> None:
        """Refuse keys that were not read, suggesting the nearest valid one."""
        valid = set(valid)
        for name in self.data:
            if name not in valid:
                raise UnknownKeyError(self.path, self._k(str(name)), valid)
