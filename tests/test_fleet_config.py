"""A fleet from one SITL config (issue 10): ``load_fleet`` resolves one (SitlConfig, Scenario) per vehicle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qdelay_sitl.config.fleet import grid_offset_m
from qdelay_sitl.console.settings import load_fleet, load_sitl_config
from qdelay_sitl.strict import ConfigError

BASE = """
scenario = "sitl"
vehicle_id = "solo"
mode = "realtime"
[overrides]
sim = { control_dt_s = 0.004 }
[overrides.delay]
kind = "constant"
delay_s = 0.05
[plant]
log = "OUT/plant.npz"
[gateway]
log = "OUT/gateway.npz"
"""


def _config(tmp_path: Path, tail: str = "", base: str = BASE) -> Path:
    p = tmp_path / "fleet.toml"
    p.write_text(base.replace("OUT", str(tmp_path / "out")) + tail)
    return p


def test_given_no_vehicle_tables_when_one_vehicle_then_exactly_the_single_config(tmp_path):
    cfg_file = _config(tmp_path)
    [(cfg, scen)] = load_fleet(cfg_file)
    one, one_scen = load_sitl_config(cfg_file)
    assert cfg == one
    assert cfg.vehicle_id == "solo" and cfg.gateway.mavlink_sysid is None
    assert cfg.plant.log == tmp_path / "out" / "plant.npz"
    assert scen.initial_position_enu_m == one_scen.initial_position_enu_m


def test_given_four_vehicles_when_loaded_then_ids_sysids_links_and_logs_are_per_vehicle(tmp_path):
    fleet = load_fleet(_config(tmp_path), vehicles=4, gcs_port=15550, api_port_base=15540)
    assert [c.vehicle_id for c, _ in fleet] == ["uav1", "uav2", "uav3", "uav4"]
    assert [c.gateway.mavlink_sysid for c, _ in fleet] == [1, 2, 3, 4]
    for i, (c, _) in enumerate(fleet):
        assert c.gateway.mavlink_links == ("udpout:127.0.0.1:15550", f"udpout:127.0.0.1:{15540 + i}")
        d = tmp_path / "out" / f"uav{i + 1}"
        assert (c.plant.log, c.gateway.log, c.gateway.mavlink_tlog) == (
            d / "plant.npz", d / "gateway.npz", d / "mavlink.tlog")


def test_given_four_vehicles_without_positions_when_loaded_then_they_start_on_a_grid(tmp_path):
    fleet = load_fleet(_config(tmp_path), vehicles=4)
    starts = [s.initial_position_enu_m for _, s in fleet]
    assert starts == [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 3.0, 0.0), (3.0, 3.0, 0.0)]
    assert grid_offset_m(4, 5, 2.0) == (2.0, 2.0, 0.0)  # 5 vehicles: 3 columns


def test_given_a_scripted_fleet_when_loaded_then_each_vehicle_flies_the_pattern_translated_to_its_start(tmp_path):
    from gateway.core import ScenarioReference
    from qdelay_sitl.trajectories import ReferenceChunks

    base = BASE.replace('"sitl"', '"table1/0"').replace('vehicle_id = "solo"',
                                                        'vehicle_id = "solo"\nfleet_spacing_m = 2.0')
    fleet = load_fleet(_config(tmp_path, base=base), 3)
    (_, s0), (_, s1), (_, s2) = fleet
    assert s0.reference_offset_enu_m == (0.0, 0.0, 0.0)
    assert s1.reference_offset_enu_m == (2.0, 0.0, 0.0) and s2.reference_offset_enu_m == (0.0, 2.0, 0.0)
    for s in (s1, s2):
        off = np.array(s.reference_offset_enu_m)
        for k in (0, 7, 123):
            # the plant's divergence reference and the gateway's trajectory: the base one, translated
            assert np.allclose(ReferenceChunks(s).at(k)[0], ReferenceChunks(s0).at(k)[0] + off)
            np.testing.assert_allclose(ScenarioReference(s).reference(0.0105 + k * 0.004).p_enu,
                                       ScenarioReference(s0).reference(0.0105 + k * 0.004).p_enu + off)
        assert np.allclose(ReferenceChunks(s).at(0)[0], s.initial_position_enu_m)  # starts on its pattern


def test_given_spacing_and_vehicle_tables_when_loaded_then_each_vehicle_gets_its_overrides(tmp_path):
    tail = """
[[vehicle]]
payload_kg = 0.3
[[vehicle]]
position_enu_m = [1.0, -2.0, 0.0]
yaw_rad = 0.5
[[vehicle]]
delay = { kind = "constant", delay_s = 0.2 }
"""
    (c0, s0), (c1, s1), (c2, s2) = load_fleet(_config(tmp_path, tail, "fleet_spacing_m = 5.0\n" + BASE))
    assert s0.payload_kg == 0.3 and s1.payload_kg == 0.0 and s2.payload_kg == 0.0
    assert s0.initial_position_enu_m == (0.0, 0.0, 0.0)
    assert s1.initial_position_enu_m == (1.0, -2.0, 0.0) and s1.initial_yaw_rad == 0.5
    assert s2.initial_position_enu_m == (0.0, 5.0, 0.0)  # 3 vehicles: 2 columns, spacing 5
    assert s2.delay == {"kind": "constant", "delay_s": 0.2}
    assert s0.delay == {"kind": "constant", "delay_s": 0.05}  # the base file's


def test_given_fewer_tables_than_vehicles_when_loaded_then_the_rest_use_the_base(tmp_path):
    fleet = load_fleet(_config(tmp_path, "[[vehicle]]\npayload_kg = 0.1\n"), vehicles=3)
    assert [s.payload_kg for _, s in fleet] == [0.1, 0.0, 0.0]


def test_given_a_vehicle_delay_of_another_kind_when_loaded_then_it_replaces_the_base_delay_whole(tmp_path):
    tail = '[[vehicle]]\n[[vehicle]]\ndelay = { kind = "paper_variable", period_s = 10.0 }\n'
    (_, s0), (_, s1) = load_fleet(_config(tmp_path, tail))
    assert s1.delay == {"kind": "paper_variable", "period_s": 10.0}
    assert s0.delay["kind"] == "constant"


@pytest.mark.parametrize(
    ("tail", "vehicles", "key", "words"),
    [
        ("[[vehicle]]\nmass_kg = 2.0\n", None, "vehicle[0].mass_kg", "unknown key"),
        ("[[vehicle]]\n[[vehicle]]\nposition_enu_m = [1.0, 2.0]\n", None, "vehicle[1].position_enu_m", "3 numbers"),
        ("[[vehicle]]\npayload_kg = -1.0\n", None, "vehicle[0].payload_kg", ">= 0"),
        ("[[vehicle]]\ndelay = { kind = \"constant\", delay = 0.1 }\n", None, "vehicle[0].delay", ""),
        ("[[vehicle]]\ndelay = 0.1\n", None, "vehicle[0].delay", "delay profile table"),
        ("vehicle = 3\n", None, "vehicle", "array of tables"),
        ("[[vehicle]]\n[[vehicle]]\n[[vehicle]]\n", 2, "vehicle", "3 [[vehicle]] tables for 2 vehicles"),
        ("", 11, "vehicles", "1..10"),
        ("", 0, "vehicles", "1..10"),
        ("fleet_spacing_m = -1.0\n", 2, "fleet_spacing_m", ">= 0"),
    ],
)
def test_given_a_bad_fleet_key_when_loaded_then_a_config_error_names_it(tmp_path, tail, vehicles, key, words):
    # tables go after the base's own tables in TOML, top-level keys before them
    top = not tail.startswith("[[")
    path = _config(tmp_path, "" if top else tail, (tail + BASE) if top else BASE)
    with pytest.raises(ConfigError) as e:
        load_fleet(path, vehicles=vehicles)
    assert e.value.key.startswith(key), str(e.value)
    assert words in str(e.value)
    assert str(path) in str(e.value)


def test_given_explicit_mavlink_links_when_a_fleet_then_a_config_error_says_they_are_per_vehicle(tmp_path):
    path = _config(tmp_path, 'mavlink_links = ["udpout:127.0.0.1:14550"]\n')
    with pytest.raises(ConfigError, match="per vehicle") as e:
        load_fleet(path, vehicles=2)
    assert e.value.key == "gateway.mavlink_links"
    assert len(load_fleet(path)) == 1  # one vehicle keeps today's behaviour


def test_given_cli_extra_when_a_fleet_then_every_vehicle_gets_it_and_tables_win(tmp_path):
    extra = {"overrides": {"payload_kg": 0.2}}
    fleet = load_fleet(_config(tmp_path, "[[vehicle]]\n[[vehicle]]\npayload_kg = 0.4\n"), extra=extra,
                       mode="realtime")
    assert [s.payload_kg for _, s in fleet] == [0.2, 0.4]


def _up_args(*argv: str):
    """``qdelay-sitl up ARGV`` as the real parser reads it (its defaults, never a copy of them)."""
    from qdelay_sitl.cli import build_parser

    return build_parser().parse_args(["up", *argv])


def test_given_up_with_three_vehicles_when_children_built_then_a_router_and_one_plant_and_one_gateway_serve_them():
    from qdelay_sitl.commands.up import children

    specs = {s.name: s.argv for s in children(_up_args("--vehicles", "3", "--gcs-port", "15550", "--api-port-base",
                                                      "15540", "--payload-kg", "0.2", "--mode", "realtime"))}
    assert set(specs) == {"router", "plant", "gateway"}
    for role in ("plant", "gateway"):
        argv = specs[role]
        assert argv[argv.index("--vehicles") + 1] == "3" and "--connect" in argv
        assert argv[argv.index("--payload-kg") + 1] == "0.2" and argv[argv.index("--mode") + 1] == "realtime"
    gw = specs["gateway"]
    assert gw[gw.index("--gcs-port") + 1] == "15550" and gw[gw.index("--api-port-base") + 1] == "15540"


def test_given_up_with_one_vehicle_when_children_built_then_no_router_and_no_fleet_options():
    from qdelay_sitl.commands.up import children

    specs = {s.name: s.argv for s in children(_up_args())}
    assert set(specs) == {"plant", "gateway"}
    assert all("--vehicles" not in argv for argv in specs.values())


def test_given_a_lockstep_fleet_when_up_checks_configs_then_a_config_error_before_anything_starts(tmp_path):
    from qdelay_sitl.commands.up import check_configs, children

    cfg = _config(tmp_path, base=BASE.replace('mode = "realtime"', 'mode = "lockstep"').replace('"sitl"', '"table1/0"'))
    with pytest.raises(ConfigError, match="realtime only"):
        check_configs(children(_up_args("--config", str(cfg), "--vehicles", "2")))
