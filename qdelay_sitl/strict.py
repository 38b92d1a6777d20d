"""Strict configuration loading: every error names the file and the key.

TOML files are read into plain dicts, then consumed through :class:`Section`, which checks types and
ranges key by key and, in :meth:`Section.done`, rejects keys nobody asked for (typos fail loudly at
start instead of silently meaning "default").
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

_MISSING = object()


class ConfigError(ValueError):
    """A configuration problem, located: ``str(e) == "FILE: KEY: message"``."""

    def __init__(self, file: str | Path | None, key: str | None, message: str) -> None:
        self.file = str(file) if file is not None else "<config>"
        self.key = key or "<root>"
        self.message = message
        super().__init__(f"{self.file}: {self.key}: {message}")


def read_text(path: str | Path, what: str = "file", key: str | None = None) -> str:
    """The whole of a UTF-8 text file (a leading BOM dropped). The one reader of every config-like file
    (TOML configs and includes, trace CSVs, credentials and password files): whatever goes wrong --
    missing, a directory, no permission, not UTF-8 -- is a :class:`ConfigError` naming the file (and
    ``key``, the key or option that named it, when given)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(p, key, f"{what} not found") from None
    except IsADirectoryError:
        raise ConfigError(p, key, f"{what} is a directory, not a file") from None
    except PermissionError:
        raise ConfigError(p, key, f"cannot read {what}: permission denied") from None
    except OSError as exc:
        raise ConfigError(p, key, f"cannot read {what}: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ConfigError(p, key, f"{what} is not UTF-8 text (byte {exc.start}, line {line}): is it the "
                                  "right file?") from None


def load_toml(path: str | Path, key: str | None = None) -> dict:
    """Read a TOML file; a missing, unreadable, non-UTF-8 or malformed file raises :class:`ConfigError`."""
    p = Path(path)
    text = read_text(p, "file", key)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, key, f"not valid TOML: {exc}") from None
    except RecursionError:  # a pathologically nested document
        raise ConfigError(p, key, "not valid TOML: nested too deeply") from None


class Section:
    """Typed, range-checked access to one TOML table; tracks which keys were consumed."""

    def __init__(self, data: dict, file: str | Path | None, prefix: str = "") -> None:
        if not isinstance(data, dict):
            raise ConfigError(file, prefix or None, f"expected a table, got {type(data).__name__}")
        self.data = data
        self.file = file
        self.prefix = prefix
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str | None, message: str) -> ConfigError:
        return ConfigError(self.file, self.key(name) if name else (self.prefix or None), message)

    def has(self, name: str) -> bool:
        return name in self.data

    def _get(self, name: str, default: Any) -> Any:
        self._used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            raise self.error(name, "required key is missing")
        return default

    def number(
        self, name: str, default: Any = _MISSING, *, min: float | None = None, max: float | None = None,
        min_exclusive: bool = False,
    ) -> float:
        """A finite float (ints accepted) within [min, max] (or (min, max] with ``min_exclusive``)."""
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(name, f"expected a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(name, f"must be finite, got {v}")
        if min is not None and (v < min or (min_exclusive and v == min)):
            raise self.error(name, f"must be {'>' if min_exclusive else '>='} {min}, got {v}")
        if max is not None and v > max:
            raise self.error(name, f"must be <= {max}, got {v}")
        return v

    def integer(self, name: str, default: Any = _MISSING, *, min: int | None = None, max: int | None = None) -> int:
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"expected an integer, got {type(v).__name__} {v!r}")
        if min is not None and v < min:
            raise self.error(name, f"must be >= {min}, got {v}")
        if max is not None and v > max:
            raise self.error(name, f"must be <= {max}, got {v}")
        return v

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        v = self._get(name, default)
        if not isinstance(v, bool):
            raise self.error(name, f"expected true or false, got {v!r}")
        return v

    def string(self, name: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        v = self._get(name, default)
        if not isinstance(v, str):
            raise self.error(name, f"expected a string, got {type(v).__name__} {v!r}")
        if choices is not None and v not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def vector(
        self, name: str, length: int, default: Any = _MISSING, *, min: float | None = None,
        min_exclusive: bool = False,
    ) -> tuple[float, ...]:
        """A list of ``length`` finite numbers (a single number is broadcast)."""
        v = self._get(name, default)
        if isinstance(v, int | float) and not isinstance(v, bool):
            v = [v] * length
        if not isinstance(v, list | tuple) or len(v) != length:
            raise self.error(name, f"expected a list of {length} numbers, got {v!r}")
        out = []
        for i, item in enumerate(v):
            if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(item):
                raise self.error(f"{name}[{i}]", f"expected a finite number, got {item!r}")
            if min is not None and (item < min or (min_exclusive and item == min)):
                raise self.error(f"{name}[{i}]", f"must be {'>' if min_exclusive else '>='} {min}, got {item}")
            out.append(float(item))
        return tuple(out)

    def table(self, name: str, required: bool = False) -> Section:
        v = self._get(name, _MISSING if required else {})
        return Section(v, self.file, self.key(name))

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        return self._get(name, default)

    def done(self) -> None:
        """Raise on any key that was never read (an unknown key)."""
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            raise self.error(unknown[0], f"unknown key (known: {', '.join(sorted(self._used)) or 'none'})")
