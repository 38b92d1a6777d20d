"""``qdelay-gateway --result``: a scripted flight's gateway writes results.json (the shape ``qdelay-sitl run``
writes) beside the logs once the plant's flight log is in, prints the row and exits with the verdict: 0
bounded, 1 diverged. Real plant and gateway processes over real Zenoh sessions on loopback (lockstep)."""

from __future__ import annotations

import json
import math
import signal

from _proc_helpers import Procs, loopback_config


def _fly(tmp_path, overrides: dict, *gateway_args: str) -> tuple[int, int, str]:
    cfg = loopback_config(tmp_path, "res1", overrides, scenario="table2/0.2", mode="lockstep")
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg, "gateway", "--result", *gateway_args)
        gw.wait_for("gateway up", 120)
        plant = procs.plant(cfg)
        plant_code = plant.wait_exit(180)
        gw_code = gw.wait_exit(30)  # exits by itself once the plant's log is in
        return plant_code, gw_code, gw.text


def test_given_a_bounded_scripted_flight_when_the_plant_is_done_then_the_gateway_writes_the_result_and_exits_0(
        tmp_path):
    plant_code, gw_code, text = _fly(tmp_path, {"duration_s": 4.0, "sim": {"control_dt_s": 0.004}})
    assert (plant_code, gw_code) == (0, 0), text
    assert "table2/0.2 adaptive lockstep split=outer: bounded" in text
    runs = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert len(runs) == 1 and runs[0]["scenario"] == "table2/0.2" and runs[0]["diverged"] is False
    assert all(math.isfinite(v) and v < 0.5 for v in runs[0]["rmse_m"]), runs[0]["rmse_m"]
    assert (tmp_path / "gateway.npz").exists()


def test_given_a_diverging_scripted_flight_when_it_ends_then_the_gateway_says_diverged_and_exits_1(tmp_path):
    # the paper's literal gains at 250 Hz with 0.2 s of delay leave the 10 m bound within seconds
    plant_code, gw_code, text = _fly(tmp_path, {"duration_s": 15.0, "sim": {"control_dt_s": 0.004}},
                                     "--controller-config", "paper")
    assert plant_code == 0 and gw_code == 1, text
    assert "diverged" in text
    runs = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert runs[0]["diverged"] is True


def test_given_result_without_an_output_directory_when_started_then_it_refuses_with_a_clear_error(tmp_path):
    cfg = loopback_config(tmp_path, "res2", {}, scenario="table2/0.2", mode="lockstep")
    lines = cfg.read_text().splitlines()
    cfg.write_text("\n".join(ln for ln in lines if "gateway.npz" not in ln) + "\n")  # no gateway log
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg, "gateway", "--result")
        assert gw.wait_exit(60) == 2
    assert "--result needs --out DIR" in gw.text


def test_given_a_scripted_flight_when_the_gateway_is_stopped_before_it_ends_then_it_exits_0_without_a_result(
        tmp_path):
    # a user stopping a delay profile early (compose stop, Ctrl-C) shuts down cleanly: no failed verdict
    cfg = loopback_config(tmp_path, "res3", {"duration_s": 600.0, "sim": {"control_dt_s": 0.004}},
                          scenario="table2/0.2", mode="realtime")
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg, "gateway", "--result")
        gw.wait_for("gateway up", 120)
        plant = procs.plant(cfg)
        plant.wait_for("gateway alive", 60)
        gw.p.send_signal(signal.SIGTERM)
        gw_code = gw.wait_exit(10)
        plant.stop()
    assert gw_code == 0, gw.text
    assert "stopped before the plant's flight ended: no result written" in gw.text
    assert not (tmp_path / "results.json").exists()


def test_given_a_flight_whose_final_write_fails_when_it_ends_then_the_plant_keeps_it_and_the_gateway_says_no_result(
        tmp_path, monkeypatch):
    """Issue 26: the out folder was writable at start (both processes check) and is gone at the end (a file
    in its place): the plant keeps its flight in the rescue folder and says where; the gateway, its plant
    gone without a log in --out, ends after its grace with exit 1 and "no result" instead of waiting on."""
    import numpy as np

    rescue = tmp_path / "rescue"
    monkeypatch.setenv("QDELAY_SITL_RESCUE_DIR", str(rescue))
    out = tmp_path / "out"
    cfg = loopback_config(tmp_path, "res2", {"duration_s": 4.0, "sim": {"control_dt_s": 0.004}},
                          plant={"log": out / "plant.npz"}, gateway={"log": out / "gateway.npz"},
                          scenario="table2/0.2", mode="realtime")
    with Procs(tmp_path) as procs:
        gw = procs.gateway(cfg, "gateway", "--result")
        gw.wait_for("gateway up", 120)
        plant = procs.plant(cfg)
        plant.wait_for("gateway alive", 120)
        assert out.is_dir()  # made by the start-up checks
        out.rmdir()
        out.write_text("not a folder any more")
        plant_code = plant.wait_exit(180)
        gw_code = gw.wait_exit(60)
        ptext, gtext = plant.text, gw.text
    assert plant_code == 0 and gw_code == 1, ptext[-2000:] + gtext[-2000:]
    kept = list(rescue.glob("plant-*.npz"))
    assert len(kept) == 1 and f"KEPT at {kept[0]}" in ptext, ptext[-2000:]
    assert json.loads(str(np.load(kept[0])["meta"]))["complete"]
    assert "no flight log came to" in gtext and "no result" in gtext, gtext[-2000:]
    assert list(rescue.glob("gateway-*.npz"))  # the gateway's own log kept too
