"""The campaign model: a campaign TOML checked key by key (errors name the file and the key, exit 2, nothing
run), expanded into run specs in a fixed order with stable keys; Monte Carlo draws paired across
controllers; a failing run recorded as failed; a run's row the same whatever batch it shares."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from qdelay_sitl.strict import ConfigError
from qdelay_sitl.sweep.campaign import expand, keyed, load_campaign

BASE = """
name = "t"
scenarios = ["table3/0"]
controllers = ["robust", {label = "nominal", config = "robust", kind = "nominal"}]
duration_s = 0.5
"""


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "camp.toml"
    p.write_text(body)
    return p


def test_given_axes_as_lists_and_ranges_when_expanded_then_every_combination_once_controller_fastest(tmp_path):
    camp = load_campaign(_write(tmp_path, BASE + """
[axes]
delay_s = {start = 0.0, stop = 0.4, step = 0.2}
payload_kg = [0.0, 0.7]
split = ["outer", "full"]
[montecarlo]
draws = 2
payload_kg = [0.0, 0.1]
""".replace('payload_kg = [0.0, 0.7]\n', '')))
    specs = expand(camp)
    assert camp.n_runs == len(specs) == 3 * 2 * 2 * 2
    assert [s["delay_s"] for s in specs[:8:2]] == [0.0, 0.0, 0.0, 0.0] and specs[-1]["delay_s"] == 0.4
    assert {s["delay_on"] for s in specs} == {"position", "all"} and {s["split"] for s in specs} == {"outer", "full"}
    assert [s["controller"] for s in specs[:2]] == ["robust", "nominal"]
    # draws are paired: both controllers of a draw fly the same drawn payload and seed, draws differ
    assert specs[0]["payload_kg"] == specs[1]["payload_kg"] and specs[0]["seed"] == specs[1]["seed"]
    assert specs[0]["payload_kg"] != specs[2]["payload_kg"] and 0.0 <= specs[0]["payload_kg"] <= 0.1
    keys = [s["key"] for s in keyed(camp)]
    assert len(set(keys)) == len(keys) and keys == [s["key"] for s in keyed(load_campaign(camp.source))]


def test_given_an_edited_scenario_file_then_the_runs_get_new_keys(tmp_path):
    scen = tmp_path / "s.toml"
    scen.write_text('include = "table3/0"\npayload_kg = 0.1\n')
    body = BASE.replace('["table3/0"]', '["s.toml"]')
    k1 = keyed(load_campaign(_write(tmp_path, body)))[0]["key"]
    scen.write_text('include = "table3/0"\npayload_kg = 0.2\n')
    assert keyed(load_campaign(_write(tmp_path, body)))[0]["key"] != k1


@pytest.mark.parametrize(("extra", "key", "words"), [
    ('\n[axes]\ndelay_s = [0.1, -0.2]\n', "axes.delay_s[1]", ">= 0.0"),
    ('\n[axes]\nloss = [1.5]\n', "axes.loss[0]", "<= 1.0"),
    ('\n[axes]\ndelay_on = ["outer"]\n', "axes.delay_on[0]", "must be one of"),
    ('\n[axes]\ndelay_on = ["all"]\nsplit = ["full"]\n', "axes.split", "not both"),
    ('\n[axes]\ndelay = [{kind = "constant", delay_z = 1}]\n', "axes.delay[0].delay_z", "unknown key"),
    ('\n[axes]\npayload = [0.1]\n', "axes.payload", "unknown key"),
    ('\n[axes]\ndelay_s = {start = 0.0, stop = 1.0}\n', "axes.delay_s.step", "required"),
    ('\n[axes]\npayload_kg = [0.1]\n[montecarlo]\npayload_kg = [0.0, 0.5]\n', "axes.payload_kg", "not both"),
    ('\n[montecarlo]\ndraws = 0\n', "montecarlo.draws", ">= 1"),
    ('\nbatch_size = "x"\n', "batch_size", "expected an integer"),
    ('\n[axes]\ndelay_measurement = [{}, {scale = -1}]\n', "axes.delay_measurement[1].scale", ">= 0.0"),
    ('\n[axes]\ndelay_measurement = [{source = "gps"}]\n', "axes.delay_measurement[0].source", "must be one of"),
    ('\n[axes]\ndelay_measurement = [0.5]\n', "axes.delay_measurement[0]", "expected a table"),
    ('\n[axes]\npayload_kg = [0.7, 1e300]\n', "axes.payload_kg[1]", "<= 1000"),
])
def test_given_a_bad_campaign_key_then_the_error_names_the_file_and_the_key(tmp_path, extra, key, words):
    path = _write(tmp_path, BASE + extra)
    with pytest.raises(ConfigError) as e:
        load_campaign(path)
    assert e.value.file == str(path.resolve()) and e.value.key == key and words in e.value.message


@pytest.mark.parametrize(("old", "new", "key"), [
    ('["table3/0"]', '["table9/0"]', "scenarios[0]"),
    ('"robust", {', '"robustt", {', "controllers[0]"),
    ('kind = "nominal"', 'kind = "pid"', "controllers[1].kind"),
])
def test_given_an_unknown_scenario_or_controller_then_the_error_names_the_campaign_key(tmp_path, old, new, key):
    path = _write(tmp_path, BASE.replace(old, new))
    with pytest.raises(ConfigError) as e:
        load_campaign(path)
    assert e.value.key == key


def test_given_a_broken_campaign_when_swept_then_exit_2_and_nothing_written(tmp_path):
    path = _write(tmp_path, BASE + '\n[axes]\njitter_s = [-1]\n')
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "sweep", str(path), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"{path.resolve()}: axes.jitter_s[0]: must be >= 0.0" in r.stderr
    assert not out.exists()


def test_given_a_run_that_raises_then_it_is_a_failed_row_with_its_error_and_the_others_fly(tmp_path):
    from qdelay_sitl.sweep.tasks import run_chunk

    specs = keyed(load_campaign(_write(tmp_path, BASE + '\n[axes]\ndelay_s = [0.0, 0.1]\n')))
    bad = dict(specs[1], delay=json.dumps({"kind": "trace", "path": str(tmp_path / "missing.csv")}))
    rows = run_chunk([specs[0], bad, *specs[2:]])
    assert [r["status"] for r in rows] == ["ok", "failed", "ok", "ok"]
    assert "trace file not found" in rows[1]["error"] and rows[1]["outcome"] is None
    alone = run_chunk([specs[2]])[0]
    assert all(alone[k] == rows[2][k] or (isinstance(alone[k], float) and math.isnan(alone[k]))
               for k in alone if k != "wall_s")


def test_given_dry_run_then_the_run_count_and_an_estimate_are_printed_and_nothing_is_written(tmp_path):
    path = _write(tmp_path, BASE + '\n[axes]\ndelay_s = [0.0, 0.1, 0.2]\n[montecarlo]\ndraws = 4\n')
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "qdelay_sitl.cli", "sweep", str(path), "--out", str(out), "--dry-run"],
                       capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stderr
    m = __import__("re").search(r"t: 24 runs; estimated (\d+) s on this machine .* from 16 calibration runs", r.stdout)
    assert m and int(m.group(1)) >= 1, r.stdout
    assert not out.exists()


def test_given_a_delay_measurement_axis_then_the_measured_controller_is_told_each_and_the_headline_none(tmp_path):
    """Issue 23's missing axis: what a measured-delay controller is told, faulted per run. The measured
    controller's flights differ along it; the unknown-delay headline (told only the bound) flies the same
    flight whatever the table says."""
    from qdelay_sitl.sweep.tasks import run_chunk

    body = """
name = "told"
scenarios = ["table2/variable"]
controllers = ["measured", "unknown_delay"]
duration_s = 6.0
[axes]
delay_measurement = [{}, {scale = 1.5}, {source = "round_trip"}]
"""
    specs = keyed(load_campaign(_write(tmp_path, body)))
    assert len(specs) == 6 and len({s["delay_measurement"] for s in specs}) == 3
    rows = run_chunk(specs)
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    by = {(r["controller"], r["delay_measurement"]): r["rmse_3d_m"] for r in rows}
    told = [by[("measured", m)] for m in sorted({s["delay_measurement"] for s in specs})]
    headline = [by[("unknown_delay", m)] for m in sorted({s["delay_measurement"] for s in specs})]
    assert len(set(told)) == 3 and len(set(headline)) == 1, (told, headline)
