"""Bad input is stopped at the door (issue 25), as properties: hypothesis writes scenario, controller and SITL
TOMLs with non-finite, huge, negative, wrong-typed and non-UTF-8 values, and every loader either accepts the
file or raises the project's ``ConfigError`` naming the file -- never another exception. What a loader
accepts is then prepared as the in-process runner prepares it (reference grid, delay schedule, controller
rows), so nothing accepted fails later.

In-process and fast: the example budget is small enough for CI (``max_examples`` below)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from _proc_helpers import REPO, loopback_config
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.config.toml_writer import toml_value
from qdelay_sitl.control.params import KINDS, controller_config_from_dict
from qdelay_sitl.limits import DELAY_LINE_SLOTS, MAX_CONTROL_STEPS
from qdelay_sitl.strict import ConfigError, read_text

pytestmark = pytest.mark.timeout(300)
PAPER_BASE = REPO / "qdelay_sitl" / "configs" / "scenarios" / "paper_base.toml"
ROBUST = REPO / "qdelay_sitl" / "configs" / "controllers" / "robust.toml"
FAST = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))

# values a demanding user (or a typo) puts where a number goes
EDGE = st.sampled_from([0, 0.0, -0.0, -1, 1e-300, 1e-9, 1e6, 1e12, 1e300, -1e300, 2**31, 2**63 - 1, 2**63, 2**70,
                        math.nan, math.inf, -math.inf])
VALUE = st.one_of(
    EDGE,
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-2**70, max_value=2**70),
    st.text(max_size=6),
    st.booleans(),
    st.lists(st.one_of(EDGE, st.floats(), st.text(max_size=3)), max_size=4),
    st.just({}),
)
SMALL = st.one_of(st.floats(min_value=0.0, max_value=3.0), EDGE)
GOOD = st.floats(min_value=0.0005, max_value=2.0)
ANY = st.one_of(GOOD, GOOD, SMALL, VALUE)  # about half the values usable, so that many files load

SCENARIO_KEYS = {
    "": ["duration_s", "payload_kg", "disturbance_phase_rad", "ground_z_m", "table", "delay_on", "model", "row"],
    "sim": ["physics_dt_s", "control_dt_s", "log_dt_s"],
    "metrics": ["t_start_s", "divergence_bound_m"],
    "initial": ["position_enu_m", "velocity_enu_m_s", "yaw_rad"],
}
DELAY_KEYS = {
    "constant": ["delay_s"], "paper_variable": ["period_s"],
    "uniform_jitter": ["width_s", "seed", "offset_s"], "gaussian_jitter": ["sigma_s", "seed", "offset_s", "clip_sigma"],
}


@st.composite
def delay_tables(draw) -> dict:
    kind = draw(st.sampled_from(sorted(DELAY_KEYS)))
    t: dict = {"kind": kind}
    for k in DELAY_KEYS[kind]:
        if draw(st.booleans()):
            t[k] = draw(ANY)
    if kind.endswith("_jitter"):
        t["base"] = {"kind": "constant", "delay_s": draw(SMALL)}
    if draw(st.booleans()):
        burst = {k: draw(ANY) for k in ("probability", "mean_length", "max_length")
                 if draw(st.booleans())}
        t["loss"] = {"probability": draw(SMALL), **({"burst": burst} if burst else {})}
    return t


@st.composite
def scenario_texts(draw) -> str:
    """A scenario on the paper's base with a few keys changed; now and then a trace or jitter profile."""
    tables: dict[str, dict] = {"": {"duration_s": draw(st.one_of(st.floats(0.001, 3.0), EDGE))}}
    for _ in range(draw(st.integers(0, 3))):
        sec = draw(st.sampled_from(sorted(SCENARIO_KEYS)))
        tables.setdefault(sec, {})[draw(st.sampled_from(SCENARIO_KEYS[sec]))] = draw(ANY)
    lines = [f"include = {toml_value(str(PAPER_BASE))}"]
    lines += [f"{k} = {toml_value(v)}" for k, v in tables.pop("").items()]
    if draw(st.booleans()):
        tables["delay"] = draw(delay_tables())
    for name, t in tables.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in t.items()]
    return "\n".join(lines) + "\n"


def _prepare_as_the_runner(s) -> None:
    """What the in-process runner builds before its first step, for a short accepted run."""
    from qdelay_sitl.sim.runner import RunSpec, _prepare

    if math.isinf(s.duration_s):  # a session with no end: `run` refuses it at its door, the runner never sees it
        return
    steps = round(s.duration_s / s.control_dt_s)
    assert 1 <= steps <= MAX_CONTROL_STEPS
    if steps <= 5000:
        b = _prepare([RunSpec(s, s.controller.kind, None)])
        assert b.k_steps == steps and b.ring_len <= DELAY_LINE_SLOTS + 3
        assert not np.any(np.isnan(b.rows))  # (inf is a row value: e.g. no upper limit of k_hat)


def _bytes(text: str, mangle: bytes | None) -> bytes:
    data = text.encode()
    return data if mangle is None else data[: len(data) // 2] + mangle + data[len(data) // 2:]


# bytes no UTF-8 text holds: a lone continuation byte, an overlong or truncated sequence, a surrogate
NON_UTF8 = st.one_of(st.none(), st.none(), st.none(), st.none(),
                     st.sampled_from([b"\x80", b"\xff\xfe", b"\xc3\x28", b"\xe2\x82", b"\xed\xa0\x80", b"caf\xe9"]))


@FAST
@given(text=scenario_texts(), mangle=NON_UTF8)
def test_given_any_scenario_toml_when_loaded_then_it_runs_or_is_a_config_error_naming_the_file(tmp_path_factory, text,
                                                                                              mangle):
    path = tmp_path_factory.mktemp("scen") / "s.toml"
    path.write_bytes(_bytes(text, mangle))
    try:
        s = load_scenario(str(path))
    except ConfigError as e:
        assert e.file and e.message, e
        event(f"refused: {e.key}")
        return
    event("accepted")
    _prepare_as_the_runner(s)


CONTROLLER_KEYS = ["m_hat_kg", "j_hat_kg_m2", "c_hat", "kind", "thrust", "desired_rates_filter_s",
                   "position.alpha", "position.omega", "attitude.alpha", "estimator.kind", "estimator.filter_s",
                   "predictor.kind", "predictor.max_delay_s", "lee.kx"]


@FAST
@given(edits=st.dictionaries(st.sampled_from(CONTROLLER_KEYS), st.one_of(ANY,
                             st.lists(st.lists(EDGE, min_size=3, max_size=3), min_size=3, max_size=3)),
                             min_size=1, max_size=3), control_dt=st.sampled_from([0.001, 0.004, 0.0001]))
def test_given_any_controller_values_when_a_scenario_flies_it_then_no_nan_reaches_the_law_or_a_config_error(
        tmp_path_factory, edits, control_dt):
    import tomllib

    from qdelay_sitl.control.params import controller_row

    data = tomllib.loads(read_text(ROBUST))
    for dotted, v in edits.items():
        *tables, key = dotted.split(".")
        t = data
        for name in tables:
            t = t.setdefault(name, {})
        t[key] = v
    tmp = tmp_path_factory.mktemp("ctrl")
    ctrl = tmp / "c.toml"
    ctrl.write_text("".join(f"{k} = {toml_value(v)}\n" for k, v in data.items()))
    scen = tmp / "s.toml"
    scen.write_text(f"include = {toml_value(str(PAPER_BASE))}\ncontroller = {toml_value(str(ctrl))}\n"
                    f"duration_s = 1.0\n[sim]\nphysics_dt_s = {min(control_dt, 0.001)!r}\n"
                    f"control_dt_s = {control_dt!r}\n")
    try:
        controller_config_from_dict(data, ctrl)
        s = load_scenario(str(scen))
    except ConfigError as e:
        assert e.file and e.message
        event("refused")
        return
    event("accepted")
    assert s.controller.kind in KINDS
    row = controller_row(s.controller, s.vehicle, s.control_dt_s)  # what the runner and the gateway build
    assert not np.any(np.isnan(row))  # a nan never reaches the law


SITL_KEYS = {
    "": ["mode", "split", "controller", "vehicle_id", "cpu"],
    "plant": ["watchdog_s", "exit_when_done", "failsafe", "delay_path", "listen", "log"],
    "gateway": ["listen", "mavlink", "mavlink_links", "log"],
    "overrides": ["duration_s", "payload_kg"],
}


@FAST
@given(edits=st.lists(st.tuples(st.sampled_from(sorted(SITL_KEYS)), st.data()), min_size=1, max_size=3),
       mangle=NON_UTF8)
def test_given_any_sitl_config_when_both_tables_are_read_then_ok_or_a_config_error(tmp_path_factory, edits, mangle):
    from qdelay_sitl.console.settings import load_sitl_config

    tmp = tmp_path_factory.mktemp("sitl")
    tables: dict[str, dict] = {"plant": {}, "gateway": {}, "overrides": {}}
    top: dict = {}
    for sec, data in edits:
        key = data.draw(st.sampled_from(SITL_KEYS[sec]))
        (top if sec == "" else tables[sec])[key] = data.draw(st.one_of(ANY, st.just(["udpout:x"])))
    scen = tmp / "scen.toml"
    scen.write_text(f"include = {toml_value(str(PAPER_BASE))}\nduration_s = 1.0\n")
    over = tables.pop("overrides")
    top.pop("scenario", None)
    cfg = loopback_config(tmp, "door", over, plant=tables["plant"], gateway=tables["gateway"], scenario=scen, **top)
    if mangle is not None:
        cfg.write_bytes(_bytes(cfg.read_text(), mangle))
    try:
        load_sitl_config(cfg)
    except ConfigError as e:
        assert e.file, e
        event(f"refused: {e.key}")
        return
    event("accepted")


@pytest.mark.parametrize("what", ["directory", "missing", "unreadable", "latin-1"])
def test_given_a_file_that_is_not_text_when_read_then_one_config_error_naming_it(tmp_path, what):
    p = tmp_path / "c.toml"
    if what == "directory":
        p.mkdir()
    elif what == "unreadable":
        p.write_text("a = 1\n")
        p.chmod(0)
    elif what == "latin-1":
        p.write_bytes("name = 'caf\u00e9'\n".encode("latin-1"))
    import os

    if what == "unreadable" and os.geteuid() == 0:
        pytest.skip("root reads a file of mode 0")  # the other three cases still run as root
    with pytest.raises(ConfigError) as err:
        read_text(p, "file", "--config")
    assert err.value.file == str(p) and err.value.key == "--config"
    words = {"directory": "is a directory", "missing": "not found", "latin-1": "not UTF-8"}
    assert words.get(what, "") in str(err.value)


def test_given_the_cli_controller_choices_then_they_are_the_laws_kinds():
    from qdelay_sitl.cli_args import CONTROLLER_KINDS

    assert tuple(CONTROLLER_KINDS) == tuple(KINDS)


def test_given_a_delay_the_delay_line_cannot_hold_when_the_scenario_loads_then_refused_naming_the_range(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(f'include = {toml_value(str(PAPER_BASE))}\nduration_s = 2.0\n[delay]\nkind = "constant"\n'
                 'delay_s = 5.0\n')
    with pytest.raises(ConfigError, match=r"delay: the largest delay of this profile, 5 s, must be <= 4.096 s"):
        load_scenario(str(p))
    p.write_text(p.read_text().replace("delay_s = 5.0", "delay_s = 4.0"))
    assert load_scenario(str(p)).delay["delay_s"] == 4.0


@pytest.mark.parametrize("extra,key,words", [
    ("duration_s = 1e12", "duration_s", "must be <= 20000 s"),
    ("duration_s = 0.0001", "duration_s", "at least one control step"),
    ("[metrics]\nt_start_s = 100", "metrics.t_start_s", "must be <= 1.99 s"),
    ("[sim]\nlog_dt_s = 1e300", "sim.log_dt_s", "must be <= 3600"),
    ("payload_kg = 1e300", "payload_kg", "must be <= 1000"),
])
def test_given_a_run_its_metrics_or_memory_cannot_take_when_loaded_then_refused(tmp_path, extra, key, words):
    p = tmp_path / "s.toml"
    dur = "" if extra.startswith("duration_s") else "duration_s = 2.0\n"
    p.write_text(f'include = {toml_value(str(PAPER_BASE))}\n{dur}{extra}\n')
    with pytest.raises(ConfigError) as err:
        load_scenario(str(p))
    assert err.value.key == key and words in err.value.message, err.value


def test_read_text_drops_a_bom(tmp_path: Path):
    p = tmp_path / "b.toml"
    p.write_bytes(b"\xef\xbb\xbfa = 1\n")
    assert read_text(p) == "a = 1\n"
