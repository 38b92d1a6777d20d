"""Where a command writes its results: checked before any work starts, and written whole.

``check_out_dir`` refuses, as a :class:`~qdelay_sitl.strict.ConfigError` naming the option (exit 2),
an output folder that cannot be made or written: a file where the folder goes, a folder under a file, no
permission, or a file the command writes that already exists as a folder (and the other way round).

``staged`` writes a command's results into a fresh folder beside the output folder (``.NAME.partial-PID``)
and, when the command has written everything, puts it in place:

- the output folder does not exist (or holds only what this command writes): the staging folder is
  renamed onto it, by one ``rename`` (or, over an existing folder, one ``renameat2(RENAME_EXCHANGE)``),
  so the folder is the old one or the new one, whatever stops the process, SIGKILL included;
- it holds files of the user's own as well: those stay, and each entry the command wrote is exchanged
  with the old one in turn, with SIGINT / SIGTERM held back until the last, so an interrupt leaves the
  old results or the new ones, never a mix (only a SIGKILL in that instant of microseconds could).

Ctrl-C (SIGINT) or SIGTERM while the command works removes the staging folder and raises
:class:`Interrupted`, whose message says what was kept; ``qdelay_sitl.cli`` prints it as one line and
exits 130. Commands of our own (``run``, ``reproduce``, ``margin``, and any that writes a results folder)
use it as::

    out = check_out_dir(args.out, "--out", files=("results.json",), dirs=("figures",))
    with staged(out, "--out") as tmp:
        ...write into tmp...
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import shutil
import signal
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

from qdelay_sitl.strict import ConfigError

PARTIAL = ".partial-"  # staging folders: .<name>.partial-<pid>
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


class Interrupted(Exception):  # noqa: N818 (what the user did, not an error of ours)
    """Ctrl-C / SIGTERM while a command wrote into a staging folder; ``str()`` says what was kept."""


def check_out_dir(path: str | Path, option: str = "--out", *, files: Sequence[str] = (),
                  dirs: Sequence[str] = ()) -> Path:
    """``path`` made absolute, once it is sure the command can make and write it.

    Args:
        path: the output folder (it may not exist yet).
        option: the option or key that named it, for the message.
        files: names inside it the command writes as files (an existing folder of that name is refused).
        dirs: names inside it the command writes as folders (an existing file of that name is refused).

    Raises:
        ConfigError: naming the folder and ``option``, saying what is wrong.
    """
    out = Path(path).expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise ConfigError(out, option, "is a file, not a folder: give a folder to write the results into")
    anc = out
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(out, option, f"cannot be made: {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ConfigError(out, option, f"cannot write into {anc}: permission denied")
    for name in files:
        if (out / name).is_dir():
            raise ConfigError(out / name, option, "is a folder where the command writes a file: move it away")
    for name in dirs:
        p = out / name
        if p.exists() and not p.is_dir():
            raise ConfigError(p, option, "is a file where the command writes a folder: move it away")
    return out


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically (Linux ``renameat2``); False where not supported."""
    fn = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _put(src: Path, dst: Path, trash: Path) -> None:
    """``src`` to ``dst``; an old ``dst`` ends up at ``trash`` (removed later)."""
    if not dst.exists() and not dst.is_symlink():
        os.rename(src, dst)
    elif _exchange(src, dst):
        os.rename(src, trash)
    else:
        os.rename(dst, trash)
        os.rename(src, dst)


def _commit(stage: Path, out: Path, owned: Sequence[str]) -> None:
    """Put the staged results in place (module docstring); the old ones are removed afterwards."""
    trash = stage.with_name(stage.name + ".old")
    new = sorted(p.name for p in stage.iterdir())
    theirs = [p for p in out.iterdir() if p.name not in {*new, *owned} and p != stage] if out.is_dir() else []
    if not theirs and stage.parent != out and not Path.cwd().is_relative_to(out):
        if out.is_dir():
            shutil.copymode(out, stage)
        _put(stage, out, trash)
    else:
        trash.mkdir()
        for name in new:
            _put(stage / name, out / name, trash / name)
        for name in set(owned) - set(new):  # what an earlier run wrote and this one did not
            if (out / name).exists():
                os.rename(out / name, trash / name)
        stage.rmdir()
    shutil.rmtree(trash, ignore_errors=True)


@contextlib.contextmanager
def _signals_held() -> Iterator[list[int]]:
    """SIGINT / SIGTERM recorded, not acted on, inside the block (main thread only; else a no-op)."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    old = {s: signal.signal(s, lambda n, _f: got.append(n)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield got
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _staging_dir(out: Path) -> Path:
    for stale in out.parent.glob(f".{out.name}{PARTIAL}*"):  # left by a killed run (SIGKILL, power)
        pid = stale.name.rsplit("-", 1)[-1].removesuffix(".old")
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            shutil.rmtree(stale, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    beside = os.access(out.parent, os.W_OK | os.X_OK)
    if not beside:
        out.mkdir(parents=True, exist_ok=True)
    stage = (out.parent if beside else out) / f".{out.name}{PARTIAL}{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    return stage


def _remove_empty(dirs: list[Path]) -> None:
    for d in dirs:  # innermost first; stops at the first that is not empty
        try:
            d.rmdir()
        except FileNotFoundError:
            continue
        except OSError:
            return


def _raise_on_sigterm(_n, _f) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def staged(out: Path, option: str = "--out", owned: Sequence[str] = ()) -> Iterator[Path]:
    """A staging folder to write into; on leaving the block normally, its contents replace ``out``'s
    (module docstring). ``owned``: names this command writes, removed from ``out`` when the new results
    lack them. Ctrl-C / SIGTERM inside: :class:`Interrupted`, saying what was kept; any other error: the
    staging folder removed, ``out`` untouched, the error raised."""
    out = Path(out).absolute()
    existed = out.is_dir() and any(out.iterdir())
    made = [d for d in (out, *out.parents) if not d.exists()]  # the folders staging makes, innermost first
    stage = _staging_dir(out)
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _raise_on_sigterm) if main else None
    try:
        try:
            yield stage
        except BaseException as exc:
            with _signals_held():
                shutil.rmtree(stage, ignore_errors=True)
                _remove_empty(made)
            if isinstance(exc, KeyboardInterrupt):
                kept = (f"the previous results in {out} are as they were" if existed
                        else f"nothing was written to {out}")
                raise Interrupted(f"interrupted before the results were complete; {kept}") from None
            raise
        with _signals_held() as got:
            _commit(stage, out, owned)
        if got:
            raise Interrupted(f"interrupted as the results were put in place; the new results in {out} are "
                              "whole")
    finally:
        if main:
            signal.signal(signal.SIGTERM, old_term)
