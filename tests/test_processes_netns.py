"""Multi-host: plant and gateway in two network namespaces (ip netns + veth), joined only by a Zenoh
router in the root namespace; both run as clients. Skipped, saying why, where namespaces are not allowed."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest
from _proc_helpers import PY, ZENOH, Procs, free_ports, loopback_config

pytestmark = pytest.mark.timeout(120)


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


@pytest.fixture
def two_hosts():
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command: cannot create network namespaces")
    tag = f"{os.getpid() % 100000}"
    octet = 100 + os.getpid() % 150
    hosts = {"plant": (f"qdp{tag}", f"qvp{tag}", f"10.{octet}.1"), "gateway": (f"qdg{tag}", f"qvg{tag}",
                                                                            f"10.{octet}.2")}
    r = _ip("netns", "add", hosts["plant"][0], check=False)
    if r.returncode != 0:
        print(f"SKIP reason: ip netns add failed: {r.stderr.strip()}")
        pytest.skip(f"network namespaces not allowed here: {r.stderr.strip()}")
    created = [hosts["plant"][0]]
    try:
        _ip("netns", "add", hosts["gateway"][0])
        created.append(hosts["gateway"][0])
        for ns, veth, net in hosts.values():
            _ip("link", "add", f"{veth}a", "type", "veth", "peer", "name", f"{veth}b")
            _ip("link", "set", f"{veth}b", "netns", ns)
            _ip("addr", "add", f"{net}.1/24", "dev", f"{veth}a")
            _ip("link", "set", f"{veth}a", "up")
            _ip("-n", ns, "addr", "add", f"{net}.2/24", "dev", f"{veth}b")
            _ip("-n", ns, "link", "set", f"{veth}b", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield hosts
    finally:
        for ns in created:
            _ip("netns", "del", ns, check=False)
        for _, veth, _ in hosts.values():
            _ip("link", "del", f"{veth}a", check=False)  # normally gone with its namespace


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
