"""``qdelay-sitl fly NAME``: fly one scenario through the plant and gateway processes over Zenoh and write
what ``qdelay-sitl run`` writes (``results.json`` with one entry, PNG figures), plus the flight logs."""

from __future__ import annotations

import sys
from pathlib import Path


def add_parser(subparsers) -> None:
    from qdelay_sitl.cli_args import CONTROLLER_KINDS, number
    from qdelay_sitl.limits import MAX_PAYLOAD_KG
    from qdelay_sitl.procutil import add_split_argument

    p = subparsers.add_parser("fly", help="fly one scenario through plant and gateway processes over Zenoh")
    p.add_argument("name", help="scenario name (e.g. table2/0.2) or TOML path")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    add_split_argument(p)
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="controller kind (default: the scenario's)")
    p.add_argument("--controller-config", metavar="NAME|PATH",
                   help="controller parameter file: a name in configs/controllers/ or a TOML (default: the scenario's)")
    p.add_argument("--payload-kg", type=number(min=0.0, max=MAX_PAYLOAD_KG), metavar="KG",
                   help="override the scenario's payload [kg]")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--config", help="SITL config (name or TOML path) whose settings to use (ports are chosen fresh)")
    p.add_argument("--duration", type=number(min=0.0, min_exclusive=True), help="override the scenario's duration [s]")
    p.add_argument("--control-dt", type=number(min=0.0, min_exclusive=True), help="override the control period [s]")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def derived_config(args, out: Path) -> Path:
    """The SITL config this flight runs with: the user's (or none) + scenario, mode, fresh ports, logs."""
    from qdelay_sitl.config.paths import config_file
    from qdelay_sitl.config.sitl import resolve_sitl_config, scenario_cli_overrides, split_overrides
    from qdelay_sitl.config.toml_writer import dump_sitl_config
    from qdelay_sitl.launcher import free_ports
    from qdelay_sitl.strict import load_toml

    data: dict = {}
    if args.config is not None:
        data = load_toml(resolve_sitl_config(args.config))
        for sec in ("plant", "gateway"):
            data.get(sec, {}).pop("zenoh", None)
        if "state_delay" in data.get("plant", {}):
            data["plant"]["state_delay"] = dict(data["plant"]["state_delay"])
    name = args.name
    data["scenario"] = str(Path(name).resolve()) if name.endswith(".toml") else name
    data["mode"] = args.mode
    if args.controller:
        data["controller"] = args.controller
    ov = dict(data.get("overrides", {}))
    if args.duration is not None:
        ov["duration_s"] = args.duration
    if args.control_dt is not None:
        ov["sim"] = {**ov.get("sim", {}), "control_dt_s": args.control_dt}
    ov.update(scenario_cli_overrides(args))
    if getattr(args, "split", None) is not None:  # resolved here, so the written sitl.toml flies it as is
        from qdelay_sitl.config.scenarios import load_scenario

        scen = load_scenario(data["scenario"], overrides=ov or None)
        src = resolve_sitl_config(args.config) if args.config is not None else "command line"
        ov.update(split_overrides(args.split, {**(scen.sitl or {}), **data}, ov, scen.delay_on, src))
        data["split"] = args.split
    if ov:
        data["overrides"] = ov
    pp, gp = free_ports(2)
    data["plant"] = {**data.get("plant", {}), "zenoh": str(config_file("zenoh/peer-plant.json5")),
                     "listen": [f"tcp/127.0.0.1:{pp}"], "connect": [f"tcp/127.0.0.1:{gp}"],
                     "log": str(out / "plant.npz"), "exit_when_done": True}
    data["gateway"] = {**data.get("gateway", {}), "zenoh": str(config_file("zenoh/peer-gateway.json5")),
                       "listen": [f"tcp/127.0.0.1:{gp}"], "connect": [f"tcp/127.0.0.1:{pp}"],
                       "log": str(out / "gateway.npz")}
    # keep top-level keys first so the file reads naturally
    ordered = {k: v for k, v in data.items() if not isinstance(v, dict)}
    ordered.update({k: v for k, v in data.items() if isinstance(v, dict)})
    return dump_sitl_config(ordered, out / "sitl.toml")


def run(args) -> int:
    from qdelay_sitl.config.scenarios import resolve_scenario_path
    from qdelay_sitl.console.settings import load_sitl_config
    from qdelay_sitl.launcher import ChildSpec, Launcher
    from qdelay_sitl.output import check_out_dir
    from qdelay_sitl.procutil import stop_event_on_signals
    from qdelay_sitl.strict import ConfigError
    from qdelay_sitl.tools.flight_result import result_from_logs
    from qdelay_sitl.tools.report import write_results_json

    out, made, cfg_path = None, False, None
    try:
        out = check_out_dir(args.out, "--out", files=("results.json", "sitl.toml", "plant.npz", "gateway.npz"))
        resolve_scenario_path(args.name)  # a scenario that cannot be found stops before anything is written
        made = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
        cfg_path = derived_config(args, out)
        cfg, scen = load_sitl_config(cfg_path)
    except ConfigError as e:
        if cfg_path is not None:  # the derived config of a flight that will not start: nothing is left
            cfg_path.unlink(missing_ok=True)
            if made:
                out.rmdir()
        if args.duration is not None and e.key == "duration_s":  # the value came from the option
            e = ConfigError("command line", "--duration", e.message)
        print(f"qdelay-sitl fly: {e}", file=sys.stderr)
        return 2
    for stale in ("plant.npz", "gateway.npz"):
        (out / stale).unlink(missing_ok=True)
    py = sys.executable
    stop = stop_event_on_signals()
    code = Launcher([
        ChildSpec("gateway", [py, "-m", "gateway.process", "--config", str(cfg_path)]),
        ChildSpec("plant", [py, "-m", "plant.process", "--config", str(cfg_path)], primary=True),
    ], out=sys.stderr).run(stop)
    if code != 0 or not (out / "plant.npz").exists():
        print("qdelay-sitl fly: the flight did not complete (see the logs above)", file=sys.stderr)
        return code or 1
    controller = cfg.controller or scen.controller.kind
    delay_on = scen.delay_on
    res = result_from_logs(scen, controller, delay_on, out / "plant.npz", out / "gateway.npz", cfg.mode)
    write_results_json([res], out / "results.json")
    if not args.no_plots:
        from qdelay_sitl.tools.plots import plot_all

        plot_all([res], out)
    m = res.meta
    told = scen.controller.with_kind(controller)
    print(f"{scen.name} {controller} ({Path(told.source).name}, told: {told.delay_info}) {cfg.mode} "
          f"split={cfg.split}: rmse_m = "
          f"[{', '.join(f'{v:.4f}' for v in res.rmse_m)}] diverged={res.diverged}; "
          f"{m['realtime_factor']:.1f}x real time; state->command age p50 "
          f"{1e3 * m['state_to_command_age_p50_s']:.3f} ms p99 {1e3 * m['state_to_command_age_p99_s']:.3f} ms")
    print(f"wrote {out / 'results.json'}")
    return 0
