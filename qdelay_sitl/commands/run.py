"""``qdelay-sitl run NAME [--controller K] [--controller-config NAME|PATH] [--delay-on all|position] [--figures]
--out DIR``: one scenario in-process.

The figures are drawn only when asked for (``--figures``): matplotlib's import and the drawing of the five
figures cost more than the rest of a 10 s flight's whole process."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from qdelay_sitl.delay.site import DELAY_ON_CODES


def add_parser(sub: argparse._SubParsersAction) -> None:
    from qdelay_sitl.cli_args import number

    p = sub.add_parser("run", help="fly one scenario in-process (no network)")
    p.add_argument("scenario", help="scenario name (e.g. table3/variable) or a TOML path")
    p.add_argument("--controller", choices=("adaptive", "nominal", "lee"), default=None,
                   help="controller kind (default: the scenario's)")
    p.add_argument("--controller-config", metavar="NAME|PATH", default=None,
                   help="controller parameter file: a name in configs/controllers/ (unknown_delay = the headline, "
                   "paper = the paper's literal gains) or a TOML path (default: the scenario's)")
    p.add_argument("--delay-on", choices=tuple(DELAY_ON_CODES), default=None, help="override the scenario's")
    p.add_argument("--duration", type=number(min=0.0, min_exclusive=True, allow_inf=True), default=None,
                   help="override the run length [s]")
    p.add_argument("--figures", action="store_true",
                   help="also draw the run's figures into DIR/figures (PNG; off by default: they cost more than "
                   "the flight)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output directory")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    """Fly it with the cyclic garbage collector paused: a run's imports (numpy, numba, the project) and its
    kernel's load make ~10^6 objects, over which the collector ran a full collection and a few hundred young
    ones (~0.08 s of a warm 10 s run's CPU); the flight itself makes none per step, so what a run leaves in
    reference cycles is bounded. The collector is as it was on the way out (a caller's ``main([...])``)."""
    from qdelay_sitl.commands import collector_paused

    with collector_paused():
        return _fly(args)


def _fly(args: argparse.Namespace) -> int:
    from qdelay_sitl.config.scenarios import load_scenario, resolve_controller_config
    from qdelay_sitl.output import check_out_dir, staged
    from qdelay_sitl.sim.runner import RunSpec, run_batch
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.tools import report

    out = check_out_dir(args.out, "--out", files=("results.json",), dirs=("figures",))
    try:
        ov: dict = {"duration_s": args.duration} if args.duration is not None else {}
        if args.controller_config is not None:
            ov["controller"] = str(resolve_controller_config(args.controller_config))
        s = load_scenario(args.scenario, overrides=ov or None)
        if math.isinf(s.duration_s):
            raise ConfigError(s.source, "duration_s", "inf (a ground-station session with no end) cannot be "
                                                      "flown in-process: give --duration SECONDS")
    except ConfigError as exc:
        if args.duration is not None and exc.key == "duration_s":  # the value came from the option
            exc = ConfigError("command line", "--duration", exc.message)
        print(f"qdelay-sitl run: {exc}", file=sys.stderr)
        return 2
    kind = args.controller or s.controller.kind
    with staged(out, "--out", owned=("results.json", "figures")) as tmp:
        res = run_batch([RunSpec(s, kind, args.delay_on)], progress=True)
        report.write_results_json(res, tmp / "results.json")
        if args.figures:
            from qdelay_sitl.tools import plots

            (tmp / "figures").mkdir()
            plots.plot_all(res, tmp / "figures")
    r = res[0]
    paper = "" if r.paper_rmse_m is None else f" (paper {list(r.paper_rmse_m)})"
    print(f"{r.scenario} {r.controller} delay_on={r.delay_on}: rmse_m={[round(v, 4) for v in r.rmse_m]}{paper}"
          f"{' DIVERGED' if r.diverged else ''}")
    return 0
