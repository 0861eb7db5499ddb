"""Typed reading of TOML tables, with errors that name the file and the key.

Vehicle, mission, hyperparameter and gains files share these checks so that every malformed
file is reported the same way: ``<file>: <key>: <what is wrong>``. It lives in ``sim`` (which
never imports ``rcac_companion``) so that :mod:`sim.vehicle_files` can use it too.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any


def read_toml(path: Path, error: type[Exception]) -> dict[str, Any]:
    """Parse a TOML file; missing files and syntax errors become ``error`` naming the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file in UTF-8 (TOML must be)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None


class Fields:
    """A view of one TOML table that checks types and refuses unknown keys.

    Args:
        table: the parsed table.
        where: prefix for messages, e.g. ``"missions/helix.toml: [trajectory]"``.
        error: exception class raised on a problem.
    """

    def __init__(self, table: Any, where: str, error: type[Exception]) -> None:
        if not isinstance(table, dict):
            raise error(f"{where}: expected a table, found {type(table).__name__}")
        self.table, self.where, self.error = table, where, error
        self.seen: set[str] = set()

    def fail(self, key: str, message: str) -> Exception:
        return self.error(f"{self.where}: {key}: {message}")

    def _get(self, key: str, default: Any) -> Any:
        self.seen.add(key)
        if key not in self.table:
            if default is _REQUIRED:
                raise self.error(f"{self.where}: missing key {key!r}")
            return default
        return self.table[key]

    def number(self, key: str, default: Any = None, *, positive: bool = False,
               minimum: float | None = None) -> float:
        """A finite number (int or float; bool refused)."""
        value = self._get(key, default)
        if value is None:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, found {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, found {value!r}")
        if positive and not value > 0.0:
            raise self.fail(key, f"must be positive, found {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be at least {minimum}, found {value!r}")
        return value

    def numbers(self, key: str, default: Any = None, *, length: int | None = None,
                positive: bool = False, min_length: int = 1) -> list[float] | None:
        """A list of finite numbers."""
        value = self._get(key, default)
        if value is None:
            return value
        if not isinstance(value, list):
            raise self.fail(key, f"expected a list of numbers, found {value!r}")
        if length is not None and len(value) != length:
            raise self.fail(key, f"expected {length} numbers, found {len(value)}")
        if len(value) < min_length:
            raise self.fail(key, f"expected at least {min_length} numbers, found {len(value)}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.fail(key, f"expected finite numbers, found {v!r}")
            if positive and not v > 0.0:
                raise self.fail(key, f"every entry must be positive, found {v!r}")
            out.append(float(v))
        return out

    def string(self, key: str, default: Any = None, *,
               choices: tuple[str, ...] | None = None) -> str:
        value = self._get(key, default)
        if value is None:
            return value
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, found {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def boolean(self, key: str, default: Any = None) -> bool:
        value = self._get(key, default)
        if value is not None and not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, found {value!r}")
        return value

    def table_of(self, key: str, default: Any = None) -> Fields | None:
        value = self._get(key, default)
        if value is None:
            return None
        return Fields(value, f"{self.where} [{key}]" if key else self.where, self.error)

    def raw(self, key: str, default: Any = None) -> Any:
        return self._get(key, default)

    def finish(self) -> None:
        """Refuse keys that were never asked for (typos would otherwise pass silently)."""
        unknown = sorted(set(self.table) - self.seen)
        if unknown:
            raise self.error(f"{self.where}: unknown key(s) {', '.join(map(repr, unknown))}")


_REQUIRED = object()
REQUIRED = _REQUIRED
"""Pass as ``default`` to make a key mandatory."""
