"""A fleet over real processes (issue 10): ``qdelay-plant --vehicles 2`` and ``qdelay-gateway --vehicles 2``,
both clients of a real ``qdelay-sitl router``, fly a scripted realtime flight (mavlink off). Each vehicle has
its own start position, flies its reference and stays bounded; a command for uav1 never moves uav2."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from _proc_helpers import PY, ZENOH, Procs, free_ports, write_sitl_config

from qdelay_sitl import wire
from qdelay_sitl.trajectories import paper_trajectory
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import close_quietly, open_session

DURATION_S = 8.0
SPACING_M = 2.0
INJECTED_SEQ = 10**6
# a 2-core machine shared with other helpers stalls processes now and then: the watchdog tolerates a 1 s
# command gap and the tracking bound is the settled error of a loaded run (the runs flew 0.01-0.1 m)
WATCHDOG_S = 1.0
SETTLED_M = 0.5


def _fleet(tmp_path, procs: Procs):
    overrides = {"duration_s": DURATION_S, "delay_on": "position", "sim": {"control_dt_s": 0.004},
                 "delay": {"kind": "constant", "delay_s": 0.02}}
    top = {"scenario": "table1/0", "vehicle_id": "uav1", "mode": "realtime", "fleet_spacing_m": SPACING_M}
    cfg = write_sitl_config(tmp_path / "fleet.toml", top, overrides, {"watchdog_s": WATCHDOG_S},
                            {"log": tmp_path / "out" / "gateway.npz"})
    (port,) = free_ports(1)
    ep = f"tcp/127.0.0.1:{port}"
    net = ["--zenoh", str(ZENOH / "client.json5"), "--connect", ep, "--listen", "none", "--vehicles", "2"]
    router = procs.start("router", [PY, "-m", "qdelay_sitl.cli", "router", "--listen", ep])
    router.wait_for("router ready", 30)
    gw = procs.gateway(cfg, "gateway", *net, "--result", "--out", str(tmp_path / "out"))
    plant = procs.plant(cfg, "plant", *net, "--out", str(tmp_path / "out"))
    return ep, gw, plant


OFFSET_M = {"uav1": np.zeros(3), "uav2": np.array([SPACING_M, 0.0, 0.0])}  # start slot - base start


def _track_error_m(npz, vid: str) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray]:
    """(positions (K,3) [m], distance to the vehicle's reference (K,) [m]: the paper's translated to its start
    slot, a scripted fleet flying in formation, meta, applied command seq (K,)) of a plant log, on its log
    grid."""
    d = np.load(npz)
    meta = json.loads(str(d["meta"]))
    t = np.asarray(d["step"]) * 0.004
    p = np.asarray(d["p_enu_m"])
    ref, _, _, _ = paper_trajectory(t)
    return p, np.linalg.norm(p - ref - OFFSET_M[vid], axis=1), meta, np.asarray(d["applied_seq"])


@pytest.mark.timeout(120)
def test_given_two_vehicles_in_one_plant_and_one_gateway_when_flown_then_both_track_from_their_own_starts(
        tmp_path):
    with Procs(tmp_path) as procs:
        _, gw, plant = _fleet(tmp_path, procs)
        assert plant.wait_exit(90) == 0, plant.text[-3000:]
        assert gw.wait_exit(30) == 0, gw.text[-3000:]
    for vid in ("uav1", "uav2"):
        assert f"plant up: vehicle {vid}" in plant.text and f"gateway up: vehicle {vid}" in gw.text
        assert f"{vid}: flight done: 2000/2000 steps" in plant.text, plant.text[-3000:]
        assert (tmp_path / "out" / vid / "results.json").is_file()
    (p1, e1, m1, _), (p2, e2, m2, _) = (_track_error_m(tmp_path / "out" / v / "plant.npz", v) for v in ("uav1", "uav2"))
    ref0, _, _, _ = paper_trajectory(np.zeros(1))
    # the first log sample is the state after step 0 (4 ms on, moving with the reference's velocity)
    np.testing.assert_allclose(p1[0], ref0[0], atol=0.02)  # vehicle 0 at the scenario's start
    np.testing.assert_allclose(p2[0], ref0[0] + [SPACING_M, 0.0, 0.0], atol=0.02)  # vehicle 1 on the grid
    for e, m in ((e1, m1), (e2, m2)):
        assert m["failsafe_events"] == 0 and m["stopped_at_step"] == -1
        settled = np.max(e[len(e) // 2:])
        assert settled < SETTLED_M, f"{m['vehicle_id']} off its reference: {settled:.3f} m"
    assert e1[0] < 0.02 and e2[0] < 0.02  # each starts on its own (translated) pattern
    half = len(p1) // 2  # in formation: the second flies the first's path SPACING_M to its side
    assert np.max(np.linalg.norm(p2[half:] - p1[half:] - OFFSET_M["uav2"], axis=1)) < SETTLED_M


@pytest.mark.timeout(120)
def test_given_a_fleet_when_a_command_is_injected_for_uav1_then_uav1_leaves_and_uav2_flies_on(tmp_path):
    """A sideways thrust with a sequence number ahead of the gateway's, on uav1's command key only: uav1
    applies it and is pushed out of its bound (the injection works); uav2 never applies it and flies on."""
    with Procs(tmp_path) as procs:
        ep, gw, plant = _fleet(tmp_path, procs)
        plant.wait_for("uav2: gateway alive", 60)
        s = open_session(ZENOH / "client.json5", connect=[ep], listen=[])
        try:
            time.sleep(2.0)
            pub = s.declare_publisher(keys.command("uav1", "outer"))
            for _ in range(5):
                pub.put(wire.encode_outer(wire.vehicle_hash("uav1"), INJECTED_SEQ, 0.0, [15.0, 0.0, 9.81], 0.0))
                time.sleep(0.05)
            pub.undeclare()
        finally:
            close_quietly(s)
        assert plant.wait_exit(90) == 0, plant.text[-3000:]
        assert gw.wait_exit(30) == 1, gw.text[-3000:]  # --result: uav1 diverged
    (_, _, m1, seq1), (_, e2, m2, seq2) = (_track_error_m(tmp_path / "out" / v / "plant.npz", v)
                                           for v in ("uav1", "uav2"))
    assert INJECTED_SEQ in seq1, "the injected command never took effect on uav1"
    assert m1["stopped_at_step"] > 0, "uav1 never left its bound under the injected thrust"
    assert np.max(seq2) < 2000 and INJECTED_SEQ not in seq2  # uav2 applied only its own gateway's commands
    assert m2["stopped_at_step"] == -1 and m2["complete"] and m2["link"]["decode_errors"] == 0
    assert np.max(e2[len(e2) // 2:]) < SETTLED_M
    assert "uav2: flight done: 2000/2000 steps" in plant.text
