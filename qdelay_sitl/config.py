"""Strict configuration errors shared by every loader.

Minimal on purpose: the strict TOML loader (issue 2) builds on this. A ``ConfigError`` names the file and
the key (dotted path, or ``line N`` for line-oriented files such as delay traces) so a user can fix the input
without reading code.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Bad configuration: unknown key, wrong type, out of range, malformed file.

    Attributes:
        file: the file (or a description such as ``"<config>"``) the bad value came from.
        key: dotted key (``"delay.jitter.width_s"``) or location (``"line 3"``) of the bad value.
        message: what was wrong, including the value seen when helpful.

    ``str(err)`` is ``"FILE: KEY: message"``.
    """

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = str(file)
        self.key = str(key)
        self.message = str(message)
        super().__init__(f"{self.file}: {self.key}: {self.message}")
