"""``qdelay-gateway --config FILE``: the controller as a Zenoh process (issue 3).

Subscribes to ``qdelay/<vehicle>/state``, runs the controller (``gateway/core.py``) on every new state sample
and publishes rotor speeds on ``.../motors`` (split "full") or tau_p and psi_d on ``.../outer`` (split
"outer") through the node's ``CommandPublisher`` (``gateway/publishing.py``). Watches the plant's liveliness
token ``.../alive/plant``: when it goes, the gateway stops commanding and says so; when it comes back it
starts over with a fresh controller (resync) without a restart. The reference is the scenario's trajectory
(``ScenarioReference``), or, with ``[gateway] mavlink = "px4" | "ardupilot"`` (realtime only), a ground
station's through the MAVLink vehicle (``gateway/mavlink_adapter.py``: QGroundControl, MAVSDK, MAVProxy; .tlog
beside the plant's log).

Split "outer": the attitude loop runs onboard in the plant, so the gateway publishes its controller's
attitude parameters on ``.../onboard/config`` (``gateway/onboard_sync.py`` says when: (re)sync, retune,
motors off/on with an adaptive-state reset, re-send while the plant reports an older generation) and
reads the onboard loop's status (k_hat_q, actual rotor speeds) on ``.../onboard/status`` for MAVLink.

``--result`` (a scripted flight with ``--out DIR``, the compose delay profiles): the flight is over when the
plant's liveliness goes after it wrote DIR/plant.npz (it writes the log first); the gateway then stops,
writes gateway.npz and results.json (the shape ``qdelay-sitl run`` writes) in DIR, prints the row and exits
1 if the flight diverged or left no plant log (also when stopped by a signal before that).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from gateway.core import GatewayCore, ScenarioReference
from gateway.mavlink.backend import LiveTuning
from gateway.mavlink_adapter import MavlinkSide
from gateway.onboard_sync import OnboardSync
from gateway.publishing import CommandPublisher
from gateway.settings import check_gateway_files, check_gateway_outputs, with_gateway_settings
from qdelay_sitl import wire
from qdelay_sitl.affinity import colocate_lockstep
from qdelay_sitl.config.scenarios import controller_airframe
from qdelay_sitl.config.sitl import SitlConfig
from qdelay_sitl.control.api import Controller
from qdelay_sitl.local_link import LocalServer
from qdelay_sitl.outdir import write_or_rescue
from qdelay_sitl.procutil import (
    add_fleet_port_arguments,
    add_process_arguments,
    load_process_fleet,
    run_process,
    settle_heap,
    vehicle_log,
)
from qdelay_sitl.rt_sched import request_realtime
from qdelay_sitl.spill import save_npz
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_session import close_quietly, open_session, undeclare_quietly

NO_LOG_GRACE_S = 15.0  # --result: a plant gone this long without its flight log in --out ends the wait


class GatewayNode:
    """One vehicle of the gateway process: its controller core, MAVLink vehicle, Zenoh callbacks and token."""

    def __init__(self, cfg, scen, stop: threading.Event, log, reference=None) -> None:
        self.cfg, self.scen, self.stop, self.log = cfg, scen, stop, log
        ctrl_cfg = scen.controller if cfg.controller is None else scen.controller.with_kind(cfg.controller)
        vn = controller_airframe(scen)
        self.onboard = OnboardSync() if cfg.split == "outer" else None
        # the core's controllers are built on the live set (a resync keeps retunes); QD_* parameters tune it
        self.tuning = LiveTuning(ctrl_cfg, lambda c: Controller.from_config(c, vn, scen.control_dt_s))
        self.lock = threading.Lock()  # the only one: Zenoh callbacks and the MAVLink vehicle's thread
        if reference is None:  # with MAVLink, each step's reference comes from the vehicle's tick instead
            reference = ScenarioReference(scen)
        if scen.delay_measurement is not None and scen.delay_measurement.source == "round_trip":
            raise ConfigError(scen.source, "delay_measurement.source", "'round_trip' is computed in-process "
                              "only (run, reproduce, margin, sweep): the gateway does not ping over the link yet")
        self.core = GatewayCore(self.tuning.new_controller, reference, cfg.split, record=cfg.gateway.log
                                is not None, measurement=scen.delay_measurement, control_dt_s=scen.control_dt_s)
        self.mav = (MavlinkSide(cfg, self.core, self.tuning, vn, log, self.lock, self.onboard)
                    if cfg.gateway.mavlink != "off" else None)
        # load the numba kernels now (a first call can take seconds), before the token says "ready"
        warm = Controller.from_config(ctrl_cfg, vn, scen.control_dt_s)
        ref0 = self.core.reference.reference(0.0)
        x0 = np.zeros(13)
        x0[6] = 1.0
        # only what a state sample calls (control/step.py): every cached kernel costs a load at start-up (a
        # restarted gateway must be back before the plant's failsafe lets the vehicle fall out of its bound)
        warm.command(self.core.code, x0, ref0, warm.tell(self.core.code, -1.0))
        self.vh = wire.vehicle_hash(cfg.vehicle_id)
        self.plant_alive = False
        self.plant_seen = False
        self._plant_lost_mono = math.inf  # when its liveliness last went (monotonic [s])
        self.ignored_while_gone = 0
        self.decode = wire.DecodeCounter(log)
        self.commands = CommandPublisher(self.vh)  # the command out: encoded and sent (gateway/publishing.py)
        self.config_pub = None
        self.configs_sent = 0
        self._t_s = 0.0  # sim time of the newest state (stamps onboard config samples)
        self.released = False  # set (under the lock) before the session closes: callbacks publish nothing after
        self.result = False  # --result: write results.json after the plant's flight (see the docstring)
        self._started_wall = time.time()  # a plant log older than this is a previous run's

    def _decode(self, payload, key, kind: wire.Kind) -> wire.Message | None:
        """Decode ``payload`` as ``kind`` of this vehicle; a bad sample is counted (logged once) and gives None."""
        try:
            return wire.decode(payload, expect_kind=kind, expect_vehicle=self.vh)
        except wire.WireError as e:
            with self.lock:
                self.decode.failed(str(key), e)
            return None

    def _on_state(self, sample: zenoh.Sample) -> None:
        self.on_state_bytes(sample.payload, sample.key_expr, self.commands.put)

    def on_state_bytes(self, payload, key, send: Callable[[bytes], None]) -> None:
        """A state sample (wire bytes) from ``key`` (Zenoh, or the local lockstep link): decoded here, its command
        published by ``self.commands`` to ``send``."""
        msg = self._decode(payload, key, wire.Kind.STATE)
        if msg is None:
            return
        with self.lock:
            if self.released:  # the session is closing: nothing goes out any more
                return
            if not self.plant_alive:
                self.ignored_while_gone += 1
                return
            if self.mav is not None:
                cmd = self.mav.command(msg)
            else:
                cmd = self.core.on_state(msg.seq, msg.t_s, msg.values, delay_echo_s=msg.delay_echo_s)
            if cmd is None:
                return
            self.commands.publish(cmd, send)
            self._t_s = msg.t_s
            if self.onboard is not None:
                self._sync_onboard(time.monotonic())

    def _sync_onboard(self, now_mono: float) -> None:
        """Publish the onboard attitude config if ``OnboardSync`` says so (lock held)."""
        out = self.onboard.poll(self.core.controller.row, now_mono)
        if out is None or self.released:
            return
        try:
            buf = wire.encode_onboard_config(self.vh, out.seq, self._t_s, out.config)
        except ValueError as e:  # cannot happen with a checked config; never send a bad one
            self.log.error("onboard config #%d not sent: %s", out.seq, e)
            return
        self.config_pub.put(buf)
        self.configs_sent += 1
        self.log.info("onboard attitude config #%d sent%s (%s)", out.seq,
                      " with adaptive-state reset" if out.config.reset else "", out.reason)

    def _on_onboard_status(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        msg = self._decode(sample.payload, sample.key_expr, wire.Kind.ONBOARD_STATUS)
        if msg is None:
            return
        with self.lock:
            self.onboard.on_status(msg.status, now)

    def _on_link(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample.payload, sample.key_expr, wire.Kind.LINK)
        if msg is None:
            return
        with self.lock:
            self.mav.on_link(msg)

    def _on_plant_alive(self, sample: zenoh.Sample) -> None:
        mono = time.monotonic()
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if self.plant_alive:
                    return
                if self.plant_seen:
                    self.core.reset()
                    self.log.warning("plant back (mono %.6f): resync with a fresh controller", mono)
                else:
                    self.log.info("plant alive (mono %.6f)", mono)
                if self.onboard is not None:  # before the first command of this sync
                    self.onboard.request("resync" if self.plant_seen else "sync", reset=self.plant_seen)
                    self._sync_onboard(mono)
                self.plant_alive = True
                if self.mav is not None:
                    self.mav.set_plant_alive(True)
                self.plant_seen = True
            else:
                self.plant_alive = False
                self._plant_lost_mono = mono
                if self.mav is not None:
                    self.mav.set_plant_alive(False)
                self.log.warning("plant liveliness lost (mono %.6f): stopped commanding", mono)

    def declare(self, s: zenoh.Session) -> None:
        """Declare this vehicle's publishers, subscribers and token on session ``s``, start its MAVLink
        vehicle and log its ready line (``gateway up: vehicle <id>``)."""
        cfg = self.cfg
        vid = cfg.vehicle_id
        self.commands.declare(s, vid, cfg.split)
        if self.onboard is not None:
            self.config_pub = s.declare_publisher(keys.onboard_config(vid),
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
            s.declare_subscriber(keys.onboard_status(vid), zenoh.handlers.Callback(self._on_onboard_status))
        s.liveliness().declare_subscriber(keys.alive(vid, "plant"),
                                          zenoh.handlers.Callback(self._on_plant_alive), history=True)
        s.declare_subscriber(keys.state(vid), zenoh.handlers.Callback(self._on_state, indirect=False))
        if cfg.mode == "lockstep" and cfg.lockstep_link == "local":  # qdelay_sitl/local_link.py
            self.local = LocalServer(s, keys.lockstep_local(vid), lambda b, send: self.on_state_bytes(
                b, "local lockstep link", send), self.log)
        if self.mav is not None:
            s.declare_subscriber(keys.link(vid), zenoh.handlers.Callback(self._on_link))
            self.mav.start()
            self.log.info("%s", self.mav.describe)
        self.token = s.liveliness().declare_token(keys.alive(vid, "gateway"))
        told = self.scen.controller
        self.log.info("gateway up: vehicle %s, scenario %s, controller %s, split %s, gains %s (told: %s)",
                      vid, self.scen.name, cfg.controller or told.kind, cfg.split, Path(told.source).name,
                      told.with_kind(cfg.controller or told.kind).delay_info)

    def release(self) -> None:
        """Before the session closes: no callback publishes any more (one racing the close raised "session
        closed" in a Zenoh thread, and the exception's frames, Zenoh samples among them, were left to the
        interpreter's final garbage collection, which then hung the exit); the token is withdrawn."""
        with self.lock:
            self.released = True
        token, self.token = getattr(self, "token", None), None
        undeclare_quietly(token)
        if getattr(self, "local", None) is not None:
            self.local.close()

    def close_mavlink(self) -> None:
        if self.mav is not None:
            self.mav.close()  # flushes the .tlog

    def finish(self, flight_over: bool) -> int:
        """After the session closed: the summary line, gateway.npz and (--result) results.json; the exit code."""
        self.log.info("gateway stopped: %d commands sent, %d states ignored while the plant was gone, "
                      "%d malformed samples dropped, %d onboard configs sent", self.commands.sent,
                      self.ignored_while_gone, self.decode.count, self.configs_sent)
        self._write_log()
        if self.result and not flight_over:
            # stopped by a signal before the plant's flight ended: a clean shutdown, not a failed flight
            self.log.warning("stopped before the plant's flight ended: no result written")
            return 0
        return self._write_result() if self.result else 0

    def _plant_log(self) -> Path | None:
        return None if self.cfg.gateway.log is None else self.cfg.gateway.log.parent / "plant.npz"

    def _flight_over(self) -> bool:
        """The plant's liveliness went after it had written a log newer than this gateway's start (the plant
        writes it before its token goes), or went ``NO_LOG_GRACE_S`` ago and no such log came: its final
        write failed (the plant's log says where it kept the flight) or it died; no result then."""
        with self.lock:
            if self.plant_alive or not self.plant_seen:
                return False
            gone_s = time.monotonic() - self._plant_lost_mono
        path = self._plant_log()
        if path is not None and path.exists() and path.stat().st_mtime >= self._started_wall:
            return True
        if gone_s > NO_LOG_GRACE_S:
            self.log.error("the plant left %.0f s ago and no flight log came to %s: flight over, no result "
                           "(the plant's own log says where its flight went)", gone_s, path)
            return True
        return False

    def _write_result(self) -> int:
        """results.json beside the logs (as ``qdelay-sitl fly``); 1 if the flight diverged or left no log."""
        from qdelay_sitl.tools.flight_result import result_from_logs
        from qdelay_sitl.tools.report import write_results_json

        plant_log = self._plant_log()
        if plant_log is None or not plant_log.exists() or plant_log.stat().st_mtime < self._started_wall:
            self.log.error("no result: the plant wrote no flight log (%s) during this run", plant_log)
            return 1
        cfg, scen = self.cfg, self.scen
        controller = cfg.controller or scen.controller.kind
        res = result_from_logs(scen, controller, scen.delay_on, plant_log, cfg.gateway.log, cfg.mode)
        path = write_or_rescue(plant_log.parent / "results.json", lambda p: write_results_json([res], p),
                               self.log, "results")
        verdict = "diverged" if res.diverged else "bounded"
        print(f"{scen.name} {controller} {cfg.mode} split={cfg.split}: {verdict}; rmse_m = "
              f"[{', '.join(f'{v:.4f}' for v in res.rmse_m)}]; {res.meta['realtime_factor']:.2f}x real time; "
              f"failsafe events {res.meta['failsafe_events']}; wrote {path}", flush=True)
        if res.diverged:
            self.log.error("flight %s diverged (left the %.1f m bound)", scen.name, scen.divergence_bound_m)
            return 1
        return 0

    def _write_log(self) -> None:
        path = self.cfg.gateway.log
        if path is None:
            return
        meta = {"sent": self.commands.sent, "decode_errors": self.decode.count, "split": self.cfg.split}

        def write(p: Path) -> None:
            p.parent.mkdir(parents=True, exist_ok=True)
            save_npz(p, **self.core.log.columns(), meta=json.dumps(meta))  # streamed: bounded memory

        self.log.info("gateway log written to %s", write_or_rescue(path, write, self.log, "gateway log"))


class GatewayProcess:
    """The process shell: one Zenoh session for every vehicle's ``GatewayNode`` (a fleet: issue 10)."""

    def __init__(self, fleet: list, stop: threading.Event, log, result: bool = False, rt_priority: int = 0) -> None:
        """``fleet``: ``(SitlConfig, Scenario)`` per vehicle (``load_fleet``); the session's settings are the
        first vehicle's (every vehicle of a fleet has the same [gateway] table). ``rt_priority``: realtime
        mode runs under SCHED_FIFO at this priority when permitted (``qdelay_sitl.rt_sched``; 0: off)."""
        self.rt_priority = rt_priority
        self.cfg = fleet[0][0]
        self.stop, self.log = stop, log
        self.nodes = [GatewayNode(cfg, scen, stop, vehicle_log(log, cfg.vehicle_id, len(fleet)))
                      for cfg, scen in fleet]
        for n in self.nodes:
            n.result = result
        settle_heap()  # start-up's objects out of the GC's reach: no long pause in the paced loop

    def run(self) -> int:
        cfg = self.cfg
        if cfg.mode == "realtime":  # before the session and the MAVLink threads: they inherit the policy
            request_realtime(self.rt_priority, self.log)
        s = open_session(cfg.gateway.zenoh, listen=cfg.gateway.listen, connect=cfg.gateway.connect,
                         low_latency=cfg.mode == "lockstep", auth=cfg.gateway.auth)
        if len(self.nodes) == 1:
            colocate_lockstep(cfg.lockstep_cpu, cfg.vehicle_id, cfg.mode, self.log)  # with the plant, on one CPU
        over = [False] * len(self.nodes)  # --result: each plant's flight ended (else a signal stopped us first)
        try:
            for n in self.nodes:
                n.declare(s)
            while not self.stop.wait(0.1):
                for i, n in enumerate(self.nodes):
                    if n.result and not over[i] and n._flight_over():
                        n.log.info("plant done (its flight log is in): flight over")
                        over[i] = True
                if self.nodes[0].result and all(over):
                    break
        finally:
            for n in self.nodes:
                n.release()
            close_quietly(s)
            for n in self.nodes:
                n.close_mavlink()
        return max(n.finish(o) for n, o in zip(self.nodes, over, strict=True))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qdelay-gateway", description="Controller over Zenoh (issue 3).")
    add_process_arguments(p)
    p.add_argument("--mavlink", choices=("px4", "ardupilot", "off"), help="override [gateway] mavlink")
    p.add_argument("--mavlink-link", action="append", metavar="URL",
                   help="override the MAVLink links (e.g. udpout:127.0.0.1:14550; repeat for several)")
    p.add_argument("--out", type=Path, help="write gateway.npz and mavlink.tlog in this directory (a fleet: in "
                   "uav<i>/ there)")
    add_fleet_port_arguments(p)
    p.add_argument("--result", action="store_true",
                   help="scripted flight: after the plant's log appears in --out, write results.json there, "
                        "print the row and exit (1 if it diverged)")
    return p


def main(argv: list[str] | None = None,
         read_settings: Callable[[SitlConfig], SitlConfig] = with_gateway_settings) -> int:
    """The gateway process. ``read_settings`` reads the process tables of each vehicle's SITL config: by
    default this process's own (``[gateway]``); the console script ``qdelay-gateway``
    (``qdelay_sitl.console``) passes the reader of both tables, so a broken table of either process
    stops it at start (exit 2)."""
    args = build_parser().parse_args(argv)

    def build(stop: threading.Event, log) -> GatewayProcess:
        fleet = load_process_fleet(args, "gateway", read_settings, gcs_port=args.gcs_port,
                                   api_port_base=args.api_port_base)
        for cfg, _ in fleet:
            check_gateway_files(cfg)
            check_gateway_outputs(cfg)
            if args.result and (cfg.gateway.log is None or cfg.gateway.mavlink != "off"):
                raise ConfigError(cfg.source, "gateway", "--result needs --out DIR and a scripted flight "
                                                         "(mavlink = \"off\")")
        return GatewayProcess(fleet, stop, log, result=args.result, rt_priority=args.rt_priority)

    return run_process("gateway", args, build)


if __name__ == "__main__":
    sys.exit(main())
