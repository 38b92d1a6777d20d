"""``qdelay-plant --config FILE [--vehicles N]``: the simulated quadrotor(s) as a Zenoh process (issue 3;
issue 10: one process simulates a fleet of N vehicles on one session).

Per vehicle (``plant/node.py``): publishes ``qdelay/<vehicle>/state`` once per control step, receives rotor
commands (split "full") or outer commands (split "outer", attitude loop onboard) on ``.../motors`` /
``.../outer``, applies them through its delay line, declares ``.../alive/plant``, publishes ``.../link``
statistics, accepts a new delay profile on ``.../delay/set`` (TOML text of a profile table) while running.
Split "outer": takes the attitude-loop parameters the gateway sends on ``.../onboard/config`` (checked,
applied at the next control-step boundary; a bad sample is dropped, counted and logged once) and publishes
the onboard loop's status (config applied, k_hat_q, actual rotor speeds) on ``.../onboard/status`` at
``ONBOARD_STATUS_RATE_HZ`` (wall clock, `plant/publishing.py`).

This shell owns the session, the signals and the loop; a fleet (``--vehicles N`` or ``[[vehicle]]`` tables,
``qdelay_sitl.config.fleet``) is N such vehicles, ``uav1`` .. ``uavN``, each with its own keys, delay line,
watchdog and token, their log lines prefixed with the vehicle id. One vehicle is the same code path.

Modes:
* ``lockstep``: control step k is simulated only once the command for state k arrived (the state is
  re-sent every ``resend_s`` until it does); injected delay in sim time. Deterministic. One vehicle only:
  a fleet's steps would each wait on their own gateway, so N > 1 in lockstep is refused (ConfigError).
* ``realtime``: physics paced by the wall clock (one RK4 step per ``physics_dt_s`` of flight time and
  vehicle; one loop for all, woken once per control period: ``plant/realtime.py``); commands enter the
  delay line at their measured arrival time, the injected delay adds on top, the line is read at every
  physics step's time. Under SCHED_FIFO when the OS permits (``--rt-priority``, ``qdelay_sitl/rt_sched.py``).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from plant.lockstep_link import attach_local_link
from plant.node import PlantNode
from plant.realtime import run_realtime
from plant.settings import check_plant_files, with_plant_settings
from qdelay_sitl.affinity import colocate_lockstep
from qdelay_sitl.config.sitl import SitlConfig
from qdelay_sitl.outdir import check_writable
from qdelay_sitl.procutil import (
    add_process_arguments,
    load_process_fleet,
    run_process,
    settle_heap,
    vehicle_log,
)
from qdelay_sitl.rt_sched import request_realtime
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.zenoh_session import close_quietly, open_session

__all__ = ["PlantNode", "PlantProcess", "main"]


class PlantProcess:
    """The process shell: one Zenoh session, the signals' stop event and one loop for every vehicle."""

    def __init__(self, fleet: list, stop: threading.Event, log, rt_priority: int = 0) -> None:
        """``fleet``: ``(SitlConfig, Scenario)`` per vehicle (``load_fleet``); the session's settings are the
        first vehicle's (every vehicle of a fleet has the same [plant] table). ``rt_priority``: realtime
        mode runs under SCHED_FIFO at this priority when permitted (``qdelay_sitl.rt_sched``; 0: off)."""
        self.rt_priority = rt_priority
        self.cfg = fleet[0][0]
        if len(fleet) > 1 and self.cfg.mode != "realtime":
            raise ConfigError(self.cfg.source, "mode", f"a fleet ({len(fleet)} vehicles) flies in realtime only: "
                              "each lockstep step waits on its own gateway; use --mode realtime or one vehicle")
        self.stop, self.log = stop, log
        self.vehicles = [
            PlantNode(cfg, scen, stop, vehicle_log(log, cfg.vehicle_id, len(fleet)),
                      warm=i == 0)
            for i, (cfg, scen) in enumerate(fleet)
        ]
        settle_heap()  # start-up's objects out of the GC's reach: no long pause in the paced loop

    def run(self) -> int:
        cfg = self.cfg
        realtime = cfg.mode == "realtime"
        if realtime:  # before the session: its runtime threads inherit the policy
            request_realtime(self.rt_priority, self.log)
        s = open_session(cfg.plant.zenoh, listen=cfg.plant.listen, connect=cfg.plant.connect,
                         low_latency=not realtime, auth=cfg.plant.auth)
        try:
            if len(self.vehicles) == 1:
                colocate_lockstep(cfg.lockstep_cpu, cfg.vehicle_id, cfg.mode, self.log)  # with the gateway
            for v in self.vehicles:
                v.declare(s)
            if not all(v.wait_for_gateway() for v in self.vehicles):
                return 0
            if not realtime and cfg.lockstep_link == "local":
                attach_local_link(self.vehicles[0], s)
            else:
                self.log.info("lockstep link: zenoh" if not realtime else "realtime: samples over zenoh")
            wall0, cpu0 = time.monotonic(), time.process_time()
            if realtime:
                run_realtime(self.vehicles, self.stop, cfg.plant.resend_s)
            else:
                self.vehicles[0].run_lockstep()
            wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
            for v in self.vehicles:
                v.finish(wall, cpu)
        finally:
            for v in self.vehicles:
                v.release()
                if getattr(v, "local_link", None) is not None:
                    v.local_link.close()
            close_quietly(s)
        return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qdelay-plant", description="Simulated quadrotor(s) over Zenoh (issues 3, 10).")
    add_process_arguments(p)
    p.add_argument("--out", type=Path, help="write the flight log (plant.npz; a fleet: uav<i>/plant.npz) here")
    return p


def main(argv: list[str] | None = None,
         read_settings: Callable[[SitlConfig], SitlConfig] = with_plant_settings) -> int:
    """The plant process. ``read_settings`` reads the process tables of each vehicle's SITL config: by
    default this process's own (``[plant]``); the console script ``qdelay-plant``
    (``qdelay_sitl.console``) passes the reader of both tables, so a broken table of either process
    stops it at start (exit 2)."""
    args = build_parser().parse_args(argv)

    def build(stop: threading.Event, log) -> PlantProcess:
        fleet = load_process_fleet(args, "plant", read_settings)
        for cfg, _ in fleet:
            check_plant_files(cfg)
            check_writable(cfg.source, "plant.log", cfg.plant.log)  # before the flight, not at its end
        return PlantProcess(fleet, stop, log, rt_priority=args.rt_priority)

    return run_process("plant", args, build)


if __name__ == "__main__":
    sys.exit(main())
