"""Entrypoint of the qdelay-sitl image: the out folder made writable whoever owns it on the host, then the
command as an unprivileged runtime user (issue 26).

The host folder mounted at /opt/qdelay-sitl/out (``QDELAY_SITL_OUT``, ``docker/out`` of the clone by default)
belongs to whoever cloned: root on a CI box, uid 1000 or any other uid elsewhere. The container starts as
root and, before anything else:

1. picks the runtime user: ``QDELAY_SITL_UID`` / ``QDELAY_SITL_GID`` if set; else the owner of the mounted
   folder when that is not root (what the processes write is then the host user's own); else the image's
   user ``qdelay`` (uid 1000), or root itself when the folder is root's and closed to others (mode 0700:
   uid 1000 could not even reach a subfolder given to it);
2. prepares the command's ``--out`` folder (inside the mount) for that user: creates it and gives it (and
   what an earlier run left in it) to that user. A folder whose owner has no write permission (``chmod
   a-w``) is left alone: root's power to override a mode is not used against the user's choice;
3. drops to that user (no capability kept) and checks it can write the ``--out`` folder: if not, one clear
   error naming the host folder and the fix, exit 2, within a second of the start (the processes repeat
   this check themselves outside a container: ``qdelay_sitl/outdir.py``);
4. execs the command (signals then go straight to the process).

Started as another user already (``user:`` in a compose override, ``docker run --user``), it only checks
and execs. It imports nothing of the project but ``qdelay_sitl.outdir`` (the same write check).
"""

from __future__ import annotations

import os
import pwd
import stat
import sys
from pathlib import Path

from qdelay_sitl.outdir import unwritable_reason  # imported as root, before the drop

MOUNT = Path(os.environ.get("QDELAY_SITL_OUT_MOUNT", "/opt/qdelay-sitl/out"))
IMAGE_USER, IMAGE_UID = "qdelay", 1000  # docker/Dockerfile
EXIT_UNWRITABLE = 2  # the processes' exit code for a bad configuration (an unusable --out is one)


def say(text: str) -> None:
    print(f"entrypoint: {text}", file=sys.stderr, flush=True)


def out_folder(argv: list[str]) -> Path | None:
    for i, a in enumerate(argv):
        if a == "--out" and i + 1 < len(argv):
            return Path(argv[i + 1])
        if a.startswith("--out="):
            return Path(a.split("=", 1)[1])
    return None


def runtime_user() -> tuple[int, int]:
    """(uid, gid) the command runs as (module docstring, step 1)."""
    if os.environ.get("QDELAY_SITL_UID"):
        uid = int(os.environ["QDELAY_SITL_UID"])
        return uid, int(os.environ.get("QDELAY_SITL_GID") or uid)
    try:
        st = MOUNT.stat()
        if st.st_uid != 0:
            return st.st_uid, st.st_gid
        if not st.st_mode & stat.S_IXOTH:
            return 0, 0  # root's and closed to others (mode 0700): only its owner may reach what is inside
    except OSError:
        pass
    try:
        pw = pwd.getpwnam(IMAGE_USER)
    except KeyError:  # not in the image (a test on the host): the image's numbers
        return IMAGE_UID, IMAGE_UID
    return pw.pw_uid, pw.pw_gid


def _owner_may_write(p: Path) -> bool:
    return bool(p.stat().st_mode & stat.S_IWUSR)


def prepare(out: Path, uid: int, gid: int) -> None:
    """``out`` (inside the mount) exists and belongs to ``uid:gid``, unless a folder on the way is one its
    owner may not write (then nothing is changed and the check after the drop reports it)."""
    try:
        if MOUNT not in out.resolve().parents and out.resolve() != MOUNT.resolve():
            return  # not our mount: the user's own business
        missing = []
        p = out
        while not p.exists():
            missing.append(p)
            p = p.parent
        if not _owner_may_write(p):
            return
        for d in reversed(missing):
            d.mkdir(exist_ok=True)  # the profile's other container may have made it a moment ago
            os.chown(d, uid, gid)
        for root, dirs, files in os.walk(out):
            for name in [root, *(os.path.join(root, n) for n in dirs + files)]:
                st = os.lstat(name)
                if (st.st_uid, st.st_gid) != (uid, gid):
                    os.lchown(name, uid, gid)
    except OSError as exc:  # a read-only mount, a full disk: the check after the drop says what it means
        say(f"could not prepare {out} for uid {uid}: {exc.strerror or exc}")


def drop_to(uid: int, gid: int) -> None:
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)  # from root to another uid: every capability goes with it
    os.environ.setdefault("HOME", f"/home/{IMAGE_USER}")


def unwritable(out: Path) -> str | None:
    """Why the current user cannot write ``out`` (the processes' own check: ``qdelay_sitl.outdir``), or None."""
    if os.getuid() == 0:  # root writes anywhere: honour the mode the owner gave the folder instead
        p = out
        while not p.exists() and p != p.parent:
            p = p.parent
        if p.stat().st_uid == 0 and not p.stat().st_mode & stat.S_IWUSR:
            return f"{p} is mode {stat.filemode(p.stat().st_mode)}: its owner (root) may not write it"
    return unwritable_reason(out)


def main(argv: list[str]) -> int:
    if not argv:
        argv = ["qdelay-sitl", "--help"]
    out = out_folder(argv)
    if os.getuid() == 0:
        uid, gid = runtime_user()
        if out is not None:
            prepare(out, uid, gid)
        if uid != 0:
            drop_to(uid, gid)
    if out is not None:
        why = unwritable(out)
        if why is not None:
            host = os.environ.get("QDELAY_SITL_OUT_HINT", "the host folder mounted at " + str(MOUNT))
            say(f"ERROR: cannot write the output folder {out} ({why}) as uid {os.getuid()} gid {os.getgid()}: "
                f"nothing would be kept of this flight, so it does not start. It is {host}. Fix: make that "
                f"folder writable by its owner (chmod u+w) or by uid {os.getuid()}, or point QDELAY_SITL_OUT at "
                "a writable folder (or set QDELAY_SITL_UID / QDELAY_SITL_GID to a user who may write it)")
            return EXIT_UNWRITABLE
    os.execvp(argv[0], argv)
    return 127  # not reached


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
