"""``qdelay-sitl reproduce --out DIR``: all 11 rows of Tables 1-3 x 3 controllers x parameter variants."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from qdelay_sitl.commands.sweep import add_cluster_options


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="run every row of the paper's Tables 1-3 and write a report")
    p.add_argument("--out", type=Path, default=Path("results"), help="output directory (default: results)")
    p.add_argument("--quick", action="store_true", help="5 s runs: a smoke test of the whole pipeline")
    p.add_argument("--literal-map", action="store_true",
                   help="also map where the paper's own law holds over the values it leaves open (alpha, omega "
                        "of both loops, 6 delayed rows, 240 more 10 s runs: about a minute)")
    add_cluster_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from qdelay_sitl.output import check_out_dir, staged
    from qdelay_sitl.strict import ConfigError

    out = check_out_dir(args.out, "--out", files=("results.json", "report.md"), dirs=("figures",))
    try:
        with staged(out, "--out", owned=("results.json", "report.md", "figures")) as tmp:
            from qdelay_sitl.sweep.engine import batches
            from qdelay_sitl.tools.experiments import reproduce

            with batches(args.scheduler, args.workers) as batch:
                reproduce(tmp, quick=args.quick, batch=batch, literal=args.literal_map)
    except ConfigError as exc:  # every config is loaded before the batch starts and before anything is written
        print(f"qdelay-sitl reproduce: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}", file=sys.stderr)
    return 0
