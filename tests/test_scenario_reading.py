"""The paper's rows as the paper states them: Table 1 row 0 and every Table 2 row fly the controller with
the plant's own model and no disturbance; payload rows and Table 3 keep the nominal model (m_hat = 1 kg)."""

import numpy as np
import pytest

from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config, scenario_controller
from qdelay_sitl.control.laws import attitude_loop
from qdelay_sitl.control.layout import CP_CHAT_MODE, CS_DIM, CS_TAU
from qdelay_sitl.control.params import controller_row

EXACT_ROWS = ("table1/0", "table2/0", "table2/0.2", "table2/0.4", "table2/variable")
NOMINAL_ROWS = ("table1/0.3", "table1/0.7", "table3/0", "table3/0.2", "table3/0.4", "table3/variable")


@pytest.mark.parametrize("name", EXACT_ROWS)
def test_given_a_row_with_exact_parameters_then_the_controller_model_is_the_plant(name):
    s = load_scenario(name)
    c = scenario_controller(s)
    assert s.model == "exact" and s.disturbance == "none" and s.payload_kg == 0.0
    assert c.m_hat_kg == s.vehicle.mass_kg == 1.2
    assert c.j_hat_kg_m2 == tuple(s.vehicle.inertia_kg_m2)
    assert c.c_hat_rigid_body
    assert "exact dynamic" in s.source.read_text() or "without any dynamic" in s.source.read_text()


@pytest.mark.parametrize("name", NOMINAL_ROWS)
def test_given_a_payload_row_then_the_controller_keeps_the_nominal_model(name):
    s = load_scenario(name)
    c = scenario_controller(s)
    assert s.model == "nominal" and s.disturbance == "paper"
    assert c.m_hat_kg == 1.0 and c.j_hat_kg_m2 == (0.01, 0.01, 0.01) and not c.c_hat_rigid_body
    assert s.vehicle.mass_kg == pytest.approx(1.2 + s.payload_kg)


def test_given_every_paper_row_then_the_default_controller_is_the_headline_set():
    for name in EXACT_ROWS + NOMINAL_ROWS:
        assert load_scenario(name).controller.source == str(resolve_controller_config("unknown_delay"))


def test_given_the_rigid_body_coriolis_model_then_the_attitude_torque_carries_w_cross_j_w():
    s = load_scenario("table1/0")
    exact = scenario_controller(s)
    row = controller_row(exact, s.vehicle, s.control_dt_s)
    row0 = row.copy()
    row0[CP_CHAT_MODE] = 0.0  # off: C_hat = the constant 0
    x = np.zeros(13)
    x[6] = 1.0
    x[10:13] = (3.0, -2.0, 1.0)
    tau = np.array([0.0, 0.0, 12.0])
    cs1, cs0 = np.zeros(CS_DIM), np.zeros(CS_DIM)
    attitude_loop(row, cs1, x, tau, 0.0)
    attitude_loop(row0, cs0, x, tau, 0.0)
    j = np.array(exact.j_hat_kg_m2)
    w = x[10:13]
    assert np.allclose(cs1[CS_TAU : CS_TAU + 3] - cs0[CS_TAU : CS_TAU + 3], np.cross(w, j * w), atol=1e-12)


@pytest.mark.timeout(300)
def test_given_the_compose_delay_profiles_at_the_shipped_sitl_control_rate_then_the_default_controller_flies():
    # docker-compose's delay-* profiles fly table2/* with configs/sitl/docker.toml (control_dt_s 0.004):
    # a shipped profile whose default diverges is a bug.
    import tomllib

    from qdelay_sitl.config.scenarios import CONFIG_DIR
    from qdelay_sitl.sim.runner import RunSpec, run_batch

    docker = tomllib.loads((CONFIG_DIR / "sitl" / "docker.toml").read_text())
    dt = docker["overrides"]["sim"]["control_dt_s"]
    specs = [RunSpec(load_scenario(n, overrides={"sim": {"control_dt_s": dt}}), load_scenario(n).controller.kind)
             for n in ("table2/0", "table2/0.2", "table2/0.4", "table2/variable")]
    for r in run_batch(specs):
        assert r.outcome == "bounded" and max(r.rmse_m) < 0.2, (r.scenario, r.outcome, r.rmse_m)
