"""The local lockstep link (qdelay_sitl/local_link.py) between two real Zenoh sessions: the gateway's offer is
found by a query, samples go both ways whole, an offer from another host or none at all leaves the plant on
Zenoh (saying why), and a closed socket is reported once. The flights over it are in
tests/test_processes_lockstep.py (bit-identical to in-process) and below (the fallback)."""

from __future__ import annotations

import json
import logging
import signal
import threading

import numpy as np
import pytest
import zenoh
from _proc_helpers import Procs, free_ports, loopback_config

from qdelay_sitl import local_link
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.sim.runner import RunSpec, run_batch

pytestmark = pytest.mark.timeout(60)
LOG = logging.getLogger("test")


@pytest.fixture
def two_sessions():
    a_port, b_port = free_ports(2)

    def cfg(listen: int, connect: int | None) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{listen}"]))
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{connect}"] if connect else []))
        c.insert_json5("scouting/multicast/enabled", "false")
        return c

    a = zenoh.open(cfg(a_port, None))
    b = zenoh.open(cfg(b_port, a_port))
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_given_a_gateway_offer_when_the_plant_connects_then_samples_go_both_ways_whole_and_a_close_is_seen(
    two_sessions,
):
    gw_session, plant_session = two_sessions
    got_by_gw, got_by_plant, closed = [], [], threading.Event()
    answered = threading.Event()

    def gateway_frame(buf: bytes, send) -> None:  # noqa: ANN001
        got_by_gw.append(buf)
        send(b"answer:" + buf)

    server = local_link.LocalServer(gw_session, "t/lockstep/local", gateway_frame, LOG)
    link, how = local_link.connect(plant_session, "t/lockstep/local",
                                   lambda b: (got_by_plant.append(b), answered.set()), closed.set)
    assert link is not None, how
    assert how == f"local socket @{server.address}"
    big = bytes(range(256)) * 20  # 5120 bytes: one send is one sample, never split or merged
    for payload in (b"state-0", big):
        answered.clear()
        link.send(payload)
        assert answered.wait(5)
    assert got_by_gw == [b"state-0", big]
    assert got_by_plant == [b"answer:state-0", b"answer:" + big]
    server.close()  # the gateway went: the plant's end hears it once
    assert closed.wait(5)
    with pytest.raises(OSError):
        for _ in range(3):  # the first send may still be accepted by the socket layer
            link.send(b"state-1")
    link.close()


def test_given_an_offer_from_another_host_or_none_then_the_plant_stays_on_zenoh_and_says_why(two_sessions):
    gw_session, plant_session = two_sessions
    offer = json.dumps({"address": "qdelay-lockstep-x", "host": "another-boot/1"}).encode()
    q = gw_session.declare_queryable("t/other/local", lambda query: query.reply(query.key_expr, offer))
    link, why = local_link.connect(plant_session, "t/other/local", lambda b: None, lambda: None)
    assert link is None and why == "the gateway is on another host or network namespace"
    q.undeclare()
    link, why = local_link.connect(plant_session, "t/nobody/local", lambda b: None, lambda: None, timeout_s=0.3)
    assert link is None and why == "no gateway answered on t/nobody/local within 0.3 s"


def test_given_local_asked_for_but_the_gateway_offers_none_when_flown_lockstep_then_zenoh_flies_it_bit_identical(
    tmp_path,
):
    """The plant wants the local link, the gateway runs with lockstep_link = "zenoh" (no offer): the plant
    logs why not and flies over Zenoh, the same flight as in-process."""
    overrides = {"duration_s": 2.0, "delay_on": "all", "sim": {"control_dt_s": 0.004}}
    cfg_plant = loopback_config(tmp_path, "lockfb", overrides, mode="lockstep", lockstep_link="local")
    cfg_gw = tmp_path / "sitl-gateway.toml"
    cfg_gw.write_text(cfg_plant.read_text().replace('lockstep_link = "local"', 'lockstep_link = "zenoh"'))
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg_gw)
        plant = procs.plant(cfg_plant)
        assert plant.wait_exit(45) == 0, plant.text
        gw.stop()
    assert "lockstep link: zenoh (local asked for, but no gateway answered on qdelay/lockfb/lockstep/local" \
        in plant.text, plant.text
    log = np.load(tmp_path / "plant.npz")
    assert json.loads(str(log["meta"]))["transport"] == "zenoh"
    p = log["p_enu_m"]
    ref = run_batch([RunSpec(load_scenario("table1/0", overrides=overrides), "adaptive")])[0]
    assert np.max(np.abs(p - ref.p_enu_m)) == 0.0


@pytest.mark.timeout(150)
def test_given_a_local_link_flight_when_the_gateway_is_killed_then_zenoh_and_a_new_gateway_finish_it(
    tmp_path,
):
    """SIGKILL of the gateway mid-flight closes the socket: the plant says so, re-sends its state over Zenoh,
    and a gateway started afterwards flies the rest of the flight (lockstep holds sim time meanwhile)."""
    overrides = {"duration_s": 60.0, "delay_on": "all", "sim": {"control_dt_s": 0.004}}  # 1-4 s on the socket
    cfg = loopback_config(tmp_path, "lockkill", overrides, mode="lockstep", controller="lee", lockstep_link="local")
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg)
        plant = procs.plant(cfg)
        plant.wait_for("lockstep link: local socket", 45)
        gw.wait_for("a plant connected on the local socket", 10)
        gw.p.send_signal(signal.SIGKILL)
        gw.p.wait(5)
        plant.wait_for("lockstep link: the local socket closed: back to Zenoh", 10)
        gw2 = procs.gateway(cfg, "gateway2")
        assert plant.wait_exit(90) == 0, plant.text
        gw2.stop()
    meta = json.loads(str(np.load(tmp_path / "plant.npz")["meta"]))
    assert meta["complete"] and meta["steps"] == 15000, meta
    assert meta["transport"] == "local, then zenoh (the local socket closed)", meta
    assert "plant connected on the local socket" not in gw2.text  # the plant stayed on Zenoh
