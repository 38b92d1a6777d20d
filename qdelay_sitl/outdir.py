"""The folders a process writes its logs and results into (issue 26: nothing lost, whoever runs it).

* ``check_writable``: at start, before anything flies, each output folder is created if missing and a
  probe file is written and removed there. A folder the process cannot write is one ``ConfigError``
  naming the folder, why (the OS's reason, its owner and mode, the uid/gid this process runs as) and the
  fix, so the process exits 2 within seconds instead of losing the flight at its end.
* ``write_or_rescue``: a final write (flight log, controller log, results) that still fails (the disk
  filled, the folder's permissions changed during the flight) is written to a rescue folder instead
  (``QDELAY_SITL_RESCUE_DIR``, else ``<tmp>/qdelay-sitl-rescue``), and the error says where it went.

``QDELAY_SITL_OUT_HINT`` (set by docker/docker-compose.yml) adds where that folder is on the host to the
error message, since a path inside a container means little to the user who owns the host folder.
"""

from __future__ import annotations

import os
import stat
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from qdelay_sitl.strict import ConfigError

RESCUE_ENV = "QDELAY_SITL_RESCUE_DIR"
HINT_ENV = "QDELAY_SITL_OUT_HINT"


def _who() -> str:
    return f"uid {os.getuid()} gid {os.getgid()}" if hasattr(os, "getuid") else "this user"


def _describe(folder: Path) -> str:
    """Owner and mode of ``folder``, or of its nearest existing parent."""
    p = folder
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        st = p.stat()
    except OSError:
        return ""
    where = "it is" if p == folder else f"it does not exist, its parent {p} is"
    return f"; {where} owned by uid {st.st_uid} gid {st.st_gid}, mode {stat.filemode(st.st_mode)}"


def unwritable_reason(folder: Path) -> str | None:
    """Why this process cannot create ``folder`` and write a file in it, or None when it can (the folder
    is created; the probe file is removed again)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".qdelay-write-check-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def check_writable(source, key: str, path: Path | None) -> None:
    """``path``'s folder (``path`` is a file a process will write, e.g. ``plant.log``) is writable by this
    process; ``key`` names the setting in the error. None: nothing to check.

    Raises:
        ConfigError: naming the folder, the reason, owner and mode, who we run as, and the fix.
    """
    if path is None:
        return
    folder = Path(path).parent
    why = unwritable_reason(folder)
    if why is None:
        return
    hint = os.environ.get(HINT_ENV)
    fix = (f"make it writable for {_who()} (chown / chmod), or write elsewhere (--out DIR)"
           + (f"; {hint}" if hint else ""))
    raise ConfigError(source, key, f"cannot write the output folder {folder} ({why}){_describe(folder)}; "
                                   f"this process runs as {_who()}. Fix: {fix}")


def rescue_dir() -> Path:
    return Path(os.environ.get(RESCUE_ENV) or Path(tempfile.gettempdir()) / "qdelay-sitl-rescue")


def write_or_rescue(path: Path, write: Callable[[Path], None], log, what: str) -> Path:
    """``write(path)``; if that raises ``OSError``, ``write`` to a file of the same name in the rescue folder
    (``rescue_dir()``, stamped with the time and pid) and log both the failure and where the data is.
    Returns the path written. Raises the rescue's ``OSError`` only if both writes failed (logged first)."""
    try:
        write(path)
        return path
    except OSError as exc:
        first = exc
    folder = rescue_dir()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    alt = folder / f"{path.stem}-{stamp}-{os.getpid()}{path.suffix}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write(alt)
    except OSError as exc:
        log.error("%s NOT written: %s (%s), and the rescue copy %s failed too (%s)", what, path, first, alt, exc)
        raise
    log.error("%s could not be written to %s (%s): KEPT at %s (set %s to choose that folder; in a container: "
              "docker cp <container>:%s .)", what, path, first, alt, RESCUE_ENV, alt)
    return alt
