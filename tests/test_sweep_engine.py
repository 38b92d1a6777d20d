"""``reproduce`` and ``margin`` on the campaign engine: their runs on a real local Dask cluster (two worker
processes) give the same results.json / margin.json content as the in-process batch, wall times aside."""

from __future__ import annotations

import dataclasses
import json

import pytest

from qdelay_sitl.cli import build_parser
from qdelay_sitl.sim.runner import run_batch
from qdelay_sitl.sweep.engine import batches

pytestmark = pytest.mark.timeout(300)


def test_given_reproduce_and_margin_then_they_take_the_cluster_options():
    p = build_parser()
    assert p.parse_args(["reproduce", "--workers", "2"]).workers == 2
    assert p.parse_args(["margin", "--scheduler", "tcp://h:8786"]).scheduler == "tcp://h:8786"
    with pytest.raises(SystemExit):
        p.parse_args(["margin", "--scheduler", "tcp://h:8786", "--workers", "2"])


def test_given_a_local_dask_cluster_when_reproduce_and_margin_run_on_it_then_their_results_are_unchanged():
    from qdelay_sitl.tools.experiments import run_variants
    from qdelay_sitl.tools.margin import Settings, run_study

    settings = dataclasses.replace(Settings.quick(), duration_s=3.0, mc_runs=4)
    summaries = lambda by: {k: [r.summary() for r in rs] for k, rs in by.items()}  # noqa: E731
    local_variants = summaries(run_variants(duration_s=2.0, batch=run_batch))
    local_margin = run_study(settings)["margin_json"]
    with batches(workers=2, batch_size=12) as batch:
        assert batch is not run_batch
        dask_variants = summaries(run_variants(duration_s=2.0, batch=batch))
        dask_margin = run_study(settings, batch=batch)["margin_json"]
    # JSON text as written (NaN of diverged runs included), wall_s aside
    assert json.dumps(dask_variants, sort_keys=True) == json.dumps(local_variants, sort_keys=True)
    assert len(local_variants["robust/position"]) == 33
    local_margin.pop("wall_s")
    dask_margin.pop("wall_s")
    assert json.dumps(dask_margin, sort_keys=True) == json.dumps(local_margin, sort_keys=True)
