"""``qdelay-sitl sweep CAMPAIGN.toml --out DIR [--dry-run] [--scheduler ADDR | --workers N]``: a campaign
(``qdelay_sitl.sweep``) on this machine or on Dask; DIR gets runs.parquet, summary.json, report.md/.png.

Exit codes: 0 done (failed runs are in the table), 2 a bad campaign or option (nothing run), 130 interrupted
(every finished run is recorded: the same command resumes)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a campaign of runs (a grid of controllers x axes x seeds), "
                                     "locally or on Dask, resumable")
    p.add_argument("campaign", type=Path, help="campaign TOML (see examples/campaigns/)")
    p.add_argument("--out", type=Path, required=True, help="output directory (a rerun resumes into it)")
    p.add_argument("--dry-run", action="store_true", help="check the campaign, print its run count and an "
                   "estimated time from a short calibration; run nothing else")
    add_cluster_options(p)
    p.add_argument("--batch-size", type=int, metavar="N", help="runs per task (default: the campaign's, 16)")
    p.add_argument("--retry-failed", action="store_true", help="run the runs recorded as failed again")
    p.set_defaults(func=_run)


def _workers(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def add_cluster_options(p: argparse.ArgumentParser) -> None:
    """``--scheduler ADDR`` | ``--workers N``: where the runs go (default: this process)."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDR", help="a Dask scheduler to run on, e.g. tcp://HOST:8786 "
                       "(workers: pip install 'qdelay-sitl[cluster]')")
    where.add_argument("--workers", type=_workers, metavar="N", help="a local Dask cluster of N worker processes")


def _run(args: argparse.Namespace) -> int:
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.sweep.campaign import load_campaign
    from qdelay_sitl.sweep.execute import executor
    from qdelay_sitl.sweep.run import calibrate, run_campaign

    err = lambda msg: print(f"qdelay-sitl sweep: {msg}", file=sys.stderr)  # noqa: E731
    if args.batch_size is not None and args.batch_size < 1:
        err(f"--batch-size must be >= 1, got {args.batch_size}")
        return 2
    try:
        camp = load_campaign(args.campaign)
    except ConfigError as exc:
        err(str(exc))
        return 2
    if args.dry_run:
        est = calibrate(camp)
        print(f"{camp.name}: {est['runs']} runs; estimated {est['estimate_s']} s on this machine "
              f"({est['wall_per_sim_s'] * 1e3:.1f} ms wall per simulated second, from {est['sample_runs']} "
              f"calibration runs; kernels loaded in {est['warm_up_s']} s)")
        return 0
    if args.out.exists() and not args.out.is_dir():
        err(f"--out {args.out}: exists and is not a directory")
        return 2
    try:
        summary = run_campaign(camp, args.out, executor(args.scheduler, args.workers), retry_failed=args.retry_failed,
                               batch_size=args.batch_size)
    except KeyboardInterrupt:
        err(f"interrupted: the finished runs are in {args.out}; the same command resumes")
        return 130
    for c, st in summary["controllers"].items():
        print(f"{c}: {st['bounded']}/{st['runs']} bounded, {st['failed']} failed, 3-D RMSE p50 "
              f"{st['rmse_3d_p50_m']} m")
    print(f"{summary['recorded']}/{summary['runs']} runs recorded ({summary['failed']} failed, {summary['ran_now']} "
          f"run now) in {summary['wall_s']} s; wrote {args.out}")
    return 0
