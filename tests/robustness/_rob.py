"""Shared pieces of the robustness suite: scenario files in tmp_path, a passive Zenoh monitor that checks
every command and state sample on the wire for NaN/Inf (parsing the bytes itself, since the strict decoder
would turn a NaN into a decode error), flight-log checks and the bounded / failsafe / stopped outcome."""

from __future__ import annotations

import json
import math
import struct
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from _proc_helpers import REPO, ZENOH, loopback_config, toml_value

from qdelay_sitl import wire
from qdelay_sitl.config.scenarios import load_scenario
from qdelay_sitl.trajectories import reference_grid
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import open_session

CONTROLLERS = REPO / "qdelay_sitl" / "configs" / "controllers"
PAPER_BASE = REPO / "qdelay_sitl" / "configs" / "scenarios" / "paper_base.toml"
_HDR = struct.Struct("<2sBBIIdQ")


def write_scenario(tmp: Path, delay: dict, *, duration_s: float = 8.0, controller: str = "lowgain",
                   delay_on: str = "all", control_dt_s: float = 0.004, name: str = "scenario") -> Path:
    """A scenario TOML in ``tmp`` on the paper's base with the given ``[delay]`` table (relative trace
    paths resolve against ``tmp``)."""
    lines = [f"include = {toml_value(PAPER_BASE)}", f"controller = {toml_value(CONTROLLERS / f'{controller}.toml')}",
             f'delay_on = "{delay_on}"', f"duration_s = {duration_s!r}", "[delay]"]
    lines += [f"{k} = {toml_value(v)}" for k, v in delay.items()]
    lines += ["[sim]", f"control_dt_s = {control_dt_s!r}"]
    path = tmp / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def flight_config(tmp: Path, vehicle: str, scenario: Path, mode: str, plant: dict | None = None) -> Path:
    return loopback_config(tmp, vehicle, {}, plant=plant, scenario=scenario, mode=mode)


def endpoints(cfg: Path) -> list[str]:
    d = tomllib.loads(cfg.read_text())
    return list(d["plant"]["listen"]) + list(d["gateway"]["listen"])


@dataclass
class WireCounts:
    commands: int = 0
    commands_nonfinite: int = 0
    states: int = 0
    states_nonfinite: int = 0
    links: list = field(default_factory=list)  # (monotonic time, LinkStats)


class Monitor:
    """A third Zenoh peer connected to plant and gateway that watches ``state``, the command key and
    ``link`` of one vehicle without taking part in the loop."""

    def __init__(self, cfg: Path, vehicle: str, split: str = "full") -> None:
        self.vehicle, self.split = vehicle, split
        self.c = WireCounts()
        self.lock = threading.Lock()
        self._eps = endpoints(cfg)
        self.session = None

    def _vec(self, sample) -> tuple[int, bool]:
        b = sample.payload.to_bytes()
        _m, _v, _k, _veh, seq, t_s, _st = _HDR.unpack_from(b)
        vals = np.frombuffer(b, dtype="<f8", offset=_HDR.size)
        return seq, bool(np.all(np.isfinite(vals)) and math.isfinite(t_s))

    def _on_cmd(self, sample) -> None:
        _, ok = self._vec(sample)
        with self.lock:
            self.c.commands += 1
            self.c.commands_nonfinite += not ok

    def _on_state(self, sample) -> None:
        _, ok = self._vec(sample)
        with self.lock:
            self.c.states += 1
            self.c.states_nonfinite += not ok

    def _on_link(self, sample) -> None:
        st = wire.decode(sample.payload).link
        with self.lock:
            self.c.links.append((time.monotonic(), st))

    def __enter__(self) -> Monitor:
        # the peer config carries connect retries: the monitor opens before plant and gateway listen
        self.session = open_session(ZENOH / "peer-plant.json5", listen=[], connect=self._eps)
        s, v = self.session, self.vehicle
        s.declare_subscriber(keys.command(v, self.split), self._on_cmd)
        s.declare_subscriber(keys.state(v), self._on_state)
        s.declare_subscriber(keys.link(v), self._on_link)
        return self

    def __exit__(self, *exc) -> None:
        from qdelay_sitl.zenoh_session import close_quietly

        close_quietly(self.session)


@dataclass
class FlightLog:
    arrays: dict
    meta: dict

    @property
    def link(self) -> dict:
        return self.meta["link"]


def load_flight_log(path: Path) -> FlightLog:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return FlightLog(arrays, meta)


def flight_outcome(log: FlightLog, scenario_path: Path) -> dict:
    """Bounded / stopped / failsafe, the largest tracking error, and NaN/Inf counts of the logged state
    and rotor speeds (rows at or after a divergence stop carry NaN by design and are excluded)."""
    scen = load_scenario(str(scenario_path))
    _, ref_p, _, _, _ = reference_grid(scen)
    a, m = log.arrays, log.meta
    step = a["step"]
    stopped = int(m["stopped_at_step"])
    keep = step < stopped if stopped >= 0 else np.ones(step.shape, bool)
    p, q, r = a["p_enu_m"][keep], a["q_wxyz"][keep], a["rotor_rad_s"][keep]
    nonfinite = int((~np.isfinite(p)).sum() + (~np.isfinite(q)).sum() + (~np.isfinite(r)).sum())
    err = np.linalg.norm(p - ref_p[step[keep]], axis=1) if keep.any() else np.array([math.nan])
    bounded = stopped < 0 and bool(np.all(err < scen.divergence_bound_m))
    return {
        "bounded": bounded, "stopped_at_step": stopped, "failsafe_events": int(m["failsafe_events"]),
        "max_error_m": float(np.nanmax(err)), "log_nonfinite": nonfinite, "steps": int(m["steps"]),
        "k_steps": int(m["k_steps"]), "complete": bool(m["complete"]),
    }


def binomial_ok(k: int, n: int, p: float, z: float = 4.5, inflate: float = 1.0) -> tuple[bool, float]:
    """|k - n p| within ``z`` standard deviations (times ``inflate`` for correlated losses); returns
    (ok, the bound on the count)."""
    sd = math.sqrt(max(n * p * (1.0 - p), 0.25)) * inflate
    return abs(k - n * p) <= z * sd, z * sd
