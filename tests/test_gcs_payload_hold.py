"""A ground-station session with an unknown payload: ``qdelay-sitl up --payload-kg 0.7`` (real plant and
gateway processes over Zenoh, realtime, the ``sitl`` scenario with its default controller: the headline
set with the paper's nominal m_hat = 1.0 kg against a true 1.9 kg), a pymavlink client on real UDP arms,
takes off to 2.5 m and the vehicle holds that altitude within 0.15 m from 10 s after takeoff, in the
plant's ground truth and in what the vehicle reports. The same under MAVSDK-Python with ``--delay 0.4`` and no
controller option (the outer split's default: the unknown-delay headline)."""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
import test_mavlink_udp as udp
from _proc_helpers import PY, REPO, Procs, loopback_config

from gateway.mavlink.modes import Identity, Mode, custom_mode
from gateway.mavlink.transport import mavlink as M

pytestmark = pytest.mark.timeout(240)
SITL_SCENARIO = REPO / "qdelay_sitl" / "configs" / "scenarios" / "sitl.toml"
TAKEOFF_M = 2.5
HOLD_FROM_S = 10.0
HOLD_TO_S = 25.0
TOL_M = 0.15


def _truth_error(out: Path, from_s: float, to_s: float) -> float:
    """The plant's largest altitude error [m] (ground truth, plant.npz) from lift-off + ``from_s`` to + ``to_s``."""
    truth = np.load(out / "plant.npz")
    t_true, z_true = truth["step"] * 0.004, truth["p_enu_m"][:, 2]  # control steps of 4 ms
    t_arm = float(t_true[np.argmax(z_true > 0.05)])  # lift-off in the plant's clock
    sel = (t_true >= t_arm + from_s) & (t_true <= t_arm + to_s)
    assert sel.sum() > 100, (t_arm, t_true[-1])
    return float(np.max(np.abs(z_true[sel] - TAKEOFF_M)))


@pytest.mark.parametrize("extra", [(), ("--controller-config", "unknown_delay", "--delay", "0.4")],
                         ids=["default-no-delay", "unknown-delay-headline-0.4s"])
def test_given_up_with_an_unknown_payload_when_a_gcs_takes_off_then_the_vehicle_holds_the_altitude(tmp_path, extra):
    """Also with 0.4 s injected on the command path and the unknown-delay headline (told only its 0.8 s
    bound): issue 20's ground-station check of the paper's premise."""
    gcs = udp.Gcs(command_retries=3)  # over real processes: a GCS's retries (MAVSDK: 3)
    out = tmp_path / "out"
    with Procs(tmp_path) as procs:
        try:
            cfg = loopback_config(tmp_path, "gcs_payload", {"sim": {"control_dt_s": 0.004}},
                                  scenario=str(SITL_SCENARIO), mode="realtime")
            up = procs.start("up", [PY, "-m", "qdelay_sitl.cli", "up", "--config", str(cfg), "--identity", "px4",
                                    "--payload-kg", "0.7", "--mavlink-link", f"udpout:127.0.0.1:{gcs.port}",
                                    "--out", str(out), *extra])
            gcs.wait("HEARTBEAT", timeout=30.0)
            up.wait_for(r"\[gateway\] .*plant alive", 90)  # the plant may still be compiling its kernels
            info = udp.qgc_connect(gcs, Identity.PX4)
            home_amsl = info["global"].alt / 1000.0
            hold = custom_mode(Identity.PX4, Mode.HOLD)
            gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hold))
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == hold)
            assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                               home_amsl + TAKEOFF_M) == 0
            assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            t_takeoff = time.monotonic()
            gcs.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            gcs.pump(HOLD_TO_S - (time.monotonic() - t_takeoff))
            reported = np.array([(t - t_takeoff, -m.z) for t, m in gcs.log
                                 if m.get_type() == "LOCAL_POSITION_NED" and t >= t_takeoff])
            assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
            gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout=30.0)
            up.signal(15)
            assert up.wait_exit(10) == 0, up.text
        finally:
            gcs.close()
    window = reported[(reported[:, 0] >= HOLD_FROM_S) & (reported[:, 0] <= HOLD_TO_S)]
    assert window.shape[0] > 50
    err_rep = float(np.max(np.abs(window[:, 1] - TAKEOFF_M)))
    err_true = _truth_error(out, HOLD_FROM_S - 1.0, HOLD_TO_S - 3.0)
    print(f"{' '.join(extra) or 'default'}: payload 0.7 kg, m_hat 1.0 kg: altitude error from {HOLD_FROM_S:g} s "
          f"after takeoff: reported max "
          f"{err_rep:.3f} m, ground truth max {err_true:.3f} m (from lift-off + {HOLD_FROM_S - 1:g} s)")
    assert err_rep <= TOL_M, err_rep
    assert err_true <= TOL_M, err_true


MAVSDK_HOLD_S = 10.0  # MAVSDK's altitude is checked from HOLD_FROM_S after the take-off command for this long


async def _mavsdk_hold_and_land(drone, log: dict) -> None:
    from _async_helpers import first_matching
    from _mavsdk_helpers import takeoff_and_hold

    await takeoff_and_hold(drone, log, TAKEOFF_M, TOL_M, HOLD_FROM_S, MAVSDK_HOLD_S)
    await drone.action.land()
    await first_matching(drone.telemetry.landed_state(), lambda s: s.name == "ON_GROUND", 40.0)


def test_given_up_with_payload_and_04s_delay_when_mavsdk_takes_off_then_the_unknown_delay_headline_holds(tmp_path):
    """Issue 20's done-when, as a user types it: ``qdelay-sitl up --payload-kg 0.7 --delay 0.4`` with no
    controller option flies the outer split's default, the unknown-delay headline (unknown_delay.toml, told only
    its 0.8 s bound); MAVSDK-Python arms and takes off to 2.5 m; its relative altitude stays within 0.15 m from
    10 s after the take-off command for 10 s, and the plant's ground truth (which flew the 0.4 s) agrees."""
    from _mavsdk_helpers import fly_up_with_mavsdk

    from qdelay_sitl.control.params import load_controller_config

    out = tmp_path / "out"
    log: dict = {}
    cfg = loopback_config(tmp_path, "gcs_mavsdk_payload", {"sim": {"control_dt_s": 0.004}},
                          scenario=str(SITL_SCENARIO), mode="realtime")
    with Procs(tmp_path) as procs:
        up = fly_up_with_mavsdk(procs, ["--config", str(cfg), "--payload-kg", "0.7", "--delay", "0.4", "--out",
                                        str(out)], _mavsdk_hold_and_land, log, 150.0, "MAVSDK payload hold", 90.0)
    told = re.search(r"\[gateway\] .*controller (\w+), split (\w+), gains (\S+) \(told: (\w+)\)", up.text)
    assert told and told.groups() == ("adaptive", "outer", "unknown_delay.toml", "bound"), up.text[-3000:]
    gains = load_controller_config(REPO / "qdelay_sitl" / "configs" / "controllers" / told.group(3))
    assert (gains.h_max_s, gains.delay_info) == (0.8, "bound")  # told the bound, and the bound covers 0.4 s
    assert re.search(r"\[plant  \] .*plant up: .*split outer, .*delay ConstantDelay\(delay_s=0\.4\)", up.text)
    meta = json.loads(str(np.load(out / "plant.npz")["meta"]))
    assert meta["link"]["applied_delay_s"] == pytest.approx(0.4)
    err_true = _truth_error(out, HOLD_FROM_S - 1.0, HOLD_FROM_S + MAVSDK_HOLD_S - 3.0)
    print(f"MAVSDK, --payload-kg 0.7 --delay 0.4, unknown_delay (told h_max 0.8 s): relative altitude from "
          f"{HOLD_FROM_S:g} s for {MAVSDK_HOLD_S:g} s in {log['hold_alt_m']} m ({log['n_hold']} samples), ground "
          f"truth max error {err_true:.6f} m (from lift-off + {HOLD_FROM_S - 1:g} s)")
    assert err_true <= TOL_M, err_true
