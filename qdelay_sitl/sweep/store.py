"""A campaign's results on disk, written as they finish: ``DIR/parts/*.parquet``, one file per finished task,
each written to a temporary name and renamed into place (so a part is whole or absent, whatever stops the
campaign), and ``DIR/runs.parquet``, every run once, in the campaign's order (``consolidate``).

A rerun reads the keys of the parts (``done_keys``) and runs only the others; a key written twice (a task
re-run after its worker was lost just as it had finished) is kept once, first written first.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from qdelay_sitl.sweep.campaign import SPEC_COLUMNS
from qdelay_sitl.sweep.tasks import OUTCOME_COLUMNS

_STR = {"scenario", "controller", "controller_kind", "controller_config", "delay_kind", "delay", "disturbance",
        "delay_on", "split", "delay_measurement", "key", "status", "error", "outcome"}
_INT = {"run", "draw", "seed"}
_BOOL = {"diverged"}
COLUMNS = ("run", "key", *SPEC_COLUMNS, *OUTCOME_COLUMNS)
SCHEMA = pa.schema([(c, pa.string() if c in _STR else pa.int64() if c in _INT else pa.bool_() if c in _BOOL
                     else pa.float64()) for c in COLUMNS])
RUNS_FILE = "runs.parquet"


class Store:
    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.parts = self.out_dir / "parts"

    def open(self) -> None:
        self.parts.mkdir(parents=True, exist_ok=True)

    def write(self, rows: list[dict]) -> Path:
        """One finished task's rows as a new part (atomic: temporary file, fsync, rename)."""
        table = pa.Table.from_pylist([{c: r.get(c) for c in COLUMNS} for r in rows], schema=SCHEMA)
        name = uuid.uuid4().hex
        tmp = self.parts / f".{name}.tmp"
        pq.write_table(table, tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        final = self.parts / f"{name}.parquet"
        os.replace(tmp, final)
        return final

    def _part_files(self) -> list[Path]:
        return sorted(self.parts.glob("*.parquet"), key=lambda p: (p.stat().st_mtime_ns, p.name))

    def read_parts(self) -> pa.Table:
        """Every part written so far (a part that cannot be read is left out: its runs run again)."""
        tables = []
        for p in self._part_files():
            try:
                tables.append(pq.read_table(p, schema=SCHEMA))
            except (OSError, pa.ArrowException):
                continue
        return pa.concat_tables(tables) if tables else SCHEMA.empty_table()

    def done_keys(self, retry_failed: bool = False) -> set[str]:
        t = self.read_parts()
        keys, status = t.column("key").to_pylist(), t.column("status").to_pylist()
        return {k for k, s in zip(keys, status, strict=True) if not (retry_failed and s == "failed")}

    def consolidate(self, specs: list[dict]) -> pa.Table:
        """``runs.parquet``: the runs of ``specs`` recorded so far, once each, in campaign order (``run``).

        With failed runs retried, a later ok row of a key replaces its failed one."""
        order = {s["key"]: s["run"] for s in specs}
        rows: dict[str, dict] = {}
        for r in self.read_parts().to_pylist():
            k = r["key"]
            if k in order and (k not in rows or (rows[k]["status"] == "failed" and r["status"] == "ok")):
                rows[k] = {**r, "run": order[k]}
        table = pa.Table.from_pylist(sorted(rows.values(), key=lambda r: r["run"]), schema=SCHEMA)
        tmp = self.out_dir / f".{RUNS_FILE}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.out_dir / RUNS_FILE)
        return table
