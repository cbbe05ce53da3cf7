"""Typed readers of TOML tables: the one way scene files and experiment files are validated.

A :class:`Table` hands out its keys typed and range-checked, remembers which keys were read,
and :meth:`Table.finish` refuses any other key, naming the allowed ones.  Every error is one
line naming the file, the dotted key and what it may be.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fluidbench.errors import FluidbenchError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


#: The largest TOML file read (a scene of a million explicit particles is ~60 MB of text).
MAX_TOML = 128 << 20


def read_toml(path: Path, error: type[FluidbenchError], what: str) -> dict[str, Any]:
    """A TOML file as a dict; any way it can fail (unreadable, not UTF-8, not TOML, nested
    beyond what the parser can follow) is one ``error`` line."""
    try:
        with open(path, "rb") as handle:  # a device such as /dev/zero never ends: read a cap
            data = handle.read(MAX_TOML + 1)
        if len(data) > MAX_TOML:
            raise error(f"{path}: not a {what}: larger than {MAX_TOML >> 20} MiB")
        text = data.decode("utf-8")
    except IsADirectoryError as exc:
        raise error(f"{path}: cannot read {what} (it is a folder)") from exc
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a {what}: not UTF-8 text (byte {exc.start})") from exc
    except ValueError as exc:  # a NUL in the path
        raise error(f"{str(path)!r}: cannot read {what} ({exc})") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from exc
    except RecursionError:
        raise error(f"{path}: not a {what}: arrays or tables nested too deeply") from None


class Table:
    """One TOML table of a file, read key by key."""

    def __init__(self, raw: Any, where: str, source: str,
                 error: type[FluidbenchError]) -> None:
        self.where, self.source, self.error, self.used = where, source, error, set()
        if not isinstance(raw, Mapping):
            raise self.error(f"{source}: {where or 'the file'} must be a table, got "
                             f"{type(raw).__name__}")
        self.raw = raw

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, message: str) -> FluidbenchError:
        return self.error(f"{self.source}: {self._name(key)} {message}")

    def has(self, key: str) -> bool:
        return key in self.raw

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.raw.get(key, default)

    def number(self, key: str, default: float | None = None, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None) -> float:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, "is required (a number)")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        try:
            value = float(value)
        except OverflowError:
            raise self.fail(key, f"= {value} is out of range: must be a finite number") from None
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value}")
        if gt is not None and not value > gt:
            raise self.fail(key, f"= {value:g} is out of range: must be > {gt:g}")
        if ge is not None and not value >= ge:
            raise self.fail(key, f"= {value:g} is out of range: must be >= {ge:g}")
        if le is not None and not value <= le:
            raise self.fail(key, f"= {value:g} is out of range: must be <= {le:g}")
        return value

    def integer(self, key: str, default: int | None = None, *, ge: int = 1,
                le: int | None = None) -> int:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, "is required (an integer)")
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {type(value).__name__} {value!r}")
        if value < ge or (le is not None and value > le):
            upper = f" and <= {le}" if le is not None else ""
            raise self.fail(key, f"= {value} is out of range: must be >= {ge}{upper}")
        return value

    def vec3(self, key: str, default: Any = None) -> tuple[float, float, float]:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, "is required (a list of 3 numbers)")
        if (not isinstance(value, list | tuple) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            raise self.fail(key, f"must be a list of 3 numbers, got {_short(value)}")
        try:
            floats = tuple(float(v) for v in value)
        except OverflowError:
            raise self.fail(key, f"must be finite, got {_short(value)}") from None
        if not all(math.isfinite(v) for v in floats):
            raise self.fail(key, f"must be finite, got {_short(value)}")
        return floats  # type: ignore[return-value]

    def choice(self, key: str, options: tuple[str, ...], default: str | None = None) -> str:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, f"is required: one of {', '.join(options)}")
        if not isinstance(value, str) or value not in options:
            raise self.fail(key, f"= {_short(value)} is not one of {', '.join(options)}")
        return value

    def boolean(self, key: str, default: bool | None = None) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {_short(value)}")
        return value

    def string(self, key: str, default: str | None = None, *, max_length: int = 2000) -> str:
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, "is required (a string)")
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {type(value).__name__} {_short(value)}")
        if len(value) > max_length:
            raise self.fail(key, f"is {len(value)} characters long: at most {max_length}")
        return value

    def name(self, key: str, default: str | None = None) -> str:
        """A string that is a plain name (letters, digits, '_', '-'): it names files."""
        value = self.string(key, default, max_length=100)
        if not _NAME.match(value):
            raise self.fail(key, f"= {value!r} must be a plain name (letters, digits, '_', "
                                 "'-'; it names files)")
        return value

    def choices(self, key: str, options: tuple[str, ...],
                default: list[str] | None = None) -> tuple[str, ...]:
        """A non-empty list of distinct strings, each one of ``options``."""
        value = self.get(key, default)
        if value is None:
            raise self.fail(key, f"is required: a list of {', '.join(options)}")
        if not isinstance(value, list) or not value:
            raise self.fail(key, f"must be a non-empty list of strings, got {_short(value)}")
        for item in value:
            if not isinstance(item, str) or item not in options:
                raise self.fail(key, f"has {_short(item)}, not one of {', '.join(options)}")
        if len(set(value)) != len(value):
            raise self.fail(key, f"lists an item twice: {value}")
        return tuple(value)

    def table(self, key: str, default: Any = None) -> Table:
        value = self.get(key, {} if default is None else default)
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a table ([{self._name(key)}]), got "
                                 f"{type(value).__name__}")
        return Table(value, self._name(key), self.source, self.error)

    def tables(self, key: str) -> list[Table]:
        """An array of tables (``[[key]]``), possibly empty."""
        value = self.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.fail(key, f"must be an array of tables ([[{self._name(key)}]])")
        return [Table(v, f"{self._name(key)}[{i}]", self.source, self.error)
                for i, v in enumerate(value)]

    def finish(self) -> None:
        unknown = sorted(set(self.raw) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise self.fail(unknown[0], f"is not a known key (allowed here: {allowed})")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def to_toml(raw: Mapping[str, Any]) -> str:
    """A parsed TOML document (tables, arrays of tables, strings, numbers, booleans, lists
    of them) as TOML text that reads back to the same dict: what a scene was built from,
    stored beside the results it made."""
    lines: list[str] = []
    _toml_table(raw, [], lines)
    return "\n".join(lines) + "\n"


def _toml_key(key: str) -> str:
    return key if _NAME.match(key) else _toml_value(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are TOML's basic string's
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _is_tables(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)


def _toml_table(table: Mapping[str, Any], path: list[str], lines: list[str]) -> None:
    nested = {k: v for k, v in table.items() if isinstance(v, Mapping) or _is_tables(v)}
    for key, value in table.items():
        if key not in nested:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    for key, value in nested.items():
        name = ".".join(_toml_key(k) for k in [*path, key])
        if isinstance(value, Mapping):
            lines += ["", f"[{name}]"]
            _toml_table(value, [*path, key], lines)
        else:
            for item in value:
                lines += ["", f"[[{name}]]"]
                _toml_table(item, [*path, key], lines)
