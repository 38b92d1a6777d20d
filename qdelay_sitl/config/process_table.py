"""What every process table of a SITL config shares (``[plant]``, ``[gateway]``): the reading of a path, a list
of Zenoh endpoints and a login, and the check that the files they name exist. No process's settings are here:
``plant/settings.py`` and ``gateway/settings.py`` read their own table with these helpers (docs/architecture.md,
"Process settings")."""

from __future__ import annotations

from pathlib import Path

from qdelay_sitl.config import paths as config_paths
from qdelay_sitl.strict import ConfigError, Section
from qdelay_sitl.zenoh_security import ClientAuth, TlsFiles, parse_username


def section(cfg, role: str) -> Section:
    """The raw ``[role]`` table of SITL config ``cfg`` (``cfg.tables``) as a fresh ``Section`` naming ``role.<key>``."""
    return Section(cfg.tables[role], cfg.source, role)


def path_key(sec: Section, name: str, base: Path, layered: bool = False) -> Path | None:
    """A path key; relative to ``base``, through the config layers when ``layered`` (a file's references)."""
    v = sec.raw(name, None)
    if v is None:
        return None
    if not isinstance(v, str):
        raise sec.error(name, f"expected a path string, got {v!r}")
    p = Path(v)
    if layered:
        return config_paths.resolve_relative(base, p)
    return p if p.is_absolute() else base / p


def output_path(cfg, role: str, name: str) -> Path | None:
    """An output path key (``log``, ``mavlink_tlog``) of ``cfg``'s ``[role]`` table, relative to the working
    directory; read without consuming the table (the fleet and the gateway's tlog default look at it)."""
    return path_key(section(cfg, role), name, Path.cwd())


def endpoints(sec: Section, name: str) -> tuple[str, ...] | None:
    """A list of endpoint strings (Zenoh locators, MAVLink URLs), or None when the key is not set."""
    v = sec.raw(name, None)
    if v is None:
        return None
    if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
        raise sec.error(name, f"expected a list of endpoint strings, got {v!r}")
    return tuple(v)


def client_auth(sec: Section, base: Path) -> ClientAuth | None:
    """``username`` + ``password_file`` and ``tls_*`` of a process table (issue 13), or None."""
    user = sec.string("username", None) if sec.has("username") else None
    pw = path_key(sec, "password_file", base)
    if (user is None) != (pw is None):
        raise sec.error("password_file" if user is not None else "username",
                        "username and password_file go together (the password itself never goes in a config)")
    if sec.has("password"):
        raise sec.error("password", "put the password in a file and name it with password_file")
    ca, cert, key = (path_key(sec, k, base) for k in ("tls_ca", "tls_certificate", "tls_private_key"))
    if (cert is None) != (key is None):
        raise sec.error("tls_certificate", "tls_certificate and tls_private_key go together")
    if cert is not None and ca is None:
        raise sec.error("tls_ca", "mutual TLS needs the CA that signed the router's certificate")
    if user is not None:
        try:
            parse_username(user)
        except ValueError as e:
            raise sec.error("username", str(e)) from None
    tls = TlsFiles(ca, cert, key) if ca is not None else None
    return ClientAuth(user, pw, tls) if (user is not None or tls is not None) else None


def check_session_files(source: Path, role: str, zenoh: Path | None, auth: ClientAuth | None) -> None:
    """The Zenoh config and login files a process table names exist (``ConfigError`` naming ``role.<key>``)."""
    if zenoh is not None and not zenoh.is_file():
        raise ConfigError(source, f"{role}.zenoh", f"file not found: {zenoh}")
    if auth is None:
        return
    files = [("password_file", auth.password_file)]
    if auth.tls is not None:
        files += [("tls_ca", auth.tls.ca), ("tls_certificate", auth.tls.certificate),
                  ("tls_private_key", auth.tls.private_key)]
    for key, f in files:
        if f is not None and not f.is_file():
            raise ConfigError(source, f"{role}.{key}", f"file not found: {f}")
