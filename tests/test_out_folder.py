"""The output folder, whoever owns it (issue 26): a process that cannot write its logs' folder stops at start
with an error naming the folder and the fix (exit 2, before anything flies); a final write that fails keeps
the data in the rescue folder and says where; the image's entrypoint (docker/entrypoint.py, run here on the
host as root with a stand-in for the mount) runs the command as the folder's owner, or as uid 1000 when root
owns it, after giving it the command's --out folder, and refuses at once a folder its owner may not write."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from qdelay_sitl.outdir import check_writable, write_or_rescue
from qdelay_sitl.strict import ConfigError

REPO = Path(__file__).resolve().parent.parent
ENTRYPOINT = REPO / "docker" / "entrypoint.py"
BIN = Path(sys.executable).parent
root_only = pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                               reason="chown to other users needs root")


def _not_a_folder(tmp_path: Path) -> Path:
    """A would-be output folder no user can create: its parent is a regular file."""
    (tmp_path / "file").write_text("x")
    return tmp_path / "file" / "out"


def test_given_a_folder_that_cannot_be_created_when_checked_then_the_error_names_it_and_the_fix(tmp_path):
    folder = _not_a_folder(tmp_path)
    with pytest.raises(ConfigError) as e:
        check_writable(tmp_path / "sitl.toml", "plant.log", folder / "plant.npz")
    msg = str(e.value)
    assert "plant.log" in msg and str(folder) in msg and "Not a directory" in msg
    assert f"uid {os.getuid()}" in msg and "Fix:" in msg and "--out" in msg


def test_given_a_writable_folder_when_checked_then_it_exists_and_no_probe_is_left(tmp_path):
    check_writable(tmp_path / "sitl.toml", "gateway.log", tmp_path / "new" / "gateway.npz")
    assert (tmp_path / "new").is_dir() and list((tmp_path / "new").iterdir()) == []
    check_writable(tmp_path / "sitl.toml", "gateway.log", None)  # no log configured: nothing to check


def test_given_a_final_write_that_fails_when_rescued_then_the_data_is_kept_and_the_log_says_where(
        tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("QDELAY_SITL_RESCUE_DIR", str(tmp_path / "rescue"))
    target = _not_a_folder(tmp_path) / "plant.npz"

    def write(p: Path) -> None:
        p.write_bytes(b"flight")

    with caplog.at_level(logging.ERROR):
        written = write_or_rescue(target, write, logging.getLogger("t"), "flight log")
    assert written.parent == tmp_path / "rescue" and written.read_bytes() == b"flight"
    assert written.name.startswith("plant-") and written.suffix == ".npz"
    assert str(written) in caplog.text and str(target) in caplog.text and "KEPT" in caplog.text
    assert write_or_rescue(tmp_path / "ok.npz", write, logging.getLogger("t"), "x") == tmp_path / "ok.npz"


@pytest.mark.parametrize("exe", ["qdelay-plant", "qdelay-gateway"])
def test_given_an_unwritable_out_folder_when_a_process_starts_then_it_exits_2_naming_the_folder(tmp_path, exe):
    folder = _not_a_folder(tmp_path)
    out = subprocess.run([str(BIN / exe), "--config", "docker", "--scenario", "table2/0.2", "--out", str(folder)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert f"cannot write the output folder {folder}" in out.stderr and "Fix:" in out.stderr, out.stderr
    assert "zenoh session" not in out.stderr and "up:" not in out.stderr  # stopped before anything started


def _entry(mount: Path, out: Path, *cmd: str, **env: str) -> subprocess.CompletedProcess:
    e = {**os.environ, "QDELAY_SITL_OUT_MOUNT": str(mount), **env}
    for k in ("QDELAY_SITL_UID", "QDELAY_SITL_GID"):
        if k not in env:
            e.pop(k, None)
    return subprocess.run([sys.executable, str(ENTRYPOINT), *cmd, "--out", str(out)], capture_output=True,
                          text=True, timeout=60, env=e)


ID = ("sh", "-c", 'echo "$(id -u):$(id -g)"; stat -c %u:%g "$2"; touch "$2/written"', "sh")  # $1 $2: --out DIR


@pytest.fixture
def mount():
    """A stand-in for the mount that the dropped user can reach (pytest's own tmp folders are root's, 0700)."""
    base = Path(tempfile.mkdtemp(prefix="qdelay-entrypoint-"))
    base.chmod(0o755)
    m = base / "out"
    m.mkdir()
    yield m
    m.chmod(0o755)
    shutil.rmtree(base)


@root_only
def test_given_a_root_owned_out_folder_when_the_entrypoint_runs_then_uid_1000_gets_the_profile_folder(mount):
    out = mount / "delay-0.2"
    r = _entry(mount, out, *ID)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1000:1000", "1000:1000"], r.stdout
    assert (out / "written").stat().st_uid == 1000


@root_only
def test_given_an_out_folder_of_another_user_when_the_entrypoint_runs_then_the_command_runs_as_that_user(mount):
    os.chown(mount, 1234, 4321)
    out = mount / "gcs"
    (out / "old").mkdir(parents=True)  # an earlier run's folder, made by root
    r = _entry(mount, out, *ID)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1234:4321", "1234:4321"], r.stdout
    r = _entry(mount, out, *ID, QDELAY_SITL_UID="2000", QDELAY_SITL_GID="2001")  # the documented override
    assert r.returncode == 0 and r.stdout.split()[0] == "2000:2001", r.stdout + r.stderr


@root_only
def test_given_an_out_folder_its_owner_may_not_write_when_the_entrypoint_runs_then_it_exits_2_at_once(mount):
    mount.chmod(0o555)
    out = mount / "delay-0.2"
    r = _entry(mount, out, "sh", "-c", "echo started", **{"QDELAY_SITL_OUT_HINT": "the host folder /x/docker/out"})
    assert r.returncode == 2 and "started" not in r.stdout
    assert f"cannot write the output folder {out}" in r.stderr and "/x/docker/out" in r.stderr, r.stderr
    assert "Fix:" in r.stderr and not out.exists()  # root did not override the owner's choice


@root_only
def test_given_a_root_owned_folder_closed_to_others_when_the_entrypoint_runs_then_root_writes_it(mount):
    mount.chmod(0o700)  # uid 1000 could not reach a subfolder given to it
    r = _entry(mount, mount / "gcs", *ID)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0:0", "0:0"], r.stdout
    mount.chmod(0o500)  # and its owner may not write it: refused, though root could
    r = _entry(mount, mount / "delay-0", "sh", "-c", "echo started")
    assert r.returncode == 2 and "started" not in r.stdout and "may not write" in r.stderr, r.stderr
