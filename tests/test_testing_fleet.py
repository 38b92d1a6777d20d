"""The pytest kit's fleet (issue 10): ``sitl_factory(vehicles=N)``.

Units: the options' fleet checks, the ``[[vehicle]]`` tables the kit writes (read back by the fleet loader
into one config per vehicle), the consecutive API-port block and the stray-process finder. Real: a 2-vehicle
fleet as real processes (``qdelay-sitl up --vehicles 2``: router, one plant, one gateway, real UDP MAVLink)
where the kit's pilot takes off vehicle 2 only; vehicle 1 stays on the ground, each has its own heartbeat
system id, truth and flight log, and nothing is left running after ``stop()``."""

from __future__ import annotations

import random
import subprocess
import sys

import numpy as np
import pytest

from qdelay_sitl.console.settings import load_fleet
from qdelay_sitl.testing import SitlOptions
from qdelay_sitl.testing.fleet import FleetSitl, bind_port_block, processes_naming
from qdelay_sitl.testing.options import write_configs

pytestmark = pytest.mark.timeout(240)


@pytest.mark.parametrize("kw, what", [
    ({"vehicles": 0}, "vehicles must be an integer in 1..10"),
    ({"vehicles": 11}, "vehicles must be an integer in 1..10"),
    ({"vehicles": 2.0}, "vehicles must be an integer"),
    ({"vehicles": 2, "mode": "lockstep"}, "realtime only"),
    ({"vehicles": 2, "security": "usrpwd"}, "serves one vehicle"),
    ({"vehicles": 2, "vehicle_id": "x1"}, "uav1..uav2"),
    ({"vehicles": 2, "per_vehicle": [{}, {}, {}]}, "3 tables for 2 vehicles"),
    ({"vehicles": 2, "per_vehicle": ["payload"]}, "list of [[vehicle]] tables"),
], ids=["zero", "eleven", "float", "lockstep", "secure", "vehicle-id", "too-many-tables", "not-a-table"])
def test_given_bad_fleet_options_when_checked_then_a_value_error_names_the_option(kw, what):
    with pytest.raises(ValueError, match=what.replace("[", r"\[").replace("]", r"\]")):
        SitlOptions(**kw).check()


def test_given_a_fleet_when_no_mode_is_given_then_it_runs_in_real_time():
    assert SitlOptions(vehicles=3).run_mode == "realtime"
    assert SitlOptions().run_mode is None  # one vehicle: unchanged (the scenario's or lockstep)


def test_given_per_vehicle_tables_when_written_then_the_fleet_loader_gives_each_vehicle_its_own(tmp_path):
    trace = tmp_path / "trace.csv"
    trace.write_text("t_s,delay_s\n0.0,0.05\n10.0,0.05\n")
    opts = SitlOptions(vehicles=3, duration_s=5.0, fleet_spacing_m=4.0, per_vehicle=(
        {"payload_kg": 0.3},
        {"position_enu_m": [1.0, -2.0, 0.0], "delay": {"kind": "constant", "delay_s": 0.1}},
    ))
    f = write_configs(opts, tmp_path / "cfg")
    fleet = load_fleet(f.config_path, 3, gcs_port=24550, api_port_base=24540)
    assert [c.vehicle_id for c, _ in fleet] == ["uav1", "uav2", "uav3"]
    (c1, s1), (c2, s2), (c3, s3) = fleet
    assert s1.payload_kg == pytest.approx(0.3) and s2.payload_kg == s3.payload_kg == pytest.approx(0.0)
    assert tuple(s2.initial_position_enu_m) == pytest.approx((1.0, -2.0, 0.0))
    assert s2.delay != s1.delay and s3.delay == s1.delay
    # uav3 not given: on the grid, spacing 4 m, cols = ceil(sqrt(3)) = 2 -> (0, 1) cell
    base = np.asarray(s1.initial_position_enu_m if s1.initial_position_enu_m is not None else (0.0, 0.0, 0.0))
    assert np.allclose(np.asarray(s3.initial_position_enu_m) - base, [0.0, 4.0, 0.0])
    assert c2.gateway.mavlink_links == ("udpout:127.0.0.1:24550", "udpout:127.0.0.1:24541")
    assert c3.plant.log == f.directory / "uav3" / "plant.npz"


class _Port:
    def __init__(self, port: int, taken: set[int]) -> None:
        if port in taken:
            raise OSError(98, "Address already in use")
        self.port, self.closed = port, False

    def close(self) -> None:
        self.closed = True


def test_given_a_taken_port_in_a_block_when_binding_then_that_block_is_released_and_another_is_bound():
    rng = random.Random(7)
    first = random.Random(7).randrange(20000, 65525 - 4)
    taken = {first + 2}
    made: list[_Port] = []

    def bind(p):
        made.append(_Port(p, taken))
        return made[-1]

    base, got = bind_port_block(4, bind, rng=rng)
    assert base != first and [g.port for g in got] == [base, base + 1, base + 2, base + 3]
    assert not taken & set(range(base, base + 4))
    released = [m for m in made if m.port in (first, first + 1)]
    assert released and all(m.closed for m in released)  # the half-bound block does not keep its ports
    assert not any(g.closed for g in got)


def test_given_no_free_block_when_binding_then_oserror_says_so():
    def bind(p):
        raise OSError(98, "taken")

    with pytest.raises(OSError, match="no 3 consecutive free UDP ports"):
        bind_port_block(3, bind, tries=5)


def test_given_a_process_naming_a_path_when_searched_then_it_is_found_and_this_process_is_not(tmp_path):
    marker = str(tmp_path / "fleet-marker")
    # the child says it runs before the search: right after fork, /proc/<pid>/cmdline is still pytest's
    p = subprocess.Popen([sys.executable, "-c", "import time; print('up', flush=True); time.sleep(30)", marker],
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "up"
        assert p.pid in processes_naming(marker)
    finally:
        p.kill()
        p.wait(5)
    assert p.pid not in processes_naming(marker)


def test_given_one_vehicle_when_made_then_its_vehicles_are_itself(tmp_path):
    from qdelay_sitl.testing import Sitl

    s = Sitl(SitlOptions(), tmp_path)
    assert s.vehicles == [s]
    with pytest.raises(ValueError, match="one is a Sitl"):
        FleetSitl(SitlOptions(), tmp_path)


# ---- real processes --------------------------------------------------------------------------------------
def test_given_a_two_vehicle_fleet_when_vehicle_2_takes_off_then_vehicle_1_stays_on_the_ground(sitl_factory):
    fleet = sitl_factory(vehicles=2, identity="px4")
    assert isinstance(fleet, FleetSitl) and [v.vehicle_id for v in fleet.vehicles] == ["uav1", "uav2"]
    v1, v2 = fleet.vehicles
    assert v2.mavlink_port == fleet.api_port_base + 1 and fleet.gcs_port not in (v1.mavlink_port, v2.mavlink_port)
    assert (v1.pilot.target_system, v2.pilot.target_system) == (1, 2)  # each API port hears its own vehicle
    start1, start2 = v1.truth().p_enu_m.copy(), v2.truth().p_enu_m.copy()
    assert np.allclose(start2 - start1, [3.0, 0.0, 0.0], atol=0.05)  # the default grid, 3 m
    v2.arm()
    v2.takeoff(2.0)
    p1, p2 = v1.truth().p_enu_m, v2.truth().p_enu_m
    assert p2[2] > 1.7, p2
    assert np.allclose(p1, start1, atol=0.02), f"uav1 moved while uav2 took off: {start1} -> {p1}"
    v2.land()
    v2.wait_landed(30.0)
    pids = fleet.pids()
    assert len(pids) >= 4  # up + router + plant + gateway
    fleet.stop()
    assert not [p for p in pids if _alive(p)], "processes left behind"
    for v in fleet.vehicles:
        log = v.flight_log()
        z = log["p_enu_m"][:, 2]
        assert np.isfinite(log["p_enu_m"]).all()
        if v is v2:
            assert z.max() > 1.7
        else:
            assert np.abs(z).max() < 0.02
        (tlog,) = v.tlogs()
        assert tlog.parent.name == v.vehicle_id and tlog.stat().st_size > 0


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_given_a_scripted_two_vehicle_fleet_when_run_to_end_then_each_vehicle_gets_its_bounded_result(sitl_factory):
    start = [1.0, -1.0, 0.0]  # the paper trajectory's p_d(0): uav2 starts on it too, not 3 m off on the grid
    fleet = sitl_factory(vehicles=2, identity="off", scenario="table2/0", duration_s=4.0,
                         per_vehicle=[{}, {"position_enu_m": start, "delay": {"kind": "constant", "delay_s": 0.1}}])
    results = fleet.run_to_end()
    assert [r.scenario for r in results] == ["table2/0", "table2/0"] and fleet.pids() == []
    for v, r in zip(fleet.vehicles, results, strict=True):
        assert v.result is r and not r.diverged, (v.vehicle_id, r.meta)
        err = np.linalg.norm(r.p_enu_m - r.p_ref_enu_m, axis=1)
        assert np.nanmax(err) < 0.5, f"{v.vehicle_id}: error up to {np.nanmax(err):.3f} m"
        assert v.link_stats().received > 900  # from its own flight log, after the flight
    d1, d2 = (float(np.nanmedian(r.delay_s)) for r in results)
    assert d1 == pytest.approx(0.0, abs=0.01) and d2 == pytest.approx(0.1, abs=0.01)  # each its own delay line
