"""Multi-host: plant and gateway in two network namespaces (ip netns + veth), joined only by a Zenoh
router in the root namespace; both run as clients. Skipped, saying why, where namespaces are not allowed."""

from __future__ import annotations

import os
import shutil
import signal

import pytest
from _proc_helpers import PY, ZENOH, Procs, free_ports, hosts_joined_to_this_one, loopback_config, toml_value
from _proc_helpers import ip as _ip

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def two_hosts():
    tag = f"{os.getpid() % 100000}"
    with hosts_joined_to_this_one([f"qdp{tag}", f"qdg{tag}"], 100 + os.getpid() % 150) as hosts:
        yield {role: (ns, None, here.rsplit(".", 1)[0]) for role, (ns, here, _) in zip(("plant", "gateway"), hosts,
                                                                                      strict=True)}


def test_given_plant_and_gateway_on_separate_hosts_when_joined_by_router_then_lockstep_flight_completes(
    tmp_path, two_hosts
):
    (port,) = free_ports(1)
    p_ns, _, p_net = two_hosts["plant"]
    g_ns, _, g_net = two_hosts["gateway"]
    # the hosts cannot reach each other directly: only through the router's host
    assert _ip("-n", p_ns, "route", "get", f"{g_net}.2", check=False).returncode != 0
    cfg = loopback_config(tmp_path, "mh1", {"duration_s": 1.0, "sim": {"control_dt_s": 0.004}})
    client = str(ZENOH / "client.json5")
    with Procs(tmp_path) as procs:
        router = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", "--listen",
                                        f"tcp/0.0.0.0:{port}"])
        router.wait_for("router ready", 30)
        assert "reachable from other hosts" in router.text  # 0.0.0.0 is an explicit choice, and it says so
        gw = procs.gateway(cfg, "gateway", "--zenoh", client, "--connect", f"tcp/{g_net}.1:{port}",
                           "--listen", "none", prefix=["ip", "netns", "exec", g_ns])
        plant = procs.plant(cfg, "plant", "--zenoh", client, "--connect", f"tcp/{p_net}.1:{port}",
                            "--listen", "none", prefix=["ip", "netns", "exec", p_ns])
        assert plant.wait_exit(60) == 0, plant.text + gw.text
        gw.wait_for("plant liveliness lost", 10)
    assert "mode=client" in plant.text and f"{p_net}.1:{port}" in plant.text
    assert "flight done: 250/250 steps" in plant.text


def _veth(ns: str, veth: str, peer_ns: str, net: str) -> None:
    """A veth pair between ``ns`` (``{net}.2``) and ``peer_ns`` (``{net}.1``), both ends up."""
    _ip("link", "add", f"{veth}a", "type", "veth", "peer", "name", f"{veth}b")
    _ip("link", "set", f"{veth}a", "netns", peer_ns)
    _ip("link", "set", f"{veth}b", "netns", ns)
    _ip("-n", peer_ns, "addr", "add", f"{net}.1/24", "dev", f"{veth}a")
    _ip("-n", peer_ns, "link", "set", f"{veth}a", "up")
    _ip("-n", ns, "addr", "add", f"{net}.2/24", "dev", f"{veth}b")
    _ip("-n", ns, "link", "set", f"{veth}b", "up")


@pytest.fixture
def three_hosts():
    """Namespaces ``router``, ``plant`` and ``gateway``: the plant's and the gateway's each joined to the
    router's host by its own veth pair (no forwarding there), so plant and gateway reach only the router.
    Yields ``{role: (namespace, address of the router's host as that namespace sees it)}``."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command: cannot create network namespaces")
    tag = f"{os.getpid() % 100000}"
    octet = 100 + (os.getpid() + 77) % 150
    names = {"router": f"qdr{tag}", "plant": f"qdfp{tag}", "gateway": f"qdfg{tag}"}
    r = _ip("netns", "add", names["router"], check=False)
    if r.returncode != 0:
        print(f"SKIP reason: ip netns add failed: {r.stderr.strip()}")
        pytest.skip(f"network namespaces not allowed here: {r.stderr.strip()}")
    created = [names["router"]]
    try:
        _ip("-n", names["router"], "link", "set", "lo", "up")
        hosts = {"router": (names["router"], "127.0.0.1")}
        for k, role in enumerate(("plant", "gateway"), start=1):
            ns = names[role]
            _ip("netns", "add", ns)
            created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            net = f"10.{octet}.{k}"
            _veth(ns, f"qf{role[0]}{tag}", names["router"], net)
            hosts[role] = (ns, f"{net}.1")
        yield hosts
    finally:
        for ns in reversed(created):  # a namespace's veth ends go with it
            _ip("netns", "del", ns, check=False)


def test_given_a_two_vehicle_plant_and_its_gateway_on_hosts_joined_only_by_a_router_then_both_vehicles_fly(
    tmp_path, three_hosts
):
    """Issue 10: the router in one namespace, ``qdelay-plant --vehicles 2`` in a second, ``qdelay-gateway
    --vehicles 2`` in a third; both vehicles fly the paper's trajectory in real time, vehicle 2 with its own
    0.2 s command delay ([[vehicle]] table), and stay bounded."""
    import numpy as np

    from qdelay_sitl.console.settings import load_fleet
    from qdelay_sitl.tools.flight_result import result_from_logs

    (port,) = free_ports(1)
    r_ns, _ = three_hosts["router"]
    p_ns, p_router = three_hosts["plant"]
    g_ns, g_router = three_hosts["gateway"]
    gw_addr = g_router.rsplit(".", 1)[0] + ".2"  # the gateway's own address on its link to the router's host
    assert _ip("-n", p_ns, "route", "get", gw_addr, check=False).returncode != 0  # the plant cannot reach it
    start = [1.0, -1.0, 0.0]  # both on the trajectory's p_d(0) (the grid would start uav2 3 m off it)
    vehicles = [{}, {"position_enu_m": start, "delay": {"kind": "constant", "delay_s": 0.2}}]
    cfg = loopback_config(tmp_path, "uav1", {"duration_s": 6.0, "sim": {"control_dt_s": 0.004}},
                          scenario="table2/0", mode="realtime")
    cfg.write_text(f"vehicle = {toml_value(vehicles)}\n" + cfg.read_text())  # the [[vehicle]] tables, inline
    client = str(ZENOH / "client.json5")
    with Procs(tmp_path) as procs:
        router = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", "--listen", f"tcp/0.0.0.0:{port}"],
                             prefix=["ip", "netns", "exec", r_ns])
        router.wait_for("router ready", 30)
        gw = procs.gateway(cfg, "gateway", "--zenoh", client, "--connect", f"tcp/{g_router}:{port}", "--listen",
                           "none", "--vehicles", "2", prefix=["ip", "netns", "exec", g_ns])
        plant = procs.plant(cfg, "plant", "--zenoh", client, "--connect", f"tcp/{p_router}:{port}", "--listen",
                            "none", "--vehicles", "2", prefix=["ip", "netns", "exec", p_ns])
        assert plant.wait_exit(90) == 0, plant.text + gw.text
        gw.signal(signal.SIGTERM)
        assert gw.wait_exit(10) == 0, gw.text
    text = plant.text + gw.text
    assert "Traceback" not in text
    for v in ("uav1", "uav2"):
        assert f"plant up: vehicle {v}" in plant.text and f"gateway up: vehicle {v}" in gw.text
    fleet = load_fleet(cfg, 2)
    delays = []
    for cfg_v, scen in fleet:
        res = result_from_logs(scen, scen.controller.kind, scen.delay_on, cfg_v.plant.log, cfg_v.gateway.log,
                               "realtime")
        err = np.linalg.norm(res.p_enu_m - res.p_ref_enu_m, axis=1)
        ok = np.isfinite(err)
        assert not res.diverged, (cfg_v.vehicle_id, res.meta)
        assert ok.sum() > 0.9 * len(err) and err[ok].max() < 0.5, \
            f"{cfg_v.vehicle_id}: error up to {err[ok].max():.3f} m"
        delays.append(float(np.nanmedian(res.delay_s)))
        print(f"{cfg_v.vehicle_id}: largest error {err[ok].max():.3f} m, injected delay median {delays[-1]:.3f} s, "
              f"commands received {res.meta['link']['received']}, age p99 "
              f"{1e3 * res.meta['state_to_command_age_p99_s']:.1f} ms, failsafes {res.meta['failsafe_events']}")
    assert delays[0] == pytest.approx(0.0, abs=0.01) and delays[1] == pytest.approx(0.2, abs=0.01), delays
