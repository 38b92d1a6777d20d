"""Installed like a user installs it (issue 12): ``python -m build`` makes the sdist and the wheel, the wheel
goes alone into a fresh virtual environment outside the checkout, and from an empty folder of one's own
the console scripts run there: ``--version``, ``run table1/0``, ``reproduce --quick``, a scenario of one's
own built on a shipped one by name, a clear exit 2 for a name that does not exist, and ``up`` serving a
MAVLink heartbeat on 14550. Then, with only pytest added, the user-project example
(``examples/user_project``, copied to a temporary folder) passes with plain ``pytest``.

Nothing from the checkout may reach those runs: every subprocess starts in a temporary folder outside
the repository, with PATH stripped of the checkout's venv and no PYTHONPATH / PYTHON* / PYTEST* /
QDELAY_SITL_CONFIG_DIR variables, and a probe asserts that every module and the shipped configs come
from the fresh venv's site-packages. The build happens once per session (module fixtures) into a
temporary folder; pip downloads what its cache lacks (a fresh CI machine downloads the dependencies).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import time
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
PROJECT = PYPROJECT["project"]
VERSION = PROJECT["version"]
DIST = f"qdelay_sitl-{VERSION}"
PACKAGES = ("qdelay_sitl", "plant", "gateway")
USER_PROJECT = REPO / "examples" / "user_project"
GCS_PORTS_TCP = (7451, 7452)  # the shipped gcs SITL config's Zenoh peers (configs/zenoh/peer-*.json5)
GCS_PORT_UDP = 14550          # where up's gateway sends MAVLink for QGroundControl


@dataclass(frozen=True)
class Dists:
    wheel: Path
    sdist: Path


@dataclass(frozen=True)
class Venv:
    root: Path
    env: dict

    @property
    def bin(self) -> Path:
        return self.root / "bin"

    def run(self, argv: list[str], cwd: Path, timeout: float, **kw) -> subprocess.CompletedProcess:
        exe = argv[0] if os.sep in argv[0] else str(self.bin / argv[0])
        return subprocess.run([exe, *argv[1:]], cwd=cwd, env=self.env, capture_output=True, text=True,
                              timeout=timeout, **kw)


def _outside_checkout(p: Path) -> Path:
    p = p.resolve()
    assert p != REPO and REPO not in p.parents, f"{p} is inside the checkout"
    return p


def _clean_env(venv_root: Path | None) -> dict:
    """The environment of a user's shell: no variable that points Python, pytest or our config lookup at
    the checkout, and PATH without the checkout's venv."""
    drop = ("PYTHON", "PYTEST", "VIRTUAL_ENV", "QDELAY_", "CONDA_PREFIX")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)}
    path = [p for p in env.get("PATH", "").split(os.pathsep) if p and REPO not in Path(p).resolve().parents]
    if venv_root is not None:
        path.insert(0, str(venv_root / "bin"))
        env["VIRTUAL_ENV"] = str(venv_root)
    env["PATH"] = os.pathsep.join(path)
    env["PYTHONNOUSERSITE"] = "1"  # nor ~/.local
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="module")
def dists(tmp_path_factory) -> Dists:
    """``python -m build`` of the checkout (the sdist, then the wheel built from it, as a release does)."""
    out = _outside_checkout(tmp_path_factory.mktemp("dist"))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "build", "--outdir", str(out), str(REPO)], cwd=out,
                       env=_clean_env(None) | {"PATH": os.environ["PATH"]}, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    print(f"python -m build: {time.monotonic() - t0:.1f} s")
    wheels, sdists = list(out.glob("*.whl")), list(out.glob("*.tar.gz"))
    assert [w.name for w in wheels] == [f"{DIST}-py3-none-any.whl"], wheels
    assert [s.name for s in sdists] == [f"{DIST}.tar.gz"], sdists
    return Dists(wheels[0], sdists[0])


@pytest.fixture(scope="module")
def venv(dists, tmp_path_factory) -> Venv:
    """A fresh virtual environment (base interpreter, no system or user site) with only the wheel."""
    root = _outside_checkout(tmp_path_factory.mktemp("venv"))
    env = _clean_env(root)
    t0 = time.monotonic()
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", str(root)], check=True, env=env, timeout=120, cwd=root)
    r = subprocess.run([str(root / "bin" / "python"), "-m", "pip", "install", "--quiet", str(dists.wheel)],
                       env=env, capture_output=True, text=True, timeout=600, cwd=root)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    print(f"fresh venv + pip install of the wheel: {time.monotonic() - t0:.1f} s")
    return Venv(root, env)


@pytest.fixture
def project(tmp_path) -> Path:
    """An empty folder of one's own, outside the checkout."""
    d = _outside_checkout(tmp_path / "my-project")
    d.mkdir()
    return d


# ------------------------------------------------------------------------------------ what was built
def _wheel_names(dists: Dists) -> set[str]:
    with zipfile.ZipFile(dists.wheel) as z:
        return set(z.namelist())


def _source_files() -> set[str]:
    """Every file of the three packages in the checkout (configs included), as wheel paths."""
    out = set()
    for pkg in PACKAGES:
        for p in (REPO / pkg).rglob("*"):
            if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".nbi", ".nbc"):
                out.add(p.relative_to(REPO).as_posix())
    return out


def test_the_wheel_holds_every_package_file_and_config_and_nothing_of_the_checkout_else(dists):
    names = _wheel_names(dists)
    files = {n for n in names if not n.startswith(f"{DIST}.dist-info/")}
    src = _source_files()
    assert src - files == set(), f"missing from the wheel: {sorted(src - files)}"
    assert files - src == set(), f"in the wheel but not in the packages: {sorted(files - src)}"
    configs = sorted(n for n in files if n.startswith("qdelay_sitl/configs/"))
    kinds = {n.split("/")[2] for n in configs}
    assert {"vehicles", "controllers", "scenarios", "sitl", "zenoh", "mavlink", "delay"} <= kinds, kinds
    assert f"{DIST}.dist-info/licenses/LICENSE" in names
    print(f"wheel: {len(files)} package files, {len(configs)} configs ({', '.join(sorted(kinds))})")


def test_the_wheel_metadata_is_what_a_registry_accepts_and_matches_pyproject(dists):
    from packaging.metadata import Metadata
    from trove_classifiers import classifiers as known

    with zipfile.ZipFile(dists.wheel) as z:
        raw = z.read(f"{DIST}.dist-info/METADATA").decode()
        entry_points = z.read(f"{DIST}.dist-info/entry_points.txt").decode()
        license_text = z.read(f"{DIST}.dist-info/licenses/LICENSE").decode()
    meta = Metadata.from_email(raw, validate=True)  # raises on any field a registry would refuse
    assert str(meta.name) == "qdelay-sitl" and str(meta.version) == VERSION
    assert meta.license_expression == "MIT" and meta.license_files == ["LICENSE"]
    assert "MIT License" in license_text and license_text == (REPO / "LICENSE").read_text(encoding="utf-8")
    assert meta.summary and meta.description_content_type == "text/markdown"
    assert meta.description.strip() == (REPO / "README.md").read_text(encoding="utf-8").strip()
    assert str(meta.requires_python) == ">=3.11"
    assert meta.classifiers and set(meta.classifiers) <= known, set(meta.classifiers) - known
    assert not [c for c in meta.classifiers if c.startswith("License ::")], "PEP 639: license expression only"
    assert set(meta.project_urls) >= {"Homepage", "Repository", "Issues"}
    assert "qdelay-sitl = qdelay_sitl.cli:main" in entry_points
    assert "[pytest11]" in entry_points and "qdelay_sitl = qdelay_sitl.testing.plugin" in entry_points


def test_the_sdist_builds_the_wheel_and_carries_the_example_project_and_the_tests(dists):
    with tarfile.open(dists.sdist) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    for need in ("pyproject.toml", "README.md", "LICENSE", "PKG-INFO", "examples/user_project/pyproject.toml",
                 "examples/user_project/tests/test_vehicle_with_delay.py", "tests/test_wheel_install.py"):
        assert need in names, f"{need} not in the sdist"
    missing = {n for n in _source_files() if n not in names}
    assert not missing, f"package files missing from the sdist: {sorted(missing)}"


def test_the_dockerfile_copies_everything_pip_install_dot_needs():
    """docker/Dockerfile runs ``pip install .`` (into its build stage's venv) on what it copied: the
    packages (configs inside) and the files pyproject.toml refers to (readme, license files)."""
    text = (REPO / "docker" / "Dockerfile").read_text(encoding="utf-8")
    copied = set()
    for line in text.splitlines():
        if line.startswith("COPY "):
            copied.update(line.split()[1:-1])
    need = {"pyproject.toml", PROJECT["readme"], *PROJECT["license-files"], *PACKAGES}
    assert need <= copied, f"the Dockerfile does not copy {sorted(need - copied)}"
    # the build stage installs into its venv with the pinned versions: RUN /opt/venv/bin/pip install ... .
    assert re.search(r"^RUN \S*pip install (?:\S+ )*\.(\s|$)", text, re.M), "the image no longer installs ."


# ------------------------------------------------------------------------------------ the fresh venv
def test_nothing_from_the_checkout_reaches_the_fresh_venv(venv, project):
    probe = (
        "import json, sys, importlib.metadata as md, qdelay_sitl, plant, gateway\n"
        "from qdelay_sitl.config import paths as config_paths\n"
        "print(json.dumps({'files': [m.__file__ for m in (qdelay_sitl, plant, gateway)],\n"
        "  'configs': str(config_paths.shipped_dir()), 'roots': [str(r) for r in config_paths.config_roots()],\n"
        "  'path': sys.path, 'prefix': sys.prefix, 'dists': sorted(d.metadata['Name'] for d in md.distributions())}))\n"
    )
    r = venv.run(["python", "-c", probe], project, 60)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    site = Path(info["prefix"]).resolve()
    assert site == venv.root.resolve()
    for f in [*info["files"], info["configs"], *info["roots"]]:
        assert site in Path(f).resolve().parents, f"{f} is not from the fresh venv"
    for p in info["path"]:
        assert not p or REPO not in Path(p).resolve().parents and Path(p).resolve() != REPO, p
    assert "pytest-timeout" not in info["dists"] and "pytest" not in info["dists"], info["dists"]
    print(f"fresh venv: {len(info['dists'])} distributions, qdelay_sitl from {info['files'][0]}")


def test_version_matches_the_package_metadata(venv, project):
    r = venv.run(["qdelay-sitl", "--version"], project, 60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"qdelay-sitl {VERSION}"


def test_run_table1_0_from_an_empty_folder(venv, project):
    t0 = time.monotonic()
    r = venv.run(["qdelay-sitl", "run", "table1/0", "--figures", "--out", "r"], project, 240)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads((project / "r" / "results.json").read_text())["runs"]
    assert [x["scenario"] for x in res] == ["table1/0"] and not res[0]["diverged"]
    assert all(0.0 < v < 0.5 for v in res[0]["rmse_m"]), res[0]["rmse_m"]
    assert list((project / "r" / "figures").glob("*.png"))
    print(f"run table1/0 (cold JIT cache): {time.monotonic() - t0:.1f} s; {r.stdout.strip().splitlines()[-1]}")


def test_reproduce_quick_from_an_empty_folder(venv, project):
    t0 = time.monotonic()
    r = venv.run(["qdelay-sitl", "reproduce", "--quick", "--out", "results"], project, 240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((project / "results" / "results.json").read_text())
    assert len(doc["runs"]) == 33 and doc["headline_variant"] == "unknown_delay/position"  # 11 rows x 3
    assert (project / "results" / "report.md").is_file()
    print(f"reproduce --quick: {time.monotonic() - t0:.1f} s")


def test_an_own_scenario_builds_on_shipped_ones_by_name(venv, project):
    (project / "windy.toml").write_text(
        'include = "table1/0.3"\ncontroller = "robust"\nname = "windy"\ndisturbance = "paper"\nduration_s = 3.0\n')
    r = venv.run(["qdelay-sitl", "run", "windy.toml", "--out", "w"], project, 120)
    assert r.returncode == 0, r.stdout + r.stderr
    (run,) = json.loads((project / "w" / "results.json").read_text())["runs"]
    assert run["scenario"] == "windy" and run["row"] == "0.3" and not run["diverged"]


@pytest.mark.parametrize("argv, words", [
    (["qdelay-sitl", "run", "table9/0", "--out", "r"], ["no such scenario (names: ", "table1/0,"]),
    (["qdelay-sitl", "up", "--config", "gsc"], ["no such SITL config (names: ", "gcs"]),
], ids=["run", "up"])
def test_a_name_that_does_not_exist_is_exit_2_listing_the_names_that_do(venv, project, argv, words):
    r = venv.run(argv, project, 60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stdout + r.stderr
    assert all(w in r.stderr for w in words), r.stderr
    assert list(project.iterdir()) == []


def _port_free(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")


@pytest.mark.timeout(240)
def test_up_serves_a_px4_heartbeat_on_14550_and_stops_on_ctrl_c(venv, project):
    """The plain ``qdelay-sitl up`` (shipped gcs config, Zenoh peers on 7451/7452, MAVLink udpout to
    127.0.0.1:14550 and :14540), as a user starts it for QGroundControl."""
    from pymavlink.dialects.v20 import common as mav

    busy = [p for p in GCS_PORTS_TCP if not _port_free(socket.SOCK_STREAM, p)]
    assert not busy, f"TCP ports {busy} are in use by another process: stop it (the default up needs them)"
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        gcs.bind(("127.0.0.1", GCS_PORT_UDP))  # what QGroundControl's UDP AutoConnect listens on
    except OSError:
        gcs.close()
        pytest.fail(f"UDP {GCS_PORT_UDP} is in use by another process (a ground station?): stop it")
    gcs.settimeout(0.5)
    log = project / "up.log"
    t0 = time.monotonic()
    with open(log, "wb") as fh:
        up = subprocess.Popen([str(venv.bin / "qdelay-sitl"), "up", "--out", "out"], cwd=project, env=venv.env,
                              stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    pids: dict[str, int] = {}
    try:
        deadline = time.monotonic() + 180.0  # the plant's and gateway's JIT kernels compile on first start
        while "plant up" not in log.read_text(errors="replace"):
            assert up.poll() is None, log.read_text(errors="replace")
            assert time.monotonic() < deadline, "plant not up within 180 s:\n" + log.read_text(errors="replace")
            time.sleep(0.2)
        t_up = time.monotonic() - t0
        pids = {m[0]: int(m[1]) for m in re.findall(r"started (\w+) \(pid (\d+)\)", log.read_text())}
        parser = mav.MAVLink(None)
        hb = None
        deadline = time.monotonic() + 10.0
        while hb is None and time.monotonic() < deadline:
            try:
                data, _ = gcs.recvfrom(4096)
            except TimeoutError:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    hb = msg
        assert hb is not None, "no HEARTBEAT on 127.0.0.1:14550 within 10 s of the plant up:\n" + log.read_text()
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED  # landed and disarmed
        up.send_signal(signal.SIGINT)  # Ctrl-C
        t_stop = time.monotonic()
        assert up.wait(10) == 0, log.read_text()
        stop_s = time.monotonic() - t_stop
    finally:
        gcs.close()
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait(5)
    text = log.read_text()
    assert set(pids) == {"plant", "gateway"}, text
    assert not [p for p in pids.values() if _pid_alive(p)], f"children left: {pids}"
    assert "did not stop" not in text, text
    for f in ("plant.npz", "gateway.npz"):
        assert (project / "out" / f).is_file(), f"{f} not written:\n{text}"
    assert len(list((project / "out").glob("mavlink-*.tlog"))) == 1, f"no session tlog written:\n{text}"
    print(f"up: plant up after {t_up:.1f} s, PX4 heartbeat on {GCS_PORT_UDP}, stopped in {stop_s:.2f} s")


@pytest.fixture(scope="module")
def venv_with_pytest(venv) -> Venv:
    """The fresh venv plus pytest, as ``pip install qdelay-sitl pytest`` leaves it (no pytest-timeout)."""
    r = subprocess.run([str(venv.bin / "python"), "-m", "pip", "install", "--quiet", "pytest>=8"],
                       env=venv.env, capture_output=True, text=True, timeout=300, cwd=venv.root)
    assert r.returncode == 0, r.stderr[-3000:]
    return venv


@pytest.mark.timeout(300)
def test_the_user_project_example_passes_with_plain_pytest(venv_with_pytest, tmp_path):
    v = venv_with_pytest
    proj = _outside_checkout(tmp_path / "my-vehicle-tests")
    shutil.copytree(USER_PROJECT, proj, ignore=shutil.ignore_patterns("__pycache__", ".pytest_cache"))
    r = v.run(["python", "-c", "import importlib.util as u; print(u.find_spec('pytest_timeout'))"], proj, 60)
    assert r.stdout.strip() == "None", "pytest-timeout is installed: the example would not prove it needs none"
    markers = v.run(["pytest", "--markers"], proj, 120)
    assert "@pytest.mark.sitl(" in markers.stdout, markers.stdout + markers.stderr
    t0 = time.monotonic()
    r = v.run(["pytest"], proj, 280)
    out = r.stdout + r.stderr
    assert r.returncode == 0 and re.search(r"\b1 passed\b", out), out
    assert "PytestUnknownMarkWarning" not in out and "Unknown pytest.mark" not in out, out
    print(f"user project example: plain pytest {time.monotonic() - t0:.1f} s: {out.strip().splitlines()[-1]}")
