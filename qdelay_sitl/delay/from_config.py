"""Build a ``DelayProfile`` from a TOML-table-like dict, strictly (``qdelay_sitl.strict.Section``): unknown
key, wrong type or out-of-range value raises ``ConfigError`` naming the file and the dotted key.

Schema (all delays and times in seconds; seeds are integers >= 0, default 0):

    kind = "constant"        delay_s (>= 0, required)
    kind = "paper_variable"  period_s (> 0, default 20.0)                 -- see bases.py for h(t)
    kind = "trace"           path (str, required; relative to base_dir)   -- CSV "t,h"
    kind = "uniform_jitter"  base (table, one of the three above), width_s (>= 0), seed, offset_s (0)
    kind = "gaussian_jitter" base (table), sigma_s (>= 0), seed, offset_s (0), clip_sigma (> 0, 4.0)

  optional in every kind (the *_jitter kinds take their jitter at top level instead of a table):
    jitter      = {kind = "uniform", width_s, seed, offset_s} | {kind = "gaussian", sigma_s, seed, offset_s,
                   clip_sigma}
    loss        = {probability (0..1, default 0), seed, burst = {probability, mean_length (>= 1 samples),
                   max_length (int >= 1, default ceil(10 mean_length))}}
    duplication = {probability (0..1), seed}
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from qdelay_sitl.delay.bases import (
    PAPER_DEFAULT_PERIOD_S,
    BaseDelay,
    ConstantDelay,
    PaperVariableDelay,
    TraceDelay,
)
from qdelay_sitl.delay.noise import DuplicationModel, GaussianJitter, Jitter, LossModel, UniformJitter
from qdelay_sitl.delay.profile import DelayProfile
from qdelay_sitl.limits import MAX_BURST_SAMPLES, MAX_DELAY_S
from qdelay_sitl.strict import Section

_BASE_KEYS = {"constant": {"delay_s"}, "paper_variable": {"period_s"}, "trace": {"path"}}
_JITTER_KEYS = {"uniform": {"width_s", "seed", "offset_s"},
                "gaussian": {"sigma_s", "seed", "offset_s", "clip_sigma"}}
_EXTRAS = {"jitter", "loss", "duplication"}


def _only(sec: Section, allowed: set[str]) -> None:
    """Reject unknown keys before reading any value, so a typo is reported as itself."""
    for name in sec.data:
        if name not in allowed:
            raise sec.error(str(name), f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _kind(sec: Section, allowed: set[str]) -> str:
    return sec.string("kind", choices=tuple(sorted(allowed)))


def _base(sec: Section, kind: str, base_dir: Path) -> BaseDelay:
    if kind == "constant":
        return ConstantDelay(sec.number("delay_s", min=0.0, max=MAX_DELAY_S))
    if kind == "paper_variable":
        return PaperVariableDelay(sec.number("period_s", PAPER_DEFAULT_PERIOD_S, min=0.0, min_exclusive=True))
    rel = Path(sec.string("path"))
    path = rel if rel.is_absolute() else base_dir / rel
    if not path.is_file():
        raise sec.error("path", f"trace file not found: {path}")
    return TraceDelay.from_csv(path)  # malformed content: ConfigError naming the CSV file and line


def _jitter(sec: Section, kind: str) -> Jitter:
    seed = sec.integer("seed", 0, min=0)
    offset = sec.number("offset_s", 0.0, min=-MAX_DELAY_S, max=MAX_DELAY_S)
    if kind == "uniform":
        return UniformJitter(sec.number("width_s", min=0.0, max=2.0 * MAX_DELAY_S), seed=seed, offset_s=offset)
    return GaussianJitter(sec.number("sigma_s", min=0.0, max=MAX_DELAY_S), seed=seed, offset_s=offset,
                          clip_sigma=sec.number("clip_sigma", 4.0, min=0.0, min_exclusive=True, max=100.0))


def _loss(sec: Section) -> LossModel:
    _only(sec, {"probability", "seed", "burst"})
    p = sec.number("probability", 0.0, min=0.0, max=1.0)
    seed = sec.integer("seed", 0, min=0)
    if not sec.has("burst"):
        sec.done()
        return LossModel(p, seed=seed)
    b = sec.table("burst")
    _only(b, {"probability", "mean_length", "max_length"})
    mean = b.number("mean_length", 1.0, min=1.0, max=MAX_BURST_SAMPLES / 10.0)
    loss = LossModel(p, seed=seed, burst_probability=b.number("probability", min=0.0, max=1.0),
                     burst_mean_length=mean,
                     burst_max_length=b.integer("max_length", math.ceil(10.0 * mean), min=1, max=MAX_BURST_SAMPLES))
    b.done()
    sec.done()
    return loss


def _duplication(sec: Section) -> DuplicationModel:
    _only(sec, {"probability", "seed"})
    dup = DuplicationModel(sec.number("probability", min=0.0, max=1.0), seed=sec.integer("seed", 0, min=0))
    sec.done()
    return dup


def profile_from_config(cfg: dict[str, Any], base_dir: Path | str, *, source: str | Path = "<config>",
                        key: str = "delay") -> DelayProfile:
    """``DelayProfile`` from a config table (module docstring for the schema).

    Args:
        cfg: the table, e.g. ``{"kind": "constant", "delay_s": 0.2}``.
        base_dir: directory that relative trace paths are resolved against (usually the TOML file's).
        source: file name used in error messages.
        key: dotted key of ``cfg`` inside its file, prefixed to every key named in errors ("" for none).

    Raises:
        ConfigError: unknown key, missing key, wrong type, negative delay, probability outside [0, 1],
            missing or malformed trace file (then naming the CSV file and line).
    """
    base_dir = Path(base_dir)
    sec = Section(cfg, source, key)
    kind = _kind(sec, set(_BASE_KEYS) | {"uniform_jitter", "gaussian_jitter"})
    jitter: Jitter | None = None
    if kind in _BASE_KEYS:
        _only(sec, {"kind"} | _BASE_KEYS[kind] | _EXTRAS)
        base = _base(sec, kind, base_dir)
        if sec.has("jitter"):
            j = sec.table("jitter")
            jkind = _kind(j, set(_JITTER_KEYS))
            _only(j, {"kind"} | _JITTER_KEYS[jkind])
            jitter = _jitter(j, jkind)
            j.done()
    else:
        jkind = kind.removesuffix("_jitter")
        _only(sec, {"kind", "base", "loss", "duplication"} | _JITTER_KEYS[jkind])
        b = sec.table("base", required=True)
        bkind = _kind(b, set(_BASE_KEYS))
        _only(b, {"kind"} | _BASE_KEYS[bkind])
        base = _base(b, bkind, base_dir)
        b.done()
        jitter = _jitter(sec, jkind)
    loss = _loss(sec.table("loss")) if sec.has("loss") else None
    dup = _duplication(sec.table("duplication")) if sec.has("duplication") else None
    sec.done()
    return DelayProfile(base, jitter=jitter, loss=loss, duplication=dup)
