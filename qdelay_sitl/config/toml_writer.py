"""The TOML writer for the SITL configs that ``fly``, ``up`` and the testing kit derive (the reader is
``qdelay_sitl.config.sitl``, strict; this side writes only what that reader takes back)."""

from __future__ import annotations

import json
from pathlib import Path


def toml_value(v) -> str:
    """A Python value as TOML (tables inline), for the derived configs ``fly`` and ``up`` write."""
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str | Path):
        return json.dumps(str(v))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, int | float):
        return repr(v)
    raise TypeError(f"cannot write {v!r} as TOML")


def dump_sitl_config(data: dict, path: Path) -> Path:
    """Write a SITL config dict (top-level keys, then one table per dict value)."""
    lines = [f"{k} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {toml_value(vv)}" for kk, vv in v.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
