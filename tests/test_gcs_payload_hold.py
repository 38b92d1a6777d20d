"""A ground-station session with an unknown payload: ``qdelay-sitl up --payload-kg 0.7`` (real plant and
gateway processes over Zenoh, realtime, the ``sitl`` scenario with its default controller: the headline
set with the paper's nominal m_hat = 1.0 kg against a true 1.9 kg), a pymavlink client on real UDP arms,
takes off to 2.5 m and the vehicle holds that altitude within 0.15 m from 10 s after takeoff, in the
plant's ground truth and in what the vehicle reports."""

from __future__ import annotations

import math
import time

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


@pytest.mark.parametrize("extra", [(), ("--controller-config", "unknown_delay", "--delay", "0.4")],
                         ids=["default-no-delay", "unknown-delay-headline-0.4s"])
def test_given_up_with_an_unknown_payload_when_a_gcs_takes_off_then_the_vehicle_holds_the_altitude(tmp_path, extra):
    """Also with 0.4 s injected on the command path and the unknown-delay headline (told only its 0.8 s
    bound): issue 20's ground-station check of the paper's premise."""
    gcs = udp.Gcs()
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
    truth = np.load(out / "plant.npz")
    t_true, z_true = truth["step"] * 0.004, truth["p_enu_m"][:, 2]  # control steps of 4 ms
    t_arm = float(t_true[np.argmax(z_true > 0.05)])  # lift-off in the plant's clock
    sel = (t_true >= t_arm + HOLD_FROM_S - 1.0) & (t_true <= t_arm + HOLD_TO_S - 3.0)
    err_true = float(np.max(np.abs(z_true[sel] - TAKEOFF_M)))
    print(f"{' '.join(extra) or 'default'}: payload 0.7 kg, m_hat 1.0 kg: altitude error from {HOLD_FROM_S:g} s "
          f"after takeoff: reported max "
          f"{err_rep:.3f} m, ground truth max {err_true:.3f} m (from lift-off + {HOLD_FROM_S - 1:g} s)")
    assert err_rep <= TOL_M, err_rep
    assert err_true <= TOL_M, err_true
