"""Run a campaign: skip the runs already recorded in DIR, run the rest on an executor, write each task's
rows as it finishes, then ``runs.parquet``, ``summary.json`` and the report. A progress line says the runs
done, failed and the time left."""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from qdelay_sitl.sweep.campaign import Campaign, code_version, keyed
from qdelay_sitl.sweep.execute import chunks
from qdelay_sitl.sweep.store import Store


@dataclass
class Progress:
    """``sweep: 120/200 runs, 2 failed, 40 recorded before, 3.1 runs/s, ETA 26 s`` at most once a second."""

    total: int
    before: int
    stream: object = sys.stderr
    done: int = 0
    failed: int = 0
    t0: float = field(default_factory=time.perf_counter)
    _last: float = 0.0

    def update(self, rows: list[dict]) -> None:
        self.done += len(rows)
        self.failed += sum(r["status"] == "failed" for r in rows)
        now = time.perf_counter()
        if now - self._last >= 1.0 or self.before + self.done >= self.total:
            self._last = now
            print(self.line(now), file=self.stream, flush=True)

    def line(self, now: float | None = None) -> str:
        el = (now or time.perf_counter()) - self.t0
        rate = self.done / el if el > 0 else 0.0
        left = self.total - self.before - self.done
        eta = f"{left / rate:.0f} s" if rate > 0 else "?"
        return (f"sweep: {self.before + self.done}/{self.total} runs, {self.failed} failed, "
                f"{self.before} recorded before, {rate:.2f} runs/s, ETA {eta}")


def todo(specs: list[dict], store: Store, retry_failed: bool = False) -> list[dict]:
    done = store.done_keys(retry_failed)
    return [s for s in specs if s["key"] not in done]


def _write_meta(camp: Campaign, out: Path, n: int) -> None:
    meta = {"campaign": camp.name, "source": str(camp.source), "runs": n, "code_version": code_version()}
    (out / "campaign.json").write_text(json.dumps(meta, indent=2) + "\n")


def run_campaign(camp: Campaign, out: Path, ex, *, retry_failed: bool = False, batch_size: int | None = None,
                 report: bool = True, stream=sys.stderr) -> dict:
    """Run ``camp`` on the executor ``ex`` (entered here) into ``out``; returns the summary (``report.py``).

    KeyboardInterrupt: the tasks in flight are lost, every finished one is on disk; ``runs.parquet`` is
    written with what is recorded and the interrupt goes on up."""
    from qdelay_sitl.sweep import report as sweep_report

    specs = keyed(camp)
    store = Store(out)
    store.open()
    _write_meta(camp, out, len(specs))
    left = todo(specs, store, retry_failed)
    prog = Progress(len(specs), len(specs) - len(left), stream)
    print(f"sweep: {camp.name}: {len(specs)} runs, {len(left)} to run on {ex.name}", file=stream, flush=True)

    def on_done(rows: list[dict]) -> None:
        store.write(rows)
        prog.update(rows)

    try:
        if left:
            with ex:
                ex.run(chunks(left, batch_size or camp.batch_size), on_done)
    finally:
        table = store.consolidate(specs)
    summary = sweep_report.summarise(table.to_pylist(), camp, len(specs))
    summary["wall_s"] = round(time.perf_counter() - prog.t0, 2)
    summary["ran_now"] = prog.done
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False, default=str) + "\n")
    if report:
        sweep_report.write_report(summary, table.to_pylist(), out)
    return summary


def calibrate(camp: Campaign, n: int | None = None, sim_s: float = 2.0) -> dict:
    """``--dry-run``: fly one batch of the first runs in this process for at most ``sim_s`` simulated
    seconds each and scale the wall time per simulated second to the whole campaign on this machine."""
    from qdelay_sitl.config.scenarios import load_scenario
    from qdelay_sitl.sweep.tasks import run_chunk, warm_up

    specs = keyed(camp)
    sample = specs[: n or min(len(specs), camp.batch_size)]
    warm = warm_up()
    lengths = {s: load_scenario(s, overrides={"duration_s": camp.duration_s} if camp.duration_s else None).duration_s
               for s in camp.scenarios}
    short = [{**s, "duration_s": min(sim_s, lengths[s["scenario"]])} for s in sample]
    t0 = time.perf_counter()
    run_chunk(short)
    per_sim_s = (time.perf_counter() - t0) / sum(s["duration_s"] for s in short)
    total_sim = sum(lengths[s["scenario"]] for s in specs)
    return {"runs": len(specs), "sample_runs": len(short), "warm_up_s": round(warm, 2),
            "wall_per_sim_s": per_sim_s, "estimate_s": math.ceil(per_sim_s * total_sim)}
