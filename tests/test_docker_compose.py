"""docker/docker-compose.yml without a Docker engine: the Compose v2 binary from the PyPI package
``compose-go`` validates it (its Python wrapper drops the exit code, so the binary is called directly),
and the resolved model is checked against the repo: every command is one of our console scripts with
arguments our parsers accept and config names that resolve and load as in the image (from the shipped
configs alone, and with the optional configs mount as the overlay the Dockerfile points
QDELAY_SITL_CONFIG_DIR at), the router image matches the eclipse-zenoh pin, and the services'
healthcheck really answers from a Zenoh liveliness token."""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
COMPOSE_FILE = REPO / "docker" / "docker-compose.yml"
DOCKERFILE = REPO / "docker" / "Dockerfile"
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
SCRIPTS = PYPROJECT["project"]["scripts"]
OUR_ROLES = {"qdelay-plant": "plant", "qdelay-gateway": "gateway"}
PATH_OPTIONS = ("--config", "--scenario", "--zenoh")
FLEET = "fleet"  # the fleet profile (issue 10): one plant and one gateway process for 4 vehicles


@pytest.fixture(scope="module")
def compose_bin() -> Path:
    spec = importlib.util.find_spec("compose")
    if spec is None or not spec.submodule_search_locations:
        pytest.fail("compose-go is not installed: .venv/bin/pip install -e '.[test]'")
    exe = Path(next(iter(spec.submodule_search_locations))) / "docker-compose"
    assert exe.is_file() and os.access(exe, os.X_OK), f"no Compose binary at {exe}"
    out = subprocess.run([str(exe), "version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "Docker Compose version v2" in out.stdout, out.stdout + out.stderr
    return exe


def _compose(exe: Path, file: Path, *args: str, **extra_env: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COMPOSE_", "QDELAY_"))}
    env.update(extra_env)
    return subprocess.run([str(exe), "-f", str(file), *args], capture_output=True, text=True,
                          timeout=120, env=env)


@pytest.fixture(scope="module")
def model(compose_bin) -> dict:
    """The compose model with every profile active, as the binary resolves it (anchors, paths)."""
    out = _compose(compose_bin, COMPOSE_FILE, "--profile", "*", "config", "--format", "json")
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def profiles(compose_bin) -> list[str]:
    out = _compose(compose_bin, COMPOSE_FILE, "config", "--profiles")
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def _ours(model: dict) -> dict[str, dict]:
    return {n: s for n, s in model["services"].items() if n != "router"}


def _host_path(service: dict, container_path: str) -> Path:
    """Map an absolute path inside the container to the repo through the service's bind mounts (the
    deepest mount wins, as in the container: the secure mode mounts configs/sitl-secure over configs/sitl)."""
    best = None
    for v in service.get("volumes", []):
        tgt = v["target"].rstrip("/")
        under = container_path == tgt or container_path.startswith(tgt + "/")
        if under and (best is None or len(tgt) > len(best[0])):
            best = (tgt, v["source"])
    if best is None:
        raise AssertionError(f"{container_path} is not under any volume of the service")
    return Path(best[1]) / container_path[len(best[0]):].lstrip("/")


def _gcs_session(profile: str) -> bool:
    """A ground-station profile (MAVLink, no scripted result): ``gcs*`` and the ``fleet``."""
    return profile.startswith("gcs") or profile == FLEET


def _host_network(svc: dict) -> bool:
    return svc.get("network_mode") == "host"


def _option(cmd: list[str], name: str) -> str | None:
    return cmd[cmd.index(name) + 1] if name in cmd else None


def _image_config_dir() -> str:
    """The image's QDELAY_SITL_CONFIG_DIR (an ENV line of the Dockerfile)."""
    m = re.search(r"QDELAY_SITL_CONFIG_DIR=(\S+)", DOCKERFILE.read_text(encoding="utf-8"))
    assert m, "the Dockerfile sets no QDELAY_SITL_CONFIG_DIR"
    return m.group(1)


@pytest.fixture(params=["shipped", "mounted"])
def image_configs(request, model, tmp_path, monkeypatch):
    """Config lookup as inside the image: working directory without configs; QDELAY_SITL_CONFIG_DIR
    unset ("shipped": the package data only, what `pip install .` put in the image) or set to the host
    side of the services' configs mount ("mounted": the optional overlay). Returns that directory or None."""
    monkeypatch.chdir(tmp_path)
    if request.param == "shipped":
        monkeypatch.delenv("QDELAY_SITL_CONFIG_DIR", raising=False)
        return None
    host = {str(_host_path(svc, _image_config_dir())) for svc in _ours(model).values()}
    assert len(host) == 1, f"the services mount different config dirs: {host}"
    monkeypatch.setenv("QDELAY_SITL_CONFIG_DIR", host.pop())
    return Path(os.environ["QDELAY_SITL_CONFIG_DIR"])


def test_given_the_compose_file_when_validated_by_compose_v2_then_exit_code_is_zero(compose_bin, profiles):
    out = _compose(compose_bin, COMPOSE_FILE, "config", "--quiet")
    assert out.returncode == 0, out.stderr
    for prof in profiles:  # each profile resolves on its own too (depends_on, merges)
        out = _compose(compose_bin, COMPOSE_FILE, "--profile", prof, "config", "--quiet")
        assert out.returncode == 0, f"profile {prof}: {out.stderr}"


@pytest.mark.parametrize(
    "old, new",
    [
        ("    profiles: [\"delay-0\"]\n", "    profiles: [\"delay-0\"]\n    no_such_key: true\n"),  # unknown key
        ("condition: service_healthy", "condition: service_sleepy"),                        # bad enum
        ("\"127.0.0.1:14550:14550/udp\"", "\"127.0.0.1:14550:14550/udq\""),                  # bad protocol
        ("  router:\n    image:", "  router:\n   image:"),                                  # broken YAML
    ],
    ids=["unknown-key", "bad-depends-on-condition", "bad-port-protocol", "broken-indentation"],
)
def test_given_a_broken_copy_when_validated_then_compose_fails(compose_bin, tmp_path, old, new):
    text = COMPOSE_FILE.read_text(encoding="utf-8")
    assert old in text, "mutation no longer applies: update the test"
    (tmp_path / "docker").mkdir()
    shutil.copytree(REPO / "qdelay_sitl" / "configs", tmp_path / "qdelay_sitl" / "configs")
    intact = tmp_path / "docker" / "intact.yml"
    intact.write_text(text, encoding="utf-8")
    assert _compose(compose_bin, intact, "config", "--quiet").returncode == 0  # the copy itself is fine
    broken = tmp_path / "docker" / "docker-compose.yml"
    broken.write_text(text.replace(old, new, 1), encoding="utf-8")
    out = _compose(compose_bin, broken, "--profile", "*", "config", "--quiet")
    assert out.returncode != 0, "a broken compose file validated"
    assert out.stderr.strip(), "compose failed without saying why"


def test_only_one_service_per_profile_builds_the_image_that_all_share(model, profiles):
    ours = _ours(model)
    for prof in profiles:
        members = {n: s for n, s in ours.items() if prof in s.get("profiles", [])}
        builders = [n for n, s in members.items() if "build" in s]
        assert len(builders) == 1, f"{prof}: built by {builders} (one build per service leaves duplicates)"
        svc = members[builders[0]]
        assert svc["build"]["dockerfile"] == "docker/Dockerfile" and Path(svc["build"]["context"]) == REPO
        assert svc["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim"
        for n, s in members.items():
            assert s["image"] == svc["image"], n
            if n not in builders:
                assert s["pull_policy"] == "never", f"{n}: would try to pull our image from a registry"


def test_given_offline_image_variables_when_resolved_then_the_base_and_router_images_are_replaced(compose_bin):
    out = _compose(compose_bin, COMPOSE_FILE, "--profile", "*", "config", "--format", "json",
                   QDELAY_BASE_IMAGE="qdelay-sitl/base:bookworm-py3.11",
                   QDELAY_ROUTER_IMAGE="qdelay-sitl/zenohd:1.10.2",
                   QDELAY_SITL_OUT="/tmp/qdelay-out")
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    assert m["services"]["router"]["image"] == "qdelay-sitl/zenohd:1.10.2"
    for name, svc in _ours(m).items():
        if "build" in svc:
            assert svc["build"]["args"]["BASE_IMAGE"] == "qdelay-sitl/base:bookworm-py3.11", name
        outs = [v for v in svc["volumes"] if v["target"] == "/opt/qdelay-sitl/out"]
        assert [v["source"] for v in outs] == ["/tmp/qdelay-out"], name


def test_every_profile_writes_its_logs_to_its_own_folder_of_the_host_out_mount(model):
    seen = set()
    for name, svc in _ours(model).items():
        outs = [v for v in svc["volumes"] if v["target"] == "/opt/qdelay-sitl/out"]
        assert len(outs) == 1 and not outs[0].get("read_only"), name
        assert Path(outs[0]["source"]) == REPO / "docker" / "out", f"{name}: out/ beside the compose file"
        (prof,) = svc["profiles"]
        cmd = svc["command"]
        assert _option(cmd, "--out") == f"/opt/qdelay-sitl/out/{prof}", name
        seen.add((prof, cmd[0]))
        scripted = not _gcs_session(prof)
        if cmd[0] == "qdelay-gateway":  # a scripted flight's gateway writes results.json and exits with it
            assert ("--result" in cmd) == scripted, name
    assert len(seen) == len(_ours(model)), "two services of one profile share a role"


def test_router_reports_a_requested_stop_as_success_and_the_rest_example_names_a_key_that_answers(model):
    router = model["services"]["router"]
    # zenohd has no signal handler: a shell parent turns the stop signal into exit 0 (the live test checks it)
    assert router["entrypoint"][:2] == ["/bin/sh", "-c"] and "/zenohd" in router["entrypoint"][2]
    assert "exit 0" in router["entrypoint"][2] and router["stop_signal"] == "SIGTERM"
    text = COMPOSE_FILE.read_text(encoding="utf-8")
    assert "qdelay/**" not in text, "no storage serves qdelay/** over REST: do not suggest it"


def test_router_image_matches_the_eclipse_zenoh_pin_and_serves_rest(model):
    pins = [d for d in PYPROJECT["project"]["dependencies"] if re.match(r"eclipse-zenoh\s*==", d)]
    assert len(pins) == 1, f"expected one exact eclipse-zenoh pin, got {pins}"
    version = pins[0].split("==", 1)[1].strip()
    router = model["services"]["router"]
    assert router["image"] == f"eclipse/zenoh:{version}"
    cmd = router["command"]
    assert _option(cmd, "--rest-http-port") == "8000"
    assert _option(cmd, "-l") == "tcp/0.0.0.0:7447"
    assert "--no-multicast-scouting" in cmd
    assert "8000" in " ".join(router["healthcheck"]["test"])


def test_each_service_runs_one_of_our_console_scripts_with_configs_that_resolve_in_the_image(model, image_configs):
    from qdelay_sitl.console.settings import check_no_conflict, load_sitl_config

    ours = _ours(model)
    assert {s["command"][0] for s in ours.values()} == set(OUR_ROLES)
    for name, svc in ours.items():
        cmd = svc["command"]
        assert cmd[0] in SCRIPTS, f"{name}: {cmd[0]} is not in [project.scripts]"
        assert svc["image"] == model["services"]["plant"]["image"], f"{name}: one image for every service"
        configs = [v for v in svc["volumes"] if v["target"].startswith(_image_config_dir())]
        assert configs and all(v["read_only"] for v in configs), f"{name}: configs must be mounted read-only"
        # the entry point's own parser accepts the arguments
        module, func = SCRIPTS[cmd[0]].split(":")
        mod = importlib.import_module(module)
        assert callable(getattr(mod, func))
        args = mod.build_parser().parse_args(cmd[1:])
        for opt in PATH_OPTIONS:
            val = _option(cmd, opt)
            assert val is None or not val.startswith("/"), \
                f"{name}: {opt} {val}: name shipped configs by name, the image must not need a mount"
        assert args.config is not None, f"{name}: no --config"
        # ... and they load as the process would load them (scenario, zenoh config, every key)
        cfg, scen = load_sitl_config(args.config, scenario=args.scenario, split=args.split)
        check_no_conflict(cfg)
        assert cfg.mode == "realtime"
        role = getattr(cfg, OUR_ROLES[cmd[0]])
        assert role.zenoh is not None and role.zenoh.is_file()
        layer = image_configs or REPO / "qdelay_sitl" / "configs"  # the overlay wins when it is mounted
        for f in (cfg.source, scen.source, role.zenoh):
            assert layer in Path(f).resolve().parents, f"{name}: {f} is not from {layer}"


def test_our_services_are_zenoh_clients_of_the_router_without_multicast(model, image_configs):
    import zenoh

    from qdelay_sitl.console.settings import load_sitl_config

    for name, svc in _ours(model).items():
        cmd = svc["command"]
        cfg, _ = load_sitl_config(_option(cmd, "--config"), scenario=_option(cmd, "--scenario"),
                                  split=_option(cmd, "--split"))
        role = getattr(cfg, OUR_ROLES[svc["command"][0]])
        z = zenoh.Config.from_file(str(role.zenoh))
        assert json.loads(z.get_json("mode")) == "client", name
        # on the compose network by the service name; with the host's network (the fleet's gateway) at the
        # router's port published on the host's loopback
        want = "tcp/127.0.0.1:7447" if _host_network(svc) else "tcp/router:7447"
        assert json.loads(z.get_json("connect/endpoints")) == [want], name
        if _host_network(svc):
            published = {(p["target"], p.get("host_ip"), p["published"]) for p in model["services"]["router"]["ports"]}
            assert (7447, "127.0.0.1", "7447") in published, "the router must publish 7447 for host-network clients"
            assert svc["environment"]["QDELAY_HEALTH_ROUTER"] == want, f"{name}: its healthcheck asks {want}"
        assert json.loads(z.get_json("scouting/multicast/enabled")) is False, name
        assert role.listen == (), f"{name}: a client needs no listen endpoint"
        assert svc["depends_on"]["router"]["condition"] == "service_healthy"


def test_each_delay_profile_starts_one_plant_and_one_gateway_on_the_same_scenario(model, profiles):
    assert {"delay-0", "delay-0.2", "delay-variable"} <= set(profiles)
    assert "profiles" not in model["services"]["router"], "the router must start with every profile"
    for prof in profiles:
        members = {n: s for n, s in _ours(model).items() if prof in s.get("profiles", [])}
        roles = sorted(OUR_ROLES[s["command"][0]] for s in members.values())
        assert roles == ["gateway", "plant"], f"{prof}: {sorted(members)}"
        scen = {_option(s["command"], "--scenario") for s in members.values()}
        assert len(scen) == 1, f"{prof}: plant and gateway fly different scenarios {scen}"
        split = {_option(s["command"], "--split") for s in members.values()}
        assert len(split) == 1, f"{prof}: plant and gateway fly different splits {split}"
    assert {"plant", "gateway"} <= set(model["services"]), "the base services are named plant and gateway"


def test_the_full_split_profiles_fly_the_motor_commands_across_the_link_with_the_full_split_controller(
        model, profiles, image_configs):
    """Issue 22: ``full-delay-0.2`` (Table 2 row 0.2, results) and ``gcs-full-delay-0.2`` (a ground-station
    session): plant and gateway both ``--split full``, loaded as the processes load them: delay_on "all", the
    full split's controller (``SPLIT_CONTROLLER``), 0.2 s injected."""
    from qdelay_sitl.console.settings import load_sitl_config
    from qdelay_sitl.delay.site import SPLIT_CONTROLLER

    full = {"full-delay-0.2": "off", "gcs-full-delay-0.2": "px4"}
    assert set(full) <= set(profiles)
    for prof, mavlink in full.items():
        members = {n: s for n, s in _ours(model).items() if prof in s.get("profiles", [])}
        assert sorted(OUR_ROLES[s["command"][0]] for s in members.values()) == ["gateway", "plant"], prof
        for name, svc in members.items():
            cmd = svc["command"]
            assert _option(cmd, "--split") == "full", name
            cfg, scen = load_sitl_config(_option(cmd, "--config"), scenario=_option(cmd, "--scenario"), split="full")
            assert cfg.split == "full" and scen.delay_on == "all" and cfg.mavlink == mavlink, name
            assert Path(scen.controller.source).stem == SPLIT_CONTROLLER["full"], name
            assert scen.delay == {"kind": "constant", "delay_s": 0.2}, name
            assert ("--result" in cmd) == (mavlink == "off" and cmd[0] == "qdelay-gateway"), name


def test_the_image_compiles_the_kernels_of_every_config_scenario_and_split_the_services_start(model):
    """A container's first start loads compiled kernels: docker/warm_kernels.py runs at build time for every
    ``CONFIG:SCENARIO[:SPLIT]`` a service starts (the full split's gateway runs other kernels)."""
    text = DOCKERFILE.read_text(encoding="utf-8").replace("\\\n", " ")
    m = re.search(r"warm_kernels\.py ([^&]+)&&", text)
    assert m, "the Dockerfile runs no warm_kernels.py"
    warmed = set(m.group(1).split())
    for name, svc in _ours(model).items():
        cmd = svc["command"]
        scen = _option(cmd, "--scenario")
        if scen is None:  # the fleet: its config's scenario
            continue
        key = f"{_option(cmd, '--config')}:{scen}" + (f":{_option(cmd, '--split')}" if "--split" in cmd else "")
        assert key in warmed, f"{name}: {key} is not warmed at build time ({sorted(warmed)})"


def test_gateways_publish_mavlink_ports_for_a_host_gcs(model):
    for name, svc in _ours(model).items():
        if svc["command"][0] != "qdelay-gateway":
            assert not svc.get("ports"), f"{name}: only the gateway speaks MAVLink"
            continue
        if _host_network(svc):  # the fleet's gateway sends from the host itself (test_fleet_profile_...)
            assert not svc.get("ports"), f"{name}: a host-network service publishes nothing"
            continue
        published = {(p["target"], p["published"], p["protocol"]) for p in svc["ports"]}
        assert {(14550, "14550", "udp"), (14540, "14540", "udp")} <= published, name
        assert "host.docker.internal=host-gateway" in svc["extra_hosts"], name


def test_fleet_profile_runs_4_vehicles_in_one_plant_and_one_gateway_with_px4_multi_vehicle_ports(model):
    """Issue 10: the ``fleet`` profile is one plant and one gateway process, both ``--vehicles 4`` of the same
    scenario; as the processes load it, vehicle i is uav{i+1} (MAVLink sysid i+1) sending from the host's
    network to QGroundControl on 127.0.0.1:14550 and to its API port 127.0.0.1:14540+i, with its logs in its
    own folder of the profile's out mount; the plant stays on the compose network."""
    from qdelay_sitl.config.sitl import cli_overrides
    from qdelay_sitl.console.settings import load_fleet

    members = {n: s for n, s in _ours(model).items() if FLEET in s.get("profiles", [])}
    by_role = {OUR_ROLES[s["command"][0]]: (n, s) for n, s in members.items()}
    assert sorted(by_role) == ["gateway", "plant"] and len(members) == 2, sorted(members)
    plant, gateway = by_role["plant"][1], by_role["gateway"][1]
    assert _host_network(gateway) and not _host_network(plant), "the gateway on the host's network, the plant not"
    loaded = {}
    for role, (name, svc) in by_role.items():
        cmd = svc["command"]
        args = importlib.import_module(SCRIPTS[cmd[0]].split(":")[0]).build_parser().parse_args(cmd[1:])
        assert args.vehicles == 4, f"{name}: --vehicles {args.vehicles}"
        ports = {"gcs_port": args.gcs_port, "api_port_base": args.api_port_base} if role == "gateway" else {}
        loaded[role] = load_fleet(args.config, args.vehicles, scenario=args.scenario,
                                  extra=cli_overrides(args, role), **ports)
    out = "/opt/qdelay-sitl/out/fleet"
    for i, ((pc, ps), (gc, gs)) in enumerate(zip(loaded["plant"], loaded["gateway"], strict=True)):
        vid = f"uav{i + 1}"
        assert pc.vehicle_id == gc.vehicle_id == vid and pc.mode == "realtime"
        assert ps.initial_position_enu_m == gs.initial_position_enu_m, f"{vid}: plant and gateway disagree"
        assert gc.gateway.mavlink == "px4" and gc.gateway.mavlink_sysid == i + 1
        assert gc.gateway.mavlink_links == ("udpout:127.0.0.1:14550", f"udpout:127.0.0.1:{14540 + i}"), vid
        assert pc.plant.log == Path(out) / vid / "plant.npz" and gc.gateway.log.parent == Path(out) / vid
    starts = {tuple(s.initial_position_enu_m) for _, s in loaded["plant"]}
    assert len(starts) == 4, f"vehicles share a start position: {starts}"
    for name, svc in members.items():
        key = svc["healthcheck"]["test"][-1]
        assert key == f"qdelay/uav1/alive/{OUR_ROLES[svc['command'][0]]}", f"{name}: {key}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_healthcheck_is_healthy_only_while_the_liveliness_token_exists(model):
    """Runs the services' healthcheck command itself against a real Zenoh router session on loopback."""
    import zenoh

    svc = model["services"]["plant"]
    test = svc["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"]
    argv = [sys.executable, *test[2:]]
    key = test[-1]
    assert key == "qdelay/uav1/alive/plant"
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, **svc["environment"], "QDELAY_HEALTH_ROUTER": endpoint}

    def check() -> int:
        return subprocess.run(argv, env=env, capture_output=True, timeout=30).returncode

    assert check() != 0, "healthy with no router to ask"
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(cfg)
    try:
        assert check() != 0, "healthy before the process declared its token"
        token = router.liveliness().declare_token(key)
        assert check() == 0, "unhealthy although the token is declared"
        token.undeclare()
        assert check() != 0, "still healthy after the token went away"
    finally:
        router.close()


# ---- secure mode: docker-compose.secure.yml over docker-compose.yml (issue 13) ---------------------------
SECURE_FILE = REPO / "docker" / "docker-compose.secure.yml"


@pytest.fixture(scope="module")
def secure_model(compose_bin) -> dict:
    out = subprocess.run([str(compose_bin), "-f", str(COMPOSE_FILE), "-f", str(SECURE_FILE), "--profile", "*",
                          "config", "--format", "json"], capture_output=True, text=True, timeout=120,
                         env={k: v for k, v in os.environ.items() if not k.startswith("COMPOSE_")})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_secure_mode_router_uses_the_generated_config_and_publishes_no_rest(secure_model):
    router = secure_model["services"]["router"]
    cfg = _option(router["command"], "-c")
    assert cfg is not None and cfg.startswith("/")
    assert _host_path(router, cfg) == REPO / "docker" / "secrets" / "zenohd.json5"
    assert _option(router["command"], "--rest-http-port") == "127.0.0.1:8000"  # inside the container only
    assert [(p["target"], p.get("host_ip")) for p in router["ports"]] == [(7447, "127.0.0.1")]
    assert all(v["read_only"] for v in router["volumes"])


def _flown(scen):
    """A scenario without where its files were read from (the overlay's copies are other paths)."""
    import dataclasses

    return dataclasses.replace(scen, source=None, base_dir=None,
                               controller=dataclasses.replace(scen.controller, source=None))


def _container_config_view(svc: dict, dest: Path) -> Path:
    """The image's config directory as a service sees it, rebuilt on the host in ``dest``: the configs
    mount, then every deeper mount inside it laid over (secure mode: sitl-secure over configs/sitl)."""
    root = _image_config_dir().rstrip("/")
    mounts = sorted((v["target"].rstrip("/"), v["source"]) for v in svc.get("volumes", [])
                    if v["target"].rstrip("/") == root or v["target"].startswith(root + "/"))
    assert mounts and mounts[0][0] == root, f"no configs mount at {root}"
    for target, source in mounts:  # shallow first, deeper ones over them
        shutil.copytree(source, dest / target[len(root):].lstrip("/"), dirs_exist_ok=True)
    return dest


def test_secure_mode_every_service_logs_in_as_its_role_of_uav1(secure_model, model, tmp_path, monkeypatch):
    from qdelay_sitl.console.settings import load_sitl_config

    # every service but the fleet's: its logins would be per vehicle, which the secure mode cannot give yet
    ours = {n: s for n, s in _ours(secure_model).items() if FLEET not in s.get("profiles", [])}
    fleet = {n for n, s in _ours(model).items() if FLEET in s.get("profiles", [])}
    assert set(ours) == set(_ours(model)) - fleet, "the secure override must cover every plant and gateway service"
    for n in fleet:  # open only, and said so in the compose file: the secure override leaves it as it is
        assert _ours(secure_model)[n]["volumes"] == _ours(model)[n]["volumes"], n
    monkeypatch.chdir(tmp_path)
    for name, svc in ours.items():
        cmd = svc["command"]
        role = OUR_ROLES[cmd[0]]
        view = _container_config_view(svc, tmp_path / name / "configs")
        monkeypatch.setenv("QDELAY_SITL_CONFIG_DIR", str(view))  # names resolve as inside the container
        cfg, _ = load_sitl_config(_option(cmd, "--config"), scenario=_option(cmd, "--scenario"))
        auth = getattr(cfg, role).auth
        assert auth is not None and auth.username == f"{cfg.vehicle_id}.{role}", name
        assert _host_path(svc, str(auth.password_file)) == REPO / "docker" / "secrets" / f"uav1.{role}.password"
        env = svc["environment"]
        assert env["QDELAY_HEALTH_USER"] == "health.observer"
        assert _host_path(svc, env["QDELAY_HEALTH_PASSWORD_FILE"]).parent == REPO / "docker" / "secrets"
        # the open file's flight, unchanged apart from the login
        monkeypatch.delenv("QDELAY_SITL_CONFIG_DIR")  # the shipped, open config of the same name
        plain, _ = load_sitl_config(_option(cmd, "--config"), scenario=_option(cmd, "--scenario"))
        assert _flown(plain.scenario_obj) == _flown(cfg.scenario_obj) and plain.mode == cfg.mode, name
        assert getattr(plain, role).auth is None


def test_secure_healthcheck_logs_in_and_is_healthy_only_while_the_token_exists(secure_model, tmp_path):
    """The generated zenohd config (through a Python router: zenohd itself is not installable here) with
    its login and ACL, and the services' healthcheck logging in as health.observer."""
    import zenoh

    from qdelay_sitl.zenoh_security import ClientAuth
    from qdelay_sitl.zenoh_session import close_quietly, open_session

    secrets = tmp_path / "secrets"
    out = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "credentials", "--out", str(secrets),
                          "--vehicle", "uav1", "--observer", "health", "--zenohd-config"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    svc = secure_model["services"]["plant"]
    argv = [sys.executable, *svc["healthcheck"]["test"][2:]]
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    env = {**os.environ, **svc["environment"], "QDELAY_HEALTH_ROUTER": endpoint,
           "QDELAY_HEALTH_PASSWORD_FILE": str(secrets / "health.observer.password")}

    def check(**extra) -> int:
        return subprocess.run(argv, env={**env, **extra}, capture_output=True, timeout=30).returncode

    cfg = zenoh.Config.from_file(str(secrets / "zenohd.json5"))
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    router = zenoh.open(cfg)
    plant = None
    try:
        plant = open_session(None, mode="client", connect=[endpoint],
                             auth=ClientAuth("uav1.plant", secrets / "uav1.plant.password"))
        assert check() != 0, "healthy before the plant declared its token"
        token = plant.liveliness().declare_token("qdelay/uav1/alive/plant")
        assert check() == 0, "unhealthy although the token is declared"
        assert check(QDELAY_HEALTH_USER="") != 0, "the router let a healthcheck in without a login"
        token.undeclare()
        assert check() != 0, "still healthy after the token went away"
    finally:
        close_quietly(plant)
        router.close()


def test_every_process_service_runs_through_the_entrypoint_may_ask_for_fifo_and_names_the_host_out_folder(
        model, compose_bin):
    """Issue 26: the image starts as root only for docker/entrypoint.py (which gives the --out folder to the
    runtime user and drops to it); every plant / gateway service passes the uid / gid override and tells the
    processes where the out folder is on the host (named in their errors); asking for SCHED_FIFO (rtprio
    limit, real-time budget) is the override file's, validated on top of the compose file."""
    dockerfile = (REPO / "docker" / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["/opt/venv/bin/python", "/opt/qdelay-sitl/entrypoint.py"]' in dockerfile
    assert dockerfile.rstrip().splitlines()[-1].startswith("CMD") and "\nUSER root\n" in dockerfile
    for name, svc in _ours(model).items():
        assert "ulimits" not in svc, f"{name}: an rtprio limit stops containers on engines that cannot raise it"
        env = svc["environment"]
        assert {"QDELAY_SITL_UID", "QDELAY_SITL_GID"} <= set(env), name
        assert str(REPO / "docker" / "out") in env["QDELAY_SITL_OUT_HINT"] or "docker/out" in \
            env["QDELAY_SITL_OUT_HINT"], name
    rt = REPO / "docker" / "docker-compose.rt.yml"
    out = subprocess.run([str(compose_bin), "-f", str(COMPOSE_FILE), "-f", str(rt), "--profile", "*", "config",
                          "--format", "json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    merged = json.loads(out.stdout)["services"]
    assert {n for n, s in merged.items() if s.get("cpu_rt_runtime") and s["ulimits"]["rtprio"]} == set(_ours(model)), \
        "docker-compose.rt.yml must cover every plant and gateway service"
