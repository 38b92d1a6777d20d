"""The pytest kit's ``split`` option (issue 22): ``SitlOptions(split="full")`` flies the delay on the motor
commands (the gateway sends rotor speeds over Zenoh, ``delay_on = "all"``) with the split's own controller
where nothing names one, as ``qdelay-sitl up --split full``; the written files carry it, so the processes
fly it from ``--config`` alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_testing_plugin import run_inner

from qdelay_sitl.testing.options import SitlOptions, write_configs


def _told(scen) -> str:
    return Path(scen.controller.source).stem


def test_given_split_full_then_the_written_configs_fly_the_motor_path_with_the_full_split_controller(tmp_path):
    w = write_configs(SitlOptions(scenario="table2/0.2", split="full"), tmp_path / "a")
    assert w.cfg.split == "full" and w.scenario.delay_on == "all" and _told(w.scenario) == "measured_full"
    named = write_configs(SitlOptions(scenario="table2/0.2", split="full", controller_config="unknown_delay_full"),
                          tmp_path / "b")
    assert named.scenario.delay_on == "all" and _told(named.scenario) == "unknown_delay_full"
    outer = write_configs(SitlOptions(scenario="table2/0.2", split="outer"), tmp_path / "c")
    assert outer.cfg.split == "outer" and outer.scenario.delay_on == "position"
    assert _told(outer.scenario) == _told(write_configs(SitlOptions(scenario="table2/0.2"), tmp_path / "d").scenario)


def test_given_a_split_contradicting_delay_on_or_unknown_then_the_options_are_refused():
    with pytest.raises(ValueError, match="split"):
        SitlOptions(split="full", delay_on="position").check()
    with pytest.raises(ValueError, match="split"):
        SitlOptions(split="inner").check()
    assert SitlOptions(split="full", delay_on="all").check().split == "full"


def test_given_split_full_with_injected_delay_then_the_fixture_flies_rotor_speeds_over_zenoh_and_tracks(tmp_path):
    figures = tmp_path / "figures.json"
    res = run_inner(tmp_path, f"""
        import json, pytest

        @pytest.mark.sitl(scenario="table2/0.4", split="full", duration_s=8.0)
        def test_full_split_tracks(sitl):
            result = sitl.run_to_end()
            assert not result.diverged
            sitl.assert_tracks(rmse_below=(0.5, 0.5, 1.5))
            stats = sitl.link_stats()
            json.dump({{"rmse": list(result.rmse_m), "delay_on": result.delay_on, "applied_delay_s":
                       stats.applied_delay_s, "received": stats.received, "split": sitl.config.split}},
                      open({str(figures)!r}, "w"))
    """, timeout_s=120.0)
    assert res.returncode == 0, res.stdout
    f = json.loads(figures.read_text())
    assert f["split"] == "full" and f["delay_on"] == "all"
    assert f["applied_delay_s"] == pytest.approx(0.4)
    assert f["received"] == 2000  # 8 s at 250 Hz, lockstep: every motor command
