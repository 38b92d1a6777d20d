"""GatewayStatus and LiveTuning join the issue-3 GatewayCore (real controller) and the MAVLink vehicle:
references, motors-off, gains, freshness and live retune flow the way the gateway process drives them
(the status handed to ``vehicle.tick``, its reference handed to ``core.on_state``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gateway.core import GatewayCore
from gateway.mavlink.backend import LiveTuning
from gateway.mavlink.config import MavlinkConfig
from gateway.mavlink.vehicle import MavlinkVehicle
from gateway.mavlink_adapter import GatewayStatus
from qdelay_sitl.control.api import Controller
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.model.airframe import VehicleParams
from qdelay_sitl.model.dynamics import Plant, hover_state

VEH = VehicleParams("t", 1.2, (0.0149, 0.0149, 0.0171), 0.24, 1e-5, 0.016, 0.0, 1100.0)
DT = 0.004


def test_bridge_drives_core_from_mavlink_flight_manager():
    cfg = load_controller_config(Path(__file__).resolve().parents[1] / "qdelay_sitl/configs/controllers/paper.toml")
    tuning = LiveTuning(cfg, lambda c: Controller.from_config(c, VEH, DT))
    core = GatewayCore(tuning.new_controller, None, "full")
    gw_status = GatewayStatus(VEH.rotor_speed_max_rad_s)
    vehicle = MavlinkVehicle(MavlinkConfig(links=("udpin:127.0.0.1:0",)), tuning)
    plant = Plant(VEH, None, hover_state(), 0.001, ground_z_m=0.0)

    def snapshot(now):
        return gw_status.at(now, core.controller.gains)

    try:
        assert vehicle.tick(0.0, snapshot(0.0)) is None and snapshot(0.0) is None  # nothing known yet
        gw_status.plant_alive = True
        seq, now = 0, 0.0
        armed_seen = False
        motors_off = True

        def step():
            nonlocal seq, now, motors_off
            seq += 1
            now += DT
            gw_status.on_state(plant.t_s, plant.x, now)
            ref = vehicle.tick(now, snapshot(now))
            motors_off = ref is None
            rotor = np.zeros(4)
            if not motors_off:
                rotor = core.on_state(seq, plant.t_s, plant.x, ref).values
            gw_status.on_command(rotor)
            for _ in range(4):
                plant.step(rotor)

        step()
        assert motors_off  # disarmed
        fm = vehicle.manager
        assert fm.arm(now, plant.x, vehicle._health).accepted
        assert fm.takeoff(now, plant.x, vehicle._health, 2.0).accepted
        for _ in range(int(8.0 / DT)):
            step()
            armed_seen |= not motors_off
        assert armed_seen and abs(plant.x[2] - 2.0) < 0.15
        snap = snapshot(now)
        assert snap.k_hat == core.controller.gains and snap.k_hat[0] > 0 and snap.state_age_s == 0.0
        assert np.any(snap.rotor_rad_s > 100)
        assert snapshot(now + 1.0).state_age_s == 1.0  # freshness is measured on the gateway clock
        vehicle.params.set("QD_P_ALPHA", 21.0)  # live retune reaches the core's controller
        assert core.controller.cfg.position.alpha == 21.0
    finally:
        vehicle.close()
