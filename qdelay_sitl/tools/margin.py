"""Delay margins, beyond the paper: how much delay each controller keeps bounded, with and without payload.

Everything runs in the batched in-process runner (``runner.run_batch``), many runs per kernel call:

* **Margins.** For each controller (headline adaptive, the paper's literal adaptive, nominal, Lee), payload
  (0 and 0.7 kg) and delay placement (outer loop, all loops), and for the full split's controllers
  (``FULL_SPLIT_CONTROLLERS``, delay on all loops): the largest constant delay in
  ``[lo, hi]`` that keeps the run bounded over the run length, found by bisection to ``resolution``.
  Every case bisects in lockstep, so each bisection step is one batch.
* **Map.** 3-D RMSE over a grid of constant delay x payload (outer loop), per controller.
* **Monte Carlo.** Seeded random draws shared by every controller (paired): payload uniform in
  ``[0, 0.7]`` kg, half the runs a constant delay uniform in ``[0, 0.8]`` s and half the paper's
  time-varying profile (0-0.8 s) with a random period, and a random phase of the paper's disturbance.

Settings. Margins extend the paper's delay tables: payload 0 is Table 2's setting (exact model, no
disturbance, ``table2/0``), payload 0.7 kg Table 3's (the payload unknown to the controller, m_hat = 1 kg,
the paper's disturbance, ``table3/0``). The map and the Monte Carlo vary the payload in Section 4.3's
setting (nominal m_hat = 1 kg against a true 1.2 kg + payload, the paper's disturbance), so their
"payload 0" still has a 0.2 kg mismatch. All on the Section 4 trajectory. "Bounded" means the position
error stayed within the scenario's 10 m bound for the whole run (``metrics.diverged``); runs that left
it are counted out,
whether they left through a steady offset or blew up (the report tells the two apart).

Bisection assumes that a controller bounded at some delay is bounded at every smaller one; ``margin.md``
lists the map beside the margins so that a non-monotone case shows.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from qdelay_sitl.config.scenarios import Scenario, load_scenario, resolve_controller_config
from qdelay_sitl.control.params import load_controller_config
from qdelay_sitl.delay.measurement import DelayMeasurement
from qdelay_sitl.sim.results import RunResult
from qdelay_sitl.sim.runner import RunSpec, run_batch

#: (controller kind, controller config name = "variant"): headline adaptive, literal adaptive, baselines.
CONTROLLERS: tuple[tuple[str, str], ...] = (
    ("adaptive", "unknown_delay"), ("adaptive", "robust"), ("adaptive", "paper"), ("nominal", "robust"),
    ("lee", "robust"),
)
#: The full split's controllers (control/motor_predictor.py: predictor feedback on the motor commands in flight):
#: margins with the delay on all loops only (their predictor replaces the outer split's), no map or Monte Carlo.
FULL_SPLIT_CONTROLLERS: tuple[tuple[str, str], ...] = (
    ("adaptive", "measured_full"), ("adaptive", "unknown_delay_full"),
)
#: Mismatch study: the measured-delay controllers, the delays [s] and the faults of what they are told; per
#: kind the largest fault below / above exact kept bounded ("low", "high") by bisection over [0, span].
MISMATCH_CONTROLLERS = (("adaptive", "robust"),)
MISMATCH_DELAYS_S = (0.2, 0.4, 0.8)
MISMATCH_SPAN = {"scale": (1.0, 1.0, 2.0), "bias_s": (0.0, 0.8, 0.8), "noise_s": (0.0, 0.0, 0.4),
                 "offset_s": (0.0, 0.8, 0.8)}  # kind: (exact value, span below, span above)
PAYLOADS_KG = (0.0, 0.7)
DELAY_ONS = ("position", "all")
#: Section 4.3's setting (nominal model, paper disturbance); payload and delay are set per run.
BASE_SCENARIO = "table3/0"
#: The margins' settings by payload: Table 2's (exact model, no disturbance) and Table 3's.
MARGIN_BASE = {0.0: "table2/0", 0.7: "table3/0"}
MC_PAYLOAD_MAX_KG = 0.7
MC_DELAY_MAX_S = 0.8


@dataclass(frozen=True)
class Case:
    """One margin to find: a controller (kind + config name), where the delay acts, and the payload."""

    controller: str
    variant: str
    delay_on: str
    payload_kg: float


@dataclass(frozen=True)
class MismatchCase:
    """A measured-delay controller at a constant delay, told it with a fault of ``kind`` below or above."""

    controller: str
    variant: str
    delay_s: float
    kind: str
    side: str  # "low" | "high"


@dataclass(frozen=True)
class Settings:
    """Sizes of the study. ``quick()`` is a smoke-test version (short runs, coarse grids)."""

    duration_s: float = 60.0
    lo_s: float = 0.0
    hi_s: float = 1.5
    resolution_s: float = 0.01
    map_delays_s: tuple[float, ...] = tuple(round(0.1 * i, 2) for i in range(11))
    map_payloads_kg: tuple[float, ...] = tuple(round(0.1 * i, 2) for i in range(8))
    mc_runs: int = 200
    seed: int = 8

    @staticmethod
    def quick() -> Settings:
        return Settings(duration_s=8.0, resolution_s=0.05, map_delays_s=(0.0, 0.5, 1.0), map_payloads_kg=(0.0, 0.7),
                        mc_runs=6)


def bisect_margins(
    bounded: Callable[[list[tuple[Case, float]]], list[bool]],
    cases: Sequence[Case],
    lo_s: float,
    hi_s: float,
    resolution_s: float,
) -> dict[Case, float]:
    """Largest delay in ``[lo_s, hi_s]`` each case keeps bounded, to ``resolution_s``, by bisection.

    ``bounded`` evaluates a batch of (case, delay) pairs at once (one runner batch per step). A case not
    bounded at ``lo_s`` gets ``lo_s``; one bounded at ``hi_s`` gets ``hi_s``. Delays are kept on the
    ``resolution_s`` grid so that the answer is a grid point known to be bounded.
    """
    if not (resolution_s > 0.0 and hi_s > lo_s):
        raise ValueError(f"need hi_s > lo_s and resolution_s > 0, got {lo_s}, {hi_s}, {resolution_s}")
    grid = lambda h: round(round(h / resolution_s) * resolution_s, 10)  # noqa: E731
    lo = {c: grid(lo_s) for c in cases}
    hi = {c: grid(hi_s) for c in cases}
    ends = bounded([(c, lo[c]) for c in cases] + [(c, hi[c]) for c in cases])
    n = len(cases)
    result: dict[Case, float] = {}
    open_cases = []
    for i, c in enumerate(cases):
        if not ends[i]:
            result[c] = lo[c]
        elif ends[n + i]:
            result[c] = hi[c]
        else:
            open_cases.append(c)
    while open_cases:
        mids = [(c, grid(0.5 * (lo[c] + hi[c]))) for c in open_cases]
        ok = bounded(mids)
        still = []
        for (c, h), b in zip(mids, ok, strict=True):
            if b:
                lo[c] = h
            else:
                hi[c] = h
            if hi[c] - lo[c] > resolution_s * 1.5:
                still.append(c)
            else:
                result[c] = lo[c]
        open_cases = still
    return {c: result[c] for c in cases}


def study_scenario(
    payload_kg: float, delay: dict, duration_s: float, phase_rad: float = 0.0, base: str = BASE_SCENARIO
) -> Scenario:
    """The Section 4.3 setting with this payload [kg], delay profile table and disturbance phase [rad]."""
    return load_scenario(base, overrides={
        "payload_kg": float(payload_kg), "delay": delay, "duration_s": float(duration_s),
        "disturbance_phase_rad": float(phase_rad), "name": "margin", "table": 0, "row": "margin",
    })


class _Runner:
    """Builds specs for (controller, variant, delay_on, scenario) and runs them in one batch."""

    def __init__(self, settings: Settings, batch=run_batch) -> None:
        self.s = settings
        self.batch = batch  # the runner's, or the campaign engine's on Dask (qdelay_sitl.sweep.engine)
        self.configs = {v: load_controller_config(resolve_controller_config(v))
                        for _, v in CONTROLLERS + FULL_SPLIT_CONTROLLERS}
        self.runs = 0

    def spec(self, controller: str, variant: str, delay_on: str, scen: Scenario) -> RunSpec:
        return RunSpec(dataclasses.replace(scen, controller=self.configs[variant]), controller, delay_on)

    def run(self, specs: list[RunSpec]) -> list[RunResult]:
        self.runs += len(specs)
        return self.batch(specs)

    def told(self, pairs: list[tuple[MismatchCase, float]]) -> list[bool]:
        """Bounded runs of a measured-delay controller told the delay with a fault (Table 3's setting)."""
        specs = []
        for c, m in pairs:
            exact, _, _ = MISMATCH_SPAN[c.kind]
            fault = DelayMeasurement(**{c.kind: exact + (m if c.side == "high" else -m)}, seed=1)
            scen = study_scenario(0.7, {"kind": "constant", "delay_s": c.delay_s}, self.s.duration_s,
                                  base=MARGIN_BASE[0.7])
            specs.append(self.spec(c.controller, c.variant, "position",
                                   dataclasses.replace(scen, delay_measurement=fault)))
        return [not r.diverged for r in self.run(specs)]

    def bounded(self, pairs: list[tuple[Case, float]]) -> list[bool]:
        specs = [
            self.spec(c.controller, c.variant, c.delay_on,
                      study_scenario(c.payload_kg, {"kind": "constant", "delay_s": h}, self.s.duration_s,
                                     base=MARGIN_BASE[c.payload_kg]))
            for c, h in pairs
        ]
        return [not r.diverged for r in self.run(specs)]


def rmse_3d(r: RunResult) -> float:
    """Norm of the per-axis RMSE [m] (= sqrt of the mean squared error norm); inf when not bounded."""
    return math.inf if r.diverged else float(np.linalg.norm(r.rmse_m))


def monte_carlo_draws(n: int, seed: int) -> list[dict]:
    """``n`` seeded draws: payload [kg], delay table, disturbance phase [rad] (shared by all controllers)."""
    rng = np.random.default_rng(seed)
    draws = []
    for i in range(n):
        payload = float(rng.uniform(0.0, MC_PAYLOAD_MAX_KG))
        if i % 2 == 0:
            delay = {"kind": "constant", "delay_s": round(float(rng.uniform(0.0, MC_DELAY_MAX_S)), 4)}
        else:  # the paper's h(t) = 0.4 (1 - cos(2 pi t / T)), 0-0.8 s, with a random period
            delay = {"kind": "paper_variable", "period_s": round(float(rng.uniform(10.0, 30.0)), 3)}
        draws.append({"payload_kg": payload, "delay": delay, "phase_rad": float(rng.uniform(0.0, 2 * math.pi))})
    return draws


def _delay_payload_map(runner: _Runner, settings: Settings) -> dict[tuple[str, str], dict]:
    """Per controller the delay x payload grid (position delay): 3-D RMSE [m] and outcome of each cell."""
    grid_specs, where = [], []
    for k, v in CONTROLLERS:
        for i, h in enumerate(settings.map_delays_s):
            for j, p in enumerate(settings.map_payloads_kg):
                scen = study_scenario(p, {"kind": "constant", "delay_s": h}, settings.duration_s)
                grid_specs.append(runner.spec(k, v, "position", scen))
                where.append((k, v, i, j))
    maps: dict[tuple[str, str], dict] = {
        (k, v): {"delays_s": list(settings.map_delays_s), "payloads_kg": list(settings.map_payloads_kg),
                 "rmse_3d_m": np.full((len(settings.map_delays_s), len(settings.map_payloads_kg)), np.nan),
                 "outcome": [[""] * len(settings.map_payloads_kg) for _ in settings.map_delays_s]}
        for k, v in CONTROLLERS
    }
    for (k, v, i, j), r in zip(where, runner.run(grid_specs), strict=True):
        maps[k, v]["rmse_3d_m"][i, j] = rmse_3d(r)
        maps[k, v]["outcome"][i][j] = r.outcome or ("diverged" if r.diverged else "bounded")
    return maps


def _monte_carlo(runner: _Runner, settings: Settings) -> tuple[list[dict], dict[tuple[str, str], list[RunResult]]]:
    """The seeded draws (payload, delay, phase) flown by every controller: (draws, runs per controller)."""
    draws = monte_carlo_draws(settings.mc_runs, settings.seed)
    mc_specs, mc_where = [], []
    for d in draws:
        scen = study_scenario(d["payload_kg"], d["delay"], settings.duration_s, d["phase_rad"])
        for k, v in CONTROLLERS:
            mc_specs.append(runner.spec(k, v, "position", scen))
            mc_where.append((k, v))
    per: dict[tuple[str, str], list[RunResult]] = {kv: [] for kv in CONTROLLERS}
    for kv, r in zip(mc_where, runner.run(mc_specs), strict=True):
        per[kv].append(r)
    return draws, per


def _mc_summary(per: dict[tuple[str, str], list[RunResult]]) -> list[dict]:
    """Per controller: runs, bounded runs, median and 95th percentile of the bounded runs' 3-D RMSE [m]."""
    montecarlo = []
    for (k, v), rs in per.items():
        ok = [rmse_3d(r) for r in rs if not r.diverged]
        montecarlo.append({
            "controller": k, "variant": v, "runs": len(rs), "bounded": len(ok),
            "rmse_3d_p50_m": float(np.percentile(ok, 50)) if ok else None,
            "rmse_3d_p95_m": float(np.percentile(ok, 95)) if ok else None,
        })
    return montecarlo


def _mismatch(runner: _Runner, settings: Settings) -> list[dict]:
    """Per measured-delay controller, delay and fault kind the bounded range [low, high] of the told value
    (Table 3's setting: 0.7 kg unknown, the paper's disturbance), by bisection on each side of exact."""
    cases = [MismatchCase(k, v, h, kind, side) for k, v in MISMATCH_CONTROLLERS for h in MISMATCH_DELAYS_S
             for kind in MISMATCH_SPAN for side in ("low", "high") if MISMATCH_SPAN[kind][1 if side == "low" else 2]]
    found: dict[MismatchCase, float] = {}
    for side in ("low", "high"):
        for span in sorted({MISMATCH_SPAN[c.kind][1 if side == "low" else 2] for c in cases if c.side == side}):
            group = [c for c in cases if c.side == side and MISMATCH_SPAN[c.kind][1 if side == "low" else 2] == span]
            found.update(bisect_margins(runner.told, group, 0.0, span, span / 32))
    out = []
    for k, v in MISMATCH_CONTROLLERS:
        for h in MISMATCH_DELAYS_S:
            for kind, (exact, _, _) in MISMATCH_SPAN.items():
                lo = found.get(MismatchCase(k, v, h, kind, "low"), 0.0)
                hi = found.get(MismatchCase(k, v, h, kind, "high"), 0.0)
                out.append({"controller": k, "variant": v, "delay_s": h, "kind": kind,
                            "low": round(exact - lo, 4), "high": round(exact + hi, 4),
                            "delay_info": runner.configs[v].with_kind(k).delay_info})
    return out


def run_study(settings: Settings = Settings(), progress: Callable[[str], None] | None = None,
              batch=run_batch) -> dict:
    """Margins, map and Monte Carlo. Returns a dict with ``margin_json`` (the file's content: margins,
    montecarlo, wall_s), ``map`` (per controller: delays, payloads, rmse_3d grid, outcome grid) and the
    Monte-Carlo runs' details for the report."""
    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    runner = _Runner(settings, batch)
    cases = [Case(k, v, d, p) for k, v in CONTROLLERS for d in DELAY_ONS for p in PAYLOADS_KG]
    cases += [Case(k, v, "all", p) for k, v in FULL_SPLIT_CONTROLLERS for p in PAYLOADS_KG]
    say(f"margins: {len(cases)} bisections in lockstep")
    margins = bisect_margins(runner.bounded, cases, settings.lo_s, settings.hi_s, settings.resolution_s)
    say("map: delay x payload")
    maps = _delay_payload_map(runner, settings)
    say(f"Monte Carlo: {settings.mc_runs} draws x {len(CONTROLLERS)} controllers")
    draws, per = _monte_carlo(runner, settings)
    montecarlo = _mc_summary(per)
    say("mismatch: the measured-delay controllers told a wrong delay")
    mismatch = _mismatch(runner, settings)
    wall = time.perf_counter() - t0
    told = runner.configs
    doc = {
        "margins": [
            {"controller": c.controller, "variant": c.variant, "delay_on": c.delay_on,
             "payload_kg": c.payload_kg, "margin_s": round(m, 4),
             "delay_info": told[c.variant].with_kind(c.controller).delay_info}
            for c, m in margins.items()
        ],
        "montecarlo": [{**m, "delay_info": told[m["variant"]].with_kind(m["controller"]).delay_info}
                       for m in montecarlo],
        "mismatch": mismatch,
        "wall_s": round(wall, 2),
    }
    mc_detail = {
        f"{k}/{v}": {
            "left_the_bound": sum(r.outcome == "left the bound" for r in rs),
            "diverged": sum(r.outcome == "diverged" for r in rs),
        }
        for (k, v), rs in per.items()
    }
    return {"margin_json": doc, "map": maps, "mc_detail": mc_detail, "runs": runner.runs, "settings": settings,
            "draws": draws}
