"""Where configuration files are found: the shipped set (package data) and the layers over it.

The shipped configs (vehicles, controllers, scenarios, SITL configs, Zenoh configs, MAVLink identities,
delay traces) live in the package, ``qdelay_sitl/configs/``, and are found through
``importlib.resources``, so a name resolves the same in a checkout, an editable install, an installed
wheel and a container.

A config is addressed by *name* (``table2/0.2`` is ``scenarios/table2/0.2.toml``, ``gcs`` as a SITL config
is ``sitl/gcs.toml``) or by *path*. Lookup order, first hit wins:

1. an explicit path (a value ending in ``.toml`` on the command line or in a file) is used as it is;
2. ``$QDELAY_SITL_CONFIG_DIR``: a directory laid out like ``configs/`` (it must exist when set);
3. ``./configs`` in the working directory;
4. the shipped configs in the installed package.

Layers 2-4 overlay each other file by file: a layer need hold only the files it changes, and a relative
path written inside a file of any layer (``include = "../paper_base.toml"``) is looked up through the
layers too, so a local ``configs/scenarios/paper_base.toml`` changes every shipped table row built on it.
A file outside every layer resolves its relative paths against its own directory only.
"""

from __future__ import annotations

import functools
import os
from importlib import resources
from pathlib import Path

from qdelay_sitl.strict import ConfigError

ENV_VAR = "QDELAY_SITL_CONFIG_DIR"
LOCAL_DIR = "configs"  # ./configs in the working directory


@functools.cache
def shipped_dir() -> Path:
    """The package's own ``configs/`` directory (a real directory: wheels and editable installs unpack
    package data to the file system)."""
    res = resources.files("qdelay_sitl") / "configs"
    path = Path(str(res))
    if not path.is_dir():  # e.g. a zip import, which this package does not support
        raise ConfigError(str(res), None, "the shipped configs are not on the file system")
    return path


def config_roots() -> tuple[Path, ...]:
    """The layers in lookup order (see the module docstring): ``$QDELAY_SITL_CONFIG_DIR``, ``./configs``,
    the shipped configs. Evaluated on every call, so the working directory and the environment count.

    Raises:
        ConfigError: ``$QDELAY_SITL_CONFIG_DIR`` is set but is not a directory.
    """
    roots: list[Path] = []
    env = os.environ.get(ENV_VAR)
    if env:
        p = Path(env).expanduser().resolve()
        if not p.is_dir():
            raise ConfigError(f"${ENV_VAR}={env}", None, "not a directory")
        roots.append(p)
    local = (Path.cwd() / LOCAL_DIR).resolve()
    if local.is_dir():
        roots.append(local)
    shipped = shipped_dir().resolve()
    return tuple(dict.fromkeys([*roots, shipped]))  # a layer named twice counts once


def find(rel: str | Path) -> Path | None:
    """The first layer's file at ``rel`` (e.g. ``"sitl/gcs.toml"``), or None."""
    for root in config_roots():
        cand = root / rel
        if cand.is_file():
            return cand
    return None


def config_file(rel: str | Path) -> Path:
    """Like :func:`find`, but a missing file is a ``ConfigError`` naming it and the layers searched."""
    hit = find(rel)
    if hit is None:
        raise ConfigError(rel, None, f"not found in {_where()}")
    return hit


def names(kind: str, suffix: str = ".toml") -> list[str]:
    """Every name of ``kind`` (``"scenarios"``, ``"sitl"``, ``"controllers"``, ...) across the layers, sorted."""
    out: set[str] = set()
    for root in config_roots():
        d = root / kind
        if d.is_dir():
            out.update(str(p.relative_to(d).with_suffix("")) for p in d.rglob(f"*{suffix}") if p.is_file())
    return sorted(out)


def resolve(kind: str, name_or_path: str | Path, *, what: str | None = None, suffix: str = ".toml") -> Path:
    """A config given by name or path: a value ending in ``suffix`` is a path (relative to the working
    directory; it must exist), anything else is a name looked up as ``<kind>/<name><suffix>``.

    Raises:
        ConfigError: naming the value, with the known names when a name is unknown.
    """
    what = what or kind.rstrip("s")
    value = str(name_or_path)
    if value.endswith(suffix):
        p = Path(value).expanduser()
        if not p.is_file():
            raise ConfigError(p, None, f"no such {what} (file not found)")
        return p
    hit = find(f"{kind}/{value}{suffix}")
    if hit is None:
        known = ", ".join(names(kind, suffix)) or "none"
        raise ConfigError(value, None, f"no such {what} (names: {known}; or give a {suffix} path)")
    return hit


def resolve_relative(base_dir: Path, value: str | Path) -> Path:
    """A path written in a config file in ``base_dir``: absolute as it is; relative to a file inside a
    layer, looked up through the layers (first hit; the plain path when no layer has it, so an error
    names it); relative to any other file, against its directory."""
    v = Path(value).expanduser()
    if v.is_absolute():
        return v
    plain = Path(os.path.normpath(Path(base_dir).resolve() / v))
    for root in config_roots():
        try:
            rel = plain.relative_to(root)
        except ValueError:
            continue
        return find(rel) or plain
    return plain


def _where() -> str:
    try:
        return ", ".join(str(r) for r in config_roots())
    except ConfigError as e:
        return str(e)
