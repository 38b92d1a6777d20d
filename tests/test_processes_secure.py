"""Securing the Zenoh link (issue 13) over real processes: ``qdelay-sitl router --credentials`` refuses
sessions without a valid login, the generated ACL keeps observers and other vehicles' gateways from
commanding a plant, mutual TLS refuses foreign certificates, and a secure flight tracks like an open one.

Forged commands are valid wire messages for the target vehicle, so a delivered one would be counted by
the plant (duplicate / newer sequence) or would stall the lockstep flight: the assertions can fail."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import threading
import time

import numpy as np
import pytest
from _proc_helpers import PY, Procs, free_ports, loopback_config

from qdelay_sitl import wire
from qdelay_sitl.testing.secure import secure_network
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import close_quietly, open_session

pytestmark = pytest.mark.timeout(180)
CLI = [PY, "-m", "qdelay_sitl.cli"]
SHORT = {"duration_s": 2.0, "sim": {"control_dt_s": 0.004}}  # 500 lockstep steps


def _client(ep: str, auth=None):
    """A session of this test process (no connect retries: a refused login fails at once)."""
    return open_session(None, mode="client", connect=[ep], auth=auth)


def _refused(ep: str, auth=None) -> str:
    try:
        s = _client(ep, auth)
    except Exception as e:  # noqa: BLE001 - zenoh.ZError
        return str(e)
    close_quietly(s)
    raise AssertionError(f"a session with {auth and auth.describe()} was accepted")


def _start_router(procs: Procs, net, name: str = "router"):
    r = procs.start(name, [*CLI, "router", *net.router_args])
    r.wait_for("router ready", 30)
    return r


def test_given_credentials_when_session_has_no_wrong_or_unknown_login_then_refused_and_listed_user_accepted(
    tmp_path,
):
    from qdelay_sitl.zenoh_security import ClientAuth, write_secret

    net = secure_network(tmp_path / "secrets", ["uav1"], "usrpwd")
    wrong = write_secret(tmp_path / "wrong.password", "not-the-password\n")
    with Procs(tmp_path) as procs:
        router = _start_router(procs, net)
        assert f"listening on {net.endpoint} (loopback only)" in router.text
        assert "usrpwd (3 users)" in router.text
        assert "Unable to connect" in _refused(net.endpoint)                                   # no login
        assert "Unable to connect" in _refused(net.endpoint, ClientAuth("uav1.plant", wrong))  # wrong password
        assert "Unable to connect" in _refused(
            net.endpoint, ClientAuth("uav9.plant", net.credentials.password_file("uav1.plant")))  # unknown user
        ok = _client(net.endpoint, net.auth("uav1.plant"))
        try:
            assert not ok.is_closed()
        finally:
            ok.close()
        router.stop()
    passwords = [p.read_text().strip() for p in net.credentials.password_files.values()]
    assert not any(pw in router.text for pw in passwords), "a password reached the router's log"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def _probe(ns: str, host: str, port: int) -> bool:
    code = f"import socket; s=socket.socket(); s.settimeout(2); s.connect(({host!r}, {port})); s.close()"
    return subprocess.run(["ip", "netns", "exec", ns, PY, "-c", code], capture_output=True,
                          timeout=20).returncode == 0


def test_given_no_listen_option_when_router_starts_then_it_is_reachable_on_loopback_only(tmp_path):
    """In a network namespace of its own (so port 7447 is free whatever else runs here), with a second
    interface: the default router answers on 127.0.0.1:7447 and refuses on the other address."""
    ns, veth = f"qdr{os.getpid() % 100000}", f"qvr{os.getpid() % 100000}"
    addr = f"10.{100 + os.getpid() % 150}.77.1"
    r = _ip("netns", "add", ns, check=False)
    if r.returncode != 0:
        pytest.skip(f"network namespaces not allowed here: {r.stderr.strip()}")
    try:
        _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", f"{veth}a", "type", "veth", "peer", "name", f"{veth}b")
        _ip("link", "set", f"{veth}b", "netns", ns)
        _ip("link", "set", f"{veth}a", "up")
        _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", f"{veth}b")
        _ip("-n", ns, "link", "set", f"{veth}b", "up")
        with Procs(tmp_path) as procs:
            router = procs.start("router", ["ip", "netns", "exec", ns, *CLI, "router"])
            router.wait_for("router ready", 30)
            assert "listening on tcp/127.0.0.1:7447 (loopback only)" in router.text
            assert _probe(ns, "127.0.0.1", 7447), "the default router does not answer on loopback"
            assert not _probe(ns, addr, 7447), f"the default router answers on {addr}"
            exposed = procs.start("exposed", ["ip", "netns", "exec", ns, *CLI, "router", "--listen",
                                              "tcp/0.0.0.0:7448"])
            exposed.wait_for("router ready", 30)
            assert _probe(ns, addr, 7448), "--listen tcp/0.0.0.0 is not reachable on the other address"
            assert "reachable from other hosts" in exposed.text and "no authentication" in exposed.text
    finally:
        _ip("netns", "del", ns, check=False)
        _ip("link", "del", f"{veth}a", check=False)  # normally gone with its namespace


def _forge(session, stop: threading.Event, puts: list, vh_key: dict) -> None:
    """Put forged samples (valid wire messages for their target vehicle) until ``stop``."""
    rotor_max = np.full(4, 2000.0)
    n = 0
    while not stop.is_set():
        for key, buf in vh_key.items():
            try:
                session.put(key, buf(n, rotor_max))
            except Exception:  # noqa: BLE001 - the session closed under us at the end of the flight
                return
            puts[0] += 1
        n += 1
        time.sleep(0.002)


def _flood(vehicle: str, seq_of, as_vehicle: str | None = None) -> dict:
    """Forged command and state samples on ``vehicle``'s keys (key -> encoder of the n-th one), valid wire
    messages of ``as_vehicle`` (default: ``vehicle`` itself; another id makes the plant count a decode
    error on arrival, which nothing else can cause here)."""
    vh = wire.vehicle_hash(as_vehicle or vehicle)
    return {
        keys.motors(vehicle): lambda n, r: wire.encode_rotor(vh, seq_of(n), 0.0, r),
        keys.outer(vehicle): lambda n, r: wire.encode_outer(vh, seq_of(n), 0.0, np.array([0.0, 0.0, 40.0]), 1.0),
        keys.state(vehicle): lambda n, r: wire.encode_state(vh, seq_of(n), 0.0, np.r_[np.full(6, 5.0), 1.0,
                                                                                      np.zeros(6)]),
    }


def _fly_kit(sitl_factory, attack: bool):
    sitl = sitl_factory(scenario="table1/0", mode="lockstep", duration_s=2.0, security="usrpwd")
    stop, puts, threads = threading.Event(), [0], []
    if attack:  # the kit's own ground-truth tap: logged in as kit.observer (read-only)
        sitl.truth(timeout_s=30)
        # liveliness works through the ACL: the tap sees both processes' tokens
        assert sitl.observer.wait(lambda o: o.alive("plant") and o.alive("gateway"), 10), sitl.logs()
        # newer than any real command (a delivered one takes over: the flight would stall), and marked
        # with another vehicle's id (a delivered one is counted as a decode error)
        for flood in (_flood("uav1", lambda n: 10**6 + n), _flood("uav1", lambda n: n, as_vehicle="uavX")):
            threads.append(threading.Thread(target=_forge, args=(sitl.observer.session, stop, puts, flood),
                                            daemon=True))
            threads[-1].start()
    try:
        sitl.run_to_end(timeout_s=60)
    finally:
        stop.set()
        for t in threads:
            t.join(5)
    return sitl.flight_log(), puts[0], sitl


def test_given_authenticated_observer_when_it_puts_commands_then_they_never_reach_the_plant(sitl_factory):
    ref, _, _ = _fly_kit(sitl_factory, attack=False)
    log, puts, sitl = _fly_kit(sitl_factory, attack=True)
    assert puts > 50, f"only {puts} forged puts: the attack did not run"
    link = log["meta"]["link"]
    # lockstep is deterministic: the same applied sequence and rotor speeds as the undisturbed flight
    np.testing.assert_array_equal(log["applied_seq"], ref["applied_seq"])
    np.testing.assert_array_equal(log["rotor_rad_s"], ref["rotor_rad_s"])
    assert log["meta"]["complete"] and int(log["applied_seq"].max()) < 10**6
    # every step's command once, no forged one (duplicates can be the gateway answering a re-sent state)
    assert link["received"] == ref["meta"]["link"]["received"] == 500
    assert link["decode_errors"] == 0, link
    assert "kit.observer" in sitl.router.text  # the tap did log in as the observer


def test_given_two_vehicles_on_one_secured_router_when_a_gateway_commands_the_other_then_nothing_arrives(tmp_path):
    net = secure_network(tmp_path / "secrets", ["uavA", "uavB"], "usrpwd")
    cfgs = {}
    for v in ("uavA", "uavB"):
        (tmp_path / v).mkdir()
        cfgs[v] = loopback_config(tmp_path / v, v, SHORT, plant=net.process_table(f"{v}.plant"),
                                  gateway=net.process_table(f"{v}.gateway"))
    stop, puts = threading.Event(), [0]
    seen_b = []
    with Procs(tmp_path) as procs:
        _start_router(procs, net)
        procs_v = {}
        for v, cfg in cfgs.items():
            procs_v[v] = (procs.gateway(cfg, f"gateway-{v}"), procs.plant(cfg, f"plant-{v}"))
        # a second session of vehicle A's gateway user: what A's gateway could do if it went rogue
        rogue = _client(net.endpoint, net.auth("uavA.gateway"))
        try:
            rogue.declare_subscriber(keys.state("uavB"), lambda s: seen_b.append(1))
            started = threading.Event()
            rogue.declare_subscriber(keys.state("uavA"), lambda s: started.set())
            assert started.wait(60), "vehicle A never flew"
            # on A's keys, marked with another id: delivered (A's gateway user may put them), harmless, counted
            # as decode errors; on B's keys, B's own id and newer than any real command (would take over),
            # and marked ones too
            floods = [_flood("uavA", lambda n: n, as_vehicle="uavX"), _flood("uavB", lambda n: 10**6 + n),
                      _flood("uavB", lambda n: n, as_vehicle="uavX")]
            floods = [{k: f for k, f in fl.items() if "/state" not in k} for fl in floods]  # commands only
            threads = [threading.Thread(target=_forge, args=(rogue, stop, puts, fl), daemon=True) for fl in floods]
            for t in threads:
                t.start()
            for gw, plant in procs_v.values():
                assert plant.wait_exit(90) == 0, plant.text + gw.text
            stop.set()
            for t in threads:
                t.join(5)
        finally:
            stop.set()
            close_quietly(rogue)
    meta = {v: json.loads(str(np.load(tmp_path / v / "plant.npz")["meta"])) for v in cfgs}
    assert puts[0] > 50, f"only {puts[0]} forged puts"
    assert meta["uavB"]["complete"] and meta["uavA"]["complete"]
    # control: on its own vehicle's command keys the same user is allowed, and the marked copies arrive
    assert meta["uavA"]["link"]["decode_errors"] > 0, meta["uavA"]["link"]
    # vehicle B saw none of them (every step's command once, none newer, none marked), and A's gateway
    # user could not even read B's state
    lb = meta["uavB"]["link"]
    assert lb["decode_errors"] == 0 and lb["received"] == 500, lb
    assert int(np.load(tmp_path / "uavB" / "plant.npz")["applied_seq"].max()) < 10**6
    assert not seen_b, "vehicle A's gateway user received vehicle B's state"


def test_given_mutual_tls_router_when_a_client_has_no_or_a_foreign_certificate_then_refused(tmp_path):
    from qdelay_sitl.tls_ca import make_test_ca
    from qdelay_sitl.zenoh_security import ClientAuth, TlsFiles

    net = secure_network(tmp_path / "secrets", ["uav1"], "tls")
    foreign = make_test_ca(tmp_path / "foreign", ["uav1.plant"])
    pw = net.credentials.password_file("uav1.plant")
    with Procs(tmp_path) as procs:
        router = _start_router(procs, net)
        assert "mutual TLS" in router.text
        assert "Unable to connect" in _refused(net.endpoint, ClientAuth("uav1.plant", pw, TlsFiles(net.ca.ca)))
        assert "Unable to connect" in _refused(net.endpoint, ClientAuth("uav1.plant", pw, foreign.files("uav1.plant")))
        no_pw = ClientAuth(None, None, net.ca.files("uav1.plant"))
        assert "Unable to connect" in _refused(net.endpoint, no_pw)  # a good certificate is not enough
        # a certificate whose common name is another user's: accepted, but the ACL (user AND name) gives
        # it no rights, so its state never reaches a subscriber
        got, seen = threading.Event(), []
        sub = _client(net.endpoint, net.auth("kit.observer"))
        mixed = _client(net.endpoint, ClientAuth("uav1.plant", pw, net.ca.files("kit.observer")))
        good = _client(net.endpoint, net.auth("uav1.plant"))
        try:
            sub.declare_subscriber(keys.state("uav1"), lambda s: (seen.append(s.payload.to_bytes()), got.set()))
            time.sleep(0.5)
            mixed.put(keys.state("uav1"), b"mixed")
            good.put(keys.state("uav1"), b"good")
            assert got.wait(10), "the listed user with its own certificate was not delivered"
            time.sleep(0.5)
        finally:
            for s in (sub, mixed, good):
                close_quietly(s)
    assert seen == [b"good"]


def test_given_secure_tls_link_when_flying_realtime_then_each_link_tracks_as_its_measured_latency_explains(
        sitl_factory):
    """The realtime flight of test_processes_realtime (Lee, 0.2 s injected delay on the outer loop), over
    the open peer link and over mutual TLS + usrpwd through the router: each within 10 % of the lockstep
    flight at its own flown delay (0.2 s + the latency that flight's loop measured, command by command).
    The TLS flight goes through a router hop, so its latency and its RMSE are its own; what must not differ
    is how well each link delivers what its latency explains. A link that drops commands is off by far
    more (0.25 s without commands: 5x the y RMSE); a stall shows in the measured ages, so the replay flies
    it too: stalls are the watchdog's (1 s here, no FAILSAFE asserted), not this comparison's."""
    from _proc_helpers import lockstep_at_the_flown_delay

    # watchdog 1 s: on this loaded machine an open peer flight once went 0.25 s without a command (CPU
    # starvation, not the link), and a rotor cut then is a different flight, not link noise
    opts = dict(scenario="table2/0.2", mode="realtime", controller="lee", delay_on="position", duration_s=12.0,
                plant={"watchdog_s": 1.0})
    flown = {}
    for security in ("open", "tls"):
        sitl = sitl_factory(security=security, **opts)
        r = sitl.run_to_end(timeout_s=90)
        assert not r.diverged and "FAILSAFE" not in sitl.plant.text, sitl.logs()
        ref, total_s = lockstep_at_the_flown_delay(sitl.scenario, "lee", sitl.files.plant_log,
                                                   sitl.files.plant_log.parent)
        flown[security] = (np.asarray(r.rmse_m), np.asarray(ref.rmse_m), total_s)
    assert "mutual TLS" in sitl.router.text and "mode=client" in sitl.plant.text
    for security, (got, ref, total_s) in flown.items():
        print(f"realtime table2/0.2 (lee, outer delayed) 12 s over {security}: RMSE {got} m; lockstep at the "
              f"flown delay (mean {total_s:.4f} s): {ref} m")
    for security, (got, ref, total_s) in flown.items():
        assert np.all(np.abs(got - ref) / ref <= 0.10), (security, got, ref, total_s)


def test_given_usrpwd_router_when_flying_lockstep_then_the_flight_is_identical_to_the_open_one(sitl_factory):
    flights = {}
    for security in ("open", "usrpwd"):
        sitl = sitl_factory(scenario="table1/0", mode="lockstep", duration_s=2.0, security=security)
        flights[security] = (sitl.run_to_end(timeout_s=60), sitl.flight_log())
    (r_open, f_open), (r_sec, f_sec) = flights["open"], flights["usrpwd"]
    np.testing.assert_array_equal(f_sec["p_enu_m"], f_open["p_enu_m"])  # lockstep: bit for bit
    np.testing.assert_array_equal(np.asarray(r_sec.rmse_m), np.asarray(r_open.rmse_m))


def test_given_up_secure_when_flying_then_fresh_0600_credentials_in_out_and_no_password_in_the_logs(tmp_path):
    cfg = loopback_config(tmp_path, "upsec", {"duration_s": 1.0, "sim": {"control_dt_s": 0.004}})
    out = tmp_path / "out"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg), "--secure", "--out", str(out),
                                "--router-endpoint", f"tcp/127.0.0.1:{port}"])
        assert up.wait_exit(90) == 0, up.text
    secrets = out / "secrets"
    assert stat.S_IMODE(secrets.stat().st_mode) == 0o700
    files = sorted(p.name for p in secrets.iterdir())
    assert files == ["credentials", "operator.observer.password", "upsec.gateway.password", "upsec.plant.password"]
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in secrets.iterdir())
    assert "flight done: 250/250" in up.text and "usrpwd (3 users)" in up.text
    assert "(user upsec.plant)" in up.text and "(user upsec.gateway)" in up.text
    for p in secrets.glob("*.password"):
        assert p.read_text().strip() not in up.text


def test_given_relay_logged_in_as_observer_when_the_plant_publishes_then_it_forwards_onto_an_open_side(tmp_path):

    net = secure_network(tmp_path / "secrets", ["uav1"], "usrpwd", observers=["relay"])
    (out_port,) = free_ports(1)
    got = threading.Event()
    with Procs(tmp_path) as procs:
        _start_router(procs, net)
        relay = procs.start("relay", [*CLI, "relay", "--key", "qdelay/uav1/state", "--delay-s", "0.01",
                                      "--in-mode", "client", "--in-connect", net.endpoint,
                                      "--in-username", "relay.observer", "--in-password-file",
                                      str(net.credentials.password_file("relay.observer")),
                                      "--out-mode", "peer", "--out-listen", f"tcp/127.0.0.1:{out_port}"])
        relay.wait_for("relay ready", 30)
        plant = _client(net.endpoint, net.auth("uav1.plant"))
        far = open_session(None, mode="peer", listen=[], connect=[f"tcp/127.0.0.1:{out_port}"])
        try:
            far.declare_subscriber("qdelay/uav1/state", lambda s: got.set())
            deadline = time.monotonic() + 20
            while not got.is_set() and time.monotonic() < deadline:
                plant.put("qdelay/uav1/state", b"x")
                got.wait(0.1)
        finally:
            close_quietly(far)
            close_quietly(plant)
        relay.stop()
    assert got.is_set(), relay.text
    assert "(user relay.observer)" in relay.text
    assert net.credentials.password_file("relay.observer").read_text().strip() not in relay.text


def test_given_up_secure_with_two_vehicles_when_flying_then_fleet_logins_fly_both_and_no_password_in_the_logs(
    tmp_path,
):
    # issue 10 + 13: one plant and one gateway process serve the fleet, each logged in once as fleet.<role>
    cfg = loopback_config(tmp_path, "uav1", {"duration_s": 1.0, "sim": {"control_dt_s": 0.004}}, mode="realtime")
    out = tmp_path / "out"
    (port,) = free_ports(1)
    with Procs(tmp_path) as procs:
        up = procs.start("up", [*CLI, "up", "--config", str(cfg), "--secure", "--vehicles", "2", "--out", str(out),
                                "--router-endpoint", f"tcp/127.0.0.1:{port}"])
        assert up.wait_exit(120) == 0, up.text
    secrets = out / "secrets"
    files = sorted(p.name for p in secrets.iterdir())
    assert files == ["credentials", "fleet.gateway.password", "fleet.plant.password", "operator.observer.password"]
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in secrets.iterdir())
    assert "usrpwd (3 users), ACL default deny over vehicles ['uav1', 'uav2']" in up.text, up.text
    assert "(user fleet.plant)" in up.text and "(user fleet.gateway)" in up.text
    for v in ("uav1", "uav2"):
        assert f"{v}: flight done: 250/250" in up.text, up.text
        assert json.loads(str(np.load(out / v / "plant.npz")["meta"]))["complete"]
    for p in secrets.glob("*.password"):
        assert p.read_text().strip() not in up.text
