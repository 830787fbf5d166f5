"""Typed reading of TOML tables with errors that name the field and the reason.

Each capability parses its own section with a `Table`; the scenario loader composes them. A
`ConfigError` prints as one line, `field: reason`, which the CLI shows with exit status 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A scenario or mission value is missing, of the wrong type or out of range."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


def _type_name(value: Any) -> str:
    return {
        bool: "a boolean",
        str: "a string",
        int: "an integer",
        float: "a number",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


class Table:
    """One TOML table: typed getters that remember which keys were read, then `finish()`."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(path, f"must be a table, got {_type_name(data)}")
        self.data = data
        self.path = path
        self._seen: set[str] = set()

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        """The value as parsed; `...` as default means the key is required."""
        self._seen.add(key)
        if key in self.data:
            return self.data[key]
        if default is ...:
            raise ConfigError(self.field(key), "is required")
        return default

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
    ) -> float:
        value = self.raw(key, ... if default is None else default)
        return check_number(value, self.field(key), gt=gt, ge=ge, lt=lt, le=le)

    def integer(self, key: str, default: int | None = None, *, ge: int | None = None) -> int:
        value = self.raw(key, ... if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(self.field(key), f"must be an integer, got {_type_name(value)}")
        if ge is not None and value < ge:
            raise ConfigError(self.field(key), f"must be ≥ {ge}, got {value}")
        return value

    def boolean(self, key: str, default: bool | None = None) -> bool:
        value = self.raw(key, ... if default is None else default)
        if not isinstance(value, bool):
            raise ConfigError(self.field(key), f"must be true or false, got {_type_name(value)}")
        return value

    def string(self, key: str, default: str | None = None, *, choices: Sequence[str] = ()) -> str:
        value = self.raw(key, ... if default is None else default)
        if not isinstance(value, str):
            raise ConfigError(self.field(key), f"must be a string, got {_type_name(value)}")
        if choices and value not in choices:
            raise ConfigError(
                self.field(key), f"must be one of {', '.join(map(repr, choices))}, got {value!r}"
            )
        return value

    def array(self, key: str, shape: tuple[int | None, ...], default: Any = ...) -> np.ndarray:
        """A numeric array; None in `shape` accepts any length ≥ 1 on that axis."""
        return check_array(self.raw(key, default), self.field(key), shape)

    def table(self, key: str, *, required: bool = False) -> Table:
        """A sub-table; a missing optional one reads as empty, so its defaults apply."""
        return Table(self.raw(key, ... if required else {}), self.field(key))

    def finish(self) -> None:
        """Reject keys nobody asked for (typos must not silently fall back to defaults)."""
        unknown = sorted(set(self.data) - self._seen)
        if unknown:
            raise ConfigError(self.field(unknown[0]), "unknown key")


def check_number(
    value: Any,
    field: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(field, f"must be a number, got {_type_name(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(field, f"must be finite, got {value}")
    for bound, ok, words in (
        (gt, lambda b: value > b, "> "),
        (ge, lambda b: value >= b, "≥ "),
        (lt, lambda b: value < b, "< "),
        (le, lambda b: value <= b, "≤ "),
    ):
        if bound is not None and not ok(bound):
            raise ConfigError(field, f"must be {words}{bound:g}, got {value:g}")
    return value


def check_array(value: Any, field: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """Validate a nested list of numbers against `shape` and return it as a float array."""

    def where(path: tuple[int, ...]) -> str:
        return field + "".join(f"[{k}]" for k in path)

    def walk(item: Any, depth: int, path: tuple[int, ...]) -> None:
        if depth == len(shape):
            # The common case inline; check_number words the error.
            if (
                isinstance(item, bool)
                or not isinstance(item, int | float)
                or not math.isfinite(item)
            ):
                check_number(item, where(path))
            return
        if not isinstance(item, list):
            raise ConfigError(where(path), f"must be an array, got {_type_name(item)}")
        want = shape[depth]
        if want is None and not item:
            raise ConfigError(where(path), "must not be empty")
        if want is not None and len(item) != want:
            raise ConfigError(where(path), f"must have {want} elements, got {len(item)}")
        for k, sub in enumerate(item):
            walk(sub, depth + 1, (*path, k))

    walk(value, 0, ())
    return np.asarray(value, dtype=float)
