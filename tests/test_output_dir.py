"""``qdelay_sitl.output``: an output folder checked before work starts, results written whole (issue 25).
Units, in-process: the folder is the old one or the new one whatever stops the block, the user's own files
beside the results stay, and a directory the command did not create keeps its mode."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from qdelay_sitl import output
from qdelay_sitl.output import Interrupted, check_out_dir, staged
from qdelay_sitl.strict import ConfigError


def _write(d: Path, text: str) -> None:
    (d / "results.json").write_text(text)
    (d / "figures").mkdir()
    (d / "figures" / "a.png").write_text(text)


def _leftovers(out: Path) -> list[str]:
    return [p.name for p in out.parent.iterdir() if ".partial-" in p.name]


@pytest.mark.parametrize("case,words", [
    ("file", "is a file, not a folder"),
    ("under_file", "is a file, not a folder"),
    ("results_dir", "is a folder where the command writes a file"),
    ("figures_file", "is a file where the command writes a folder"),
])
def test_given_an_output_that_cannot_be_written_when_checked_then_refused_naming_it(tmp_path, case, words):
    out = tmp_path / "out"
    if case == "file":
        out.write_text("x")
    elif case == "under_file":
        (tmp_path / "f").write_text("x")
        out = tmp_path / "f" / "sub"
    elif case == "results_dir":
        (out / "results.json").mkdir(parents=True)
    else:
        out.mkdir()
        (out / "figures").write_text("")
    with pytest.raises(ConfigError) as err:
        check_out_dir(out, "--out", files=("results.json",), dirs=("figures",))
    assert err.value.key == "--out" and words in err.value.message


def test_given_old_results_when_the_block_ends_then_the_folder_is_the_new_one_and_the_users_files_stay(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    (out / "figures" / "stale.png").write_text("old")
    (out / "notes.txt").write_text("mine")
    with staged(check_out_dir(out), owned=("results.json", "figures")) as tmp:
        assert tmp.parent == tmp_path and not (tmp / "results.json").exists()
        _write(tmp, "new")
    assert (out / "results.json").read_text() == "new"
    assert sorted(p.name for p in (out / "figures").iterdir()) == ["a.png"]  # no mix of old and new figures
    assert (out / "notes.txt").read_text() == "mine" and not _leftovers(out)


def test_given_only_results_when_the_block_ends_then_the_folder_is_exchanged_whole(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    out.chmod(0o750)
    with staged(out, owned=("results.json", "figures")) as tmp:
        _write(tmp, "new")
    assert (out / "results.json").read_text() == "new" and (out.stat().st_mode & 0o777) == 0o750
    assert not _leftovers(out)


@pytest.mark.parametrize("existed", [True, False])
def test_given_ctrl_c_inside_when_staged_then_the_old_results_are_as_they_were(tmp_path, existed):
    out = tmp_path / "out"
    if existed:
        out.mkdir()
        _write(out, "old")
    with pytest.raises(Interrupted, match="as they were" if existed else "nothing was written"):
        with staged(out) as tmp:
            _write(tmp, "new")
            raise KeyboardInterrupt
    assert (out / "results.json").read_text() == "old" if existed else not out.exists()
    assert not _leftovers(out)


def test_given_an_error_inside_when_staged_then_no_folder_it_made_is_left(tmp_path):
    out = tmp_path / "a" / "b" / "out"
    with pytest.raises(ConfigError):
        with staged(check_out_dir(out)) as tmp:
            (tmp / "results.json").write_text("x")
            raise ConfigError("s.toml", "duration_s", "bad")
    assert list(tmp_path.iterdir()) == []


def test_given_sigint_while_the_results_are_put_in_place_then_they_are_put_whole(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    (out / "notes.txt").write_text("mine")  # the entry-by-entry path
    real = output._put

    def put_then_signal(src, dst, trash):
        os.kill(os.getpid(), signal.SIGINT)  # held back until every entry is in place
        real(src, dst, trash)

    monkeypatch.setattr(output, "_put", put_then_signal)
    with pytest.raises(Interrupted, match="are whole"):
        with staged(out) as tmp:
            _write(tmp, "new")
    assert (out / "results.json").read_text() == "new" and (out / "figures" / "a.png").read_text() == "new"
    assert not _leftovers(out)


def test_given_an_existing_folder_when_credentials_are_written_then_its_mode_is_left_alone(tmp_path):
    from qdelay_sitl.zenoh_security import generate_credentials

    d = tmp_path / "keep"
    d.mkdir()
    d.chmod(0o755)
    generate_credentials(d, ["uav1"])
    assert (d.stat().st_mode & 0o777) == 0o755
    fresh = tmp_path / "fresh"
    generate_credentials(fresh, ["uav1"])
    assert (fresh.stat().st_mode & 0o777) == 0o700
    with pytest.raises(ValueError, match="reserved"):
        generate_credentials(tmp_path / "x", ["fleet"])
