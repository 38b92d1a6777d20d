"""A campaign file, checked key by key, expanded into run specs (pure: reads TOML files, runs nothing).

Schema (every key checked; an unknown key or a bad value is a ``ConfigError`` naming this file and the key)::

    name = "controller-comparison"      # default: the file's stem
    scenarios = ["table3/0"]            # scenario names or .toml paths (relative to this file)
    controllers = ["robust", {label = "nominal", config = "robust", kind = "nominal"}]
                                        # a controller config name / .toml path (its own kind), or a table
    duration_s = 10.0                   # optional: every scenario's run length [s]
    seed = 0                            # the campaign's seed (Monte Carlo draws, jitter and loss seeds)
    batch_size = 16                     # runs per task (one kernel call per task)
    [axes]                              # each a list or a range {start, stop, step} / {start, stop, num}
    delay_s = [0.0, 0.2, 0.4]           # constant delays [s]
    delay = [{kind = "paper_variable"}] # delay profile tables (qdelay_sitl.delay.profile_from_config)
    jitter_s = [0.0, 0.05]              # uniform jitter of full width [s] on every delay
    loss = [0.0, 0.05]                  # probability that a command is lost
    payload_kg = [0.0, 0.7]
    disturbance = ["none", "paper"]
    disturbance_phase_rad = [0.0]
    delay_on = ["position", "all"]      # or split = ["outer", "full"] (the same axis, by its SITL name)
    delay_measurement = [{}, {scale = 0.5}, {bias_s = 0.1}, {source = "round_trip"}]
                                        # what a measured-delay controller is told ([delay_measurement]
                                        # tables, qdelay_sitl/delay/measurement.py; {}: the exact echo)
    [montecarlo]
    draws = 20                          # draws per grid point, paired across controllers and axes
    payload_kg = [0.0, 0.7]             # uniform ranges drawn per draw (instead of the axis of that name)
    delay_s = [0.0, 0.8]
    disturbance_phase_rad = [0.0, 6.283185307179586]

An axis not given leaves the scenario's own value (its column is empty). Draw ``d`` has the seed
``SeedSequence([seed, d])``: it seeds the draw's uniform values and the jitter and loss of every run of
that draw, so a run's result depends only on its spec. ``spec_key`` hashes a spec with the code version
and the resolved inputs (scenario and controller files after includes): a rerun finds its finished runs.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qdelay_sitl.delay.site import DELAY_ON_CODES, DELAY_ON_FOR_SPLIT
from qdelay_sitl.limits import MAX_PAYLOAD_KG
from qdelay_sitl.strict import ConfigError, Section, load_toml

#: The axes in the order they nest (the last varies fastest, then the draw, then the controller).
AXES = ("delay", "jitter_s", "loss", "payload_kg", "disturbance", "disturbance_phase_rad", "delay_on",
        "delay_measurement")
MC_PARAMS = ("payload_kg", "delay_s", "disturbance_phase_rad")
#: Spec columns, in table order.
SPEC_COLUMNS = ("scenario", "controller", "controller_kind", "controller_config", "duration_s", "delay_kind",
                "delay_s", "delay", "jitter_s", "loss", "payload_kg", "disturbance", "disturbance_phase_rad",
                "delay_on", "split", "delay_measurement", "draw", "seed")
_MAX_RUNS = 10_000_000


@dataclass(frozen=True)
class ControllerChoice:
    label: str
    config: str  # a name or an absolute .toml path
    kind: str | None  # None: the config's own


@dataclass(frozen=True)
class Campaign:
    name: str
    source: Path
    scenarios: tuple[str, ...]
    controllers: tuple[ControllerChoice, ...]
    duration_s: float | None
    seed: int
    batch_size: int
    axes: dict  # axis name -> tuple of values (delay: JSON strings of profile tables)
    draws: int
    mc: dict  # MC_PARAMS name -> (lo, hi)
    digests: dict  # (scenario, controller label) -> digest of the resolved inputs

    @property
    def n_runs(self) -> int:
        n = len(self.scenarios) * len(self.controllers) * self.draws
        return n * math.prod(len(v) for v in self.axes.values())


def _values(sec: Section, name: str) -> list:
    """An axis: a non-empty list, or a numeric range {start, stop, step} (stop included) / {start, stop, num}."""
    raw = sec.raw(name)
    if isinstance(raw, dict):
        r = Section(raw, sec.file, sec.key(name))
        start, stop = r.number("start"), r.number("stop")
        if r.has("num"):
            num = r.integer("num", min=1)
            vals = np.linspace(start, stop, num)
        else:
            step = r.number("step", min=0.0, min_exclusive=True)
            if stop < start:
                raise r.error("stop", f"must be >= start ({start}), got {stop}")
            vals = start + step * np.arange(int(math.floor((stop - start) / step + 1e-9)) + 1)
        r.done()
        return [round(float(v), 12) for v in vals]
    if not isinstance(raw, list) or not raw:
        raise sec.error(name, f"expected a non-empty list or a range table {{start, stop, step}}, got {raw!r}")
    return raw


def _numbers(sec: Section, name: str, lo: float | None = None, hi: float | None = None) -> tuple[float, ...]:
    out = []
    for i, v in enumerate(_values(sec, name)):
        k = f"{name}[{i}]"
        out.append(Section({k: v}, sec.file, sec.prefix).number(k, min=lo, max=hi))
    return tuple(out)


def _strings(sec: Section, name: str, choices: tuple[str, ...]) -> tuple[str, ...]:
    vals = _values(sec, name)
    for i, v in enumerate(vals):
        if v not in choices:
            raise ConfigError(sec.file, f"{sec.key(name)}[{i}]", f"must be one of {', '.join(choices)}; got {v!r}")
    return tuple(vals)


def _delay_axis(sec: Section, base_dir: Path) -> tuple[str, ...] | None:
    """Constant delays of ``delay_s`` then the profile tables of ``delay``, each checked, as JSON."""
    from qdelay_sitl.delay import profile_from_config

    tables = [{"kind": "constant", "delay_s": h} for h in _numbers(sec, "delay_s", lo=0.0)] if sec.has(
        "delay_s") else []
    if sec.has("delay"):
        for i, t in enumerate(_values(sec, "delay")):
            if not isinstance(t, dict):
                raise ConfigError(sec.file, f"axes.delay[{i}]", f"expected a delay profile table, got {t!r}")
            profile_from_config(t, base_dir, source=sec.file, key=f"axes.delay[{i}]")
            if isinstance(t.get("path"), str):  # a trace: relative to this file, wherever the run flies
                t = {**t, "path": str((base_dir / t["path"]).resolve())}
            tables.append(t)
    return tuple(json.dumps(t, sort_keys=True) for t in tables) if tables else None


def _measurement_axis(sec: Section) -> tuple[str, ...]:
    """``delay_measurement`` tables, each checked as a scenario's ``[delay_measurement]``, as JSON."""
    from qdelay_sitl.delay.measurement import delay_measurement_from_section

    out = []
    for i, t in enumerate(_values(sec, "delay_measurement")):
        if not isinstance(t, dict):
            raise ConfigError(sec.file, f"axes.delay_measurement[{i}]", f"expected a table, got {t!r}")
        delay_measurement_from_section(Section(dict(t), sec.file, f"axes.delay_measurement[{i}]"))
        out.append(json.dumps(t, sort_keys=True))
    return tuple(out)


def _axes(sec: Section, base_dir: Path, mc: dict) -> dict:
    axes: dict = {}
    delay = _delay_axis(sec, base_dir)
    if delay is not None:
        axes["delay"] = delay
    for name, lo, hi in (("jitter_s", 0.0, None), ("loss", 0.0, 1.0), ("payload_kg", 0.0, MAX_PAYLOAD_KG),
                         ("disturbance_phase_rad", None, None)):
        if sec.has(name):
            axes[name] = _numbers(sec, name, lo, hi)
    if sec.has("disturbance"):
        axes["disturbance"] = _strings(sec, "disturbance", ("none", "paper"))
    if sec.has("delay_on") and sec.has("split"):
        raise sec.error("split", "give delay_on or split, not both (split is delay_on by its SITL name)")
    if sec.has("delay_on"):
        axes["delay_on"] = _strings(sec, "delay_on", tuple(DELAY_ON_CODES))
    elif sec.has("split"):
        axes["delay_on"] = tuple(DELAY_ON_FOR_SPLIT[s] for s in _strings(sec, "split", tuple(DELAY_ON_FOR_SPLIT)))
    if sec.has("delay_measurement"):
        axes["delay_measurement"] = _measurement_axis(sec)
    for name in mc:
        if name in axes or (name == "delay_s" and "delay" in axes):
            raise sec.error(name, f"drawn in [montecarlo] too: give {name} as an axis or a draw, not both")
    sec.done()
    return {k: axes[k] for k in AXES if k in axes}


def _montecarlo(sec: Section) -> tuple[int, dict]:
    draws = sec.integer("draws", 1, min=1)
    mc = {}
    for name in MC_PARAMS:
        if sec.has(name):
            lo, hi = sec.vector(name, 2, min=0.0 if name != "disturbance_phase_rad" else None)
            if hi < lo:
                raise sec.error(name, f"expected [low, high] with low <= high, got [{lo}, {hi}]")
            mc[name] = (lo, hi)
    sec.done()
    return draws, mc


def _controllers(sec: Section, base_dir: Path) -> tuple[ControllerChoice, ...]:
    from qdelay_sitl.config.scenarios import resolve_controller_config
    from qdelay_sitl.control.params import KINDS

    raw = sec.raw("controllers")
    if not isinstance(raw, list) or not raw:
        raise sec.error("controllers", f"expected a non-empty list of names, paths or tables, got {raw!r}")
    out = []
    for i, c in enumerate(raw):
        key = f"controllers[{i}]"
        t = Section(c if isinstance(c, dict) else {"config": c}, sec.file, key)
        config = t.string("config")
        kind = t.string("kind", None, choices=KINDS) if t.has("kind") else None
        label = t.string("label", f"{kind}/{Path(config).stem}" if kind else Path(config).stem)
        t.done()
        path = base_dir / config if config.endswith(".toml") else None
        try:
            resolve_controller_config(str(path) if path else config)
        except ConfigError as e:
            raise ConfigError(sec.file, key if isinstance(c, str) else f"{key}.config", e.message) from None
        out.append(ControllerChoice(label, str(path.resolve()) if path else config, kind))
    labels = [c.label for c in out]
    if len(set(labels)) != len(labels):
        raise sec.error("controllers", f"two controllers share a label: {labels} (give each a label)")
    return tuple(out)


def _scenarios(sec: Section, base_dir: Path) -> tuple[str, ...]:
    from qdelay_sitl.config.scenarios import resolve_scenario_path

    raw = sec.raw("scenarios")
    if not isinstance(raw, list) or not raw or not all(isinstance(s, str) for s in raw):
        raise sec.error("scenarios", f"expected a non-empty list of scenario names or .toml paths, got {raw!r}")
    out = []
    for i, s in enumerate(raw):
        value = str((base_dir / s).resolve()) if s.endswith(".toml") else s
        try:
            resolve_scenario_path(value)
        except ConfigError as e:
            raise ConfigError(sec.file, f"scenarios[{i}]", e.message) from None
        out.append(value)
    return tuple(out)


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file, and load every scenario with every controller once (so a broken
    scenario or controller file fails here, before anything runs).

    Raises:
        ConfigError: naming the campaign file (or the scenario / controller file) and the key.
    """
    path = Path(path).resolve()
    sec = Section(load_toml(path), path)
    base_dir = path.parent
    name = sec.string("name", path.stem)
    scenarios = _scenarios(sec, base_dir)
    controllers = _controllers(sec, base_dir)
    duration = sec.number("duration_s", min=0.0, min_exclusive=True) if sec.has("duration_s") else None
    seed = sec.integer("seed", 0, min=0)
    batch_size = sec.integer("batch_size", 16, min=1)
    draws, mc = _montecarlo(sec.table("montecarlo"))
    axes = _axes(sec.table("axes"), base_dir, mc)
    sec.done()
    camp = Campaign(name, path, scenarios, controllers, duration, seed, batch_size, axes, draws, mc, {})
    if camp.n_runs > _MAX_RUNS:
        raise ConfigError(path, "axes", f"{camp.n_runs} runs: more than {_MAX_RUNS}; split the campaign")
    digests = {(s, c.label): inputs_digest(s, c, duration) for s in scenarios for c in controllers}
    return dataclasses.replace(camp, digests=digests)


def base_overrides(scenario: str, controller: ControllerChoice, duration_s: float | None) -> dict:
    del scenario
    out: dict = {"controller": controller.config}
    if duration_s is not None:
        out["duration_s"] = duration_s
    return out


def inputs_digest(scenario: str, controller: ControllerChoice, duration_s: float | None) -> str:
    """SHA-256 of the scenario as loaded with this controller (every include and file resolved), without
    the paths it was read from: an edit to a scenario, vehicle or controller file gives new keys."""
    from qdelay_sitl.config.scenarios import load_scenario

    s = load_scenario(scenario, controller_kind=controller.kind,
                      overrides=base_overrides(scenario, controller, duration_s))
    d = dataclasses.asdict(s)
    for k in ("base_dir", "source"):
        d.pop(k, None)
    d["controller"].pop("source", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=repr).encode()).hexdigest()


def draw_seed(seed: int, draw: int) -> int:
    return int(np.random.SeedSequence([seed, draw]).generate_state(1)[0])


def _draw_values(camp: Campaign, draw: int) -> dict:
    rng = np.random.default_rng(np.random.SeedSequence([camp.seed, draw, 1]))
    out = {}
    for name in MC_PARAMS:  # a fixed order, every range drawn, so draws do not depend on which are used
        lo, hi = camp.mc.get(name, (0.0, 0.0))
        v = float(rng.uniform(lo, hi))
        if name in camp.mc:
            out[name] = v
    return out


def _blank_spec() -> dict:
    return dict.fromkeys(SPEC_COLUMNS)


def expand(camp: Campaign) -> list[dict]:
    """Every run of the campaign as a flat spec (JSON scalars; ``SPEC_COLUMNS``), in a fixed order."""
    names = list(camp.axes)
    specs = []
    draws = [(d, draw_seed(camp.seed, d), _draw_values(camp, d)) for d in range(camp.draws)]
    for scenario in camp.scenarios:
        for point in itertools.product(*(camp.axes[n] for n in names)):
            for d, seed, drawn in draws:
                for c in camp.controllers:
                    s = _blank_spec()
                    s.update(scenario=scenario, controller=c.label, controller_kind=c.kind,
                             controller_config=c.config, duration_s=camp.duration_s, draw=d, seed=seed)
                    s.update(dict(zip(names, point, strict=True)))
                    v = dict(drawn)
                    if "delay_s" in v:
                        s["delay"] = json.dumps({"kind": "constant", "delay_s": v.pop("delay_s")})
                    s.update(v)
                    _delay_columns(s)
                    specs.append(s)
    return specs


def _delay_columns(s: dict) -> None:
    if s["delay"] is not None:
        t = json.loads(s["delay"])
        s["delay_kind"] = t.get("kind")
        s["delay_s"] = float(t["delay_s"]) if "delay_s" in t else None
    if s["delay_on"] is not None:
        from qdelay_sitl.delay.site import SPLIT_FOR_DELAY_ON

        s["split"] = SPLIT_FOR_DELAY_ON[s["delay_on"]]


@functools.cache
def code_version() -> str:
    """The package version and a SHA-256 over the package's sources and shipped configs (so a result is
    never reused by other code)."""
    from qdelay_sitl import __version__

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(__version__.encode())
    for p in sorted(root.rglob("*")):
        if p.is_file() and (p.suffix == ".py" or "configs" in p.relative_to(root).parts) and "__pycache__" not in (
                p.parts):
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"


def spec_key(spec: dict, digest: str) -> str:
    """The run's key: a hash of its spec, its resolved inputs and the code version."""
    body = json.dumps({"spec": spec, "inputs": digest, "code": code_version()}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()[:20]


def keyed(camp: Campaign) -> list[dict]:
    """``expand`` with each spec's ``key`` (and its index ``run``) added."""
    out = []
    for i, s in enumerate(expand(camp)):
        k = spec_key(s, camp.digests[s["scenario"], s["controller"]])
        out.append({"run": i, "key": k, **s})
    return out
