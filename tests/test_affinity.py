"""Lockstep co-location: which CPU plant and gateway pick, and the config key's strictness."""

from __future__ import annotations

import pytest
from _proc_helpers import loopback_config

from qdelay_sitl.affinity import choose_cpu
from qdelay_sitl.console.settings import load_sitl_config
from qdelay_sitl.strict import ConfigError


def test_auto_gives_both_processes_of_a_vehicle_the_same_cpu_and_spreads_vehicles():
    cpus = {0, 1, 2, 3}
    assert choose_cpu("auto", "uav1", cpus) == choose_cpu("auto", "uav1", set(cpus))
    picked = {choose_cpu("auto", f"uav{i}", cpus) for i in range(40)}
    assert picked == cpus  # forty vehicles use every CPU


def test_explicit_cpu_must_be_allowed_and_off_never_pins():
    assert choose_cpu(1, "uav1", {0, 1}) == 1
    with pytest.raises(ValueError, match="not one of the CPUs"):
        choose_cpu(5, "uav1", {0, 1})
    assert choose_cpu("off", "uav1", {0, 1}) is None


@pytest.mark.parametrize("bad", ["fast", -1, 1.5, True])
def test_given_bad_lockstep_cpu_when_loaded_then_config_error_names_the_key(tmp_path, bad):
    cfg = loopback_config(tmp_path, "aff", {"duration_s": 1.0}, lockstep_cpu=bad)
    with pytest.raises(ConfigError, match="lockstep_cpu"):
        load_sitl_config(cfg)


def test_default_is_auto(tmp_path):
    cfg, _ = load_sitl_config(loopback_config(tmp_path, "aff", {"duration_s": 1.0}))
    assert cfg.lockstep_cpu == "auto"
