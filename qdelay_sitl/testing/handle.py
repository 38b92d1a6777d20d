"""``Sitl``: one plant + gateway pair as real processes for a test, and what a test does with it.

::

    with Sitl(SitlOptions(scenario="table2/0.2", duration_s=10.0), tmp_path) as sitl:
        result = sitl.run_to_end()          # lockstep flight of the scenario's own trajectory
        sitl.assert_tracks(rmse_below=0.5)   # per-axis RMSE of the true path against the trajectory
        assert sitl.link_stats().lost == 0

Each process runs in its own process group; ``stop()`` (also on ``__exit__`` and in the pytest
fixture's finalizer, whatever the test did) sends SIGTERM to both groups - the processes flush their
flight logs on it - then SIGKILL after a grace period, and reaps them. Ground truth comes live from a
passive Zenoh peer (``truth()``, ``truth_history()``) and, after the flight, from the plant's log
(``flight_log()``).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from qdelay_sitl import keys, wire
from qdelay_sitl.config.paths import config_file
from qdelay_sitl.testing.options import SitlOptions, Written, write_configs
from qdelay_sitl.testing.processes import Child, ProcessError, python_module, tail
from qdelay_sitl.testing.tracking import CommandedPath, TrackingReport, check_tracks, tracking_report
from qdelay_sitl.testing.truth import Observer, Truth


class SitlError(AssertionError):
    """The SITL did not do what a helper waited for (the message carries the processes' log tails)."""


class Sitl:
    """Plant and gateway processes of one test (see the module docstring).

    Args:
        options: what to fly (``SitlOptions``).
        directory: where configs, process logs and flight logs go (the test's ``tmp_path``).
        start_timeout_s: bound on start-up (JIT warm-up of both processes included) [s].
    """

    def __init__(self, options: SitlOptions, directory: Path, start_timeout_s: float = 45.0) -> None:
        self.options = options.check()
        self.directory = Path(directory)
        self.start_timeout_s = start_timeout_s
        self.files: Written | None = None
        self.plant: Child | None = None
        self.gateway: Child | None = None
        self.router: Child | None = None  # security "usrpwd" / "tls": the secured router
        self.observer: Observer | None = None
        self.result = None  # RunResult after run_to_end()
        self.commanded = CommandedPath()
        self._mavlink = None
        self._pilot = None
        self._stopped = False
        self.identity = "off"  # the MAVLink identity in effect, known after start()

    # ------------------------------------------------------------------ lifecycle
    @property
    def scenario(self):
        """The resolved ``qdelay_sitl.config.scenarios.Scenario`` being flown."""
        return self.files.scenario

    @property
    def config(self):
        """The resolved ``qdelay_sitl.config.sitl.SitlConfig``."""
        return self.files.cfg

    @property
    def children(self) -> list[Child]:
        return [c for c in (self.router, self.gateway, self.plant) if c is not None]

    def _write(self) -> Written:
        """Write and load the configs. MAVLink is on when the options say so or, with ``identity=None``,
        when the scenario's ``[sitl.gateway] mavlink`` says so; then the configs are written again with
        the link to this handle's own client socket."""
        files = write_configs(self.options, self.directory, {"mavlink": "off"} if self.options.identity == "off"
                              else {})
        ident = self.options.identity or getattr(files.cfg.gateway, "mavlink", "off")
        self.identity = ident
        if ident == "off":
            return files
        opts = self.options.with_(identity=ident)
        return write_configs(opts, self.directory, self._mavlink_extra(ident))

    def _mavlink_extra(self, ident: str) -> dict:
        """``[gateway]`` keys of the MAVLink wiring: the identity, one udpout link to the test's own
        client socket (bound first, on a free loopback port) and the .tlog beside the flight logs."""
        import os

        os.environ.setdefault("MAVLINK20", "1")  # pymavlink picks the wire version from this at import
        from pymavlink import mavutil

        self._mavlink = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                                   dialect="ardupilotmega", autoreconnect=False)
        port = self._mavlink.port.getsockname()[1]
        return {"mavlink": ident, "mavlink_links": [f"udpout:127.0.0.1:{port}"],
                "mavlink_tlog": str(self.directory.resolve() / "mavlink.tlog")}

    def start(self) -> Sitl:
        """Write the configs, start the observer, gateway and plant, wait until both processes are up."""
        try:
            self.files = self._write()
            f = self.files
            for stale in (f.plant_log, f.gateway_log):
                stale.unlink(missing_ok=True)
            if f.router_args:
                self.router = Child("router", python_module("qdelay_sitl.cli", "router", *f.router_args),
                                    f.directory / "router.log")
                self.router.wait_for(r"router ready", self.start_timeout_s)
            tap_cfg = config_file("zenoh/" + ("client.json5" if f.router_args else "peer-plant.json5"))
            self.observer = Observer(tap_cfg, list(f.endpoints), self.options.vehicle_id,
                                     auth=f.observer_auth).open()
            cfg = ["--config", str(f.config_path)]
            self.gateway = Child("gateway", python_module("gateway.process", *cfg), f.directory / "gateway.log")
            self.plant = Child("plant", python_module("plant.process", *cfg), f.directory / "plant.log")
            self.gateway.wait_for(r"gateway up", self.start_timeout_s)
            self.plant.wait_for(r"plant up", self.start_timeout_s)
            self._after_start()
        except BaseException:
            self.stop()
            raise
        return self

    def _after_start(self) -> None:
        """With MAVLink: wait (bounded) for the vehicle's HEARTBEAT, then make the pilot."""
        if self._mavlink is None:
            return
        from qdelay_sitl.testing.pilot import MavlinkPilot

        hb = self._mavlink.wait_heartbeat(timeout=self.start_timeout_s)
        if hb is None:
            raise self._fail(f"no MAVLink HEARTBEAT from the gateway within {self.start_timeout_s} s")
        self._pilot = MavlinkPilot(self._mavlink, self.identity, self.observer.latest, self.commanded,
                                   self._check_running)

    # ------------------------------------------------------------------ MAVLink (identity px4 / ardupilot)
    @property
    def mavlink(self):
        """The connected ``pymavlink.mavutil`` connection (a HEARTBEAT has been seen); with MAVLink only."""
        if self._mavlink is None:
            raise SitlError("no MAVLink: start the SITL with identity='px4' or 'ardupilot'")
        return self._mavlink

    @property
    def pilot(self):
        """The ``MavlinkPilot`` flying over ``mavlink`` (arm/takeoff/setpoints/land helpers)."""
        if self._pilot is None:
            raise SitlError("no MAVLink: start the SITL with identity='px4' or 'ardupilot'")
        return self._pilot

    def arm(self, timeout_s: float = 10.0) -> None:
        """Arm (ArduPilot: switches to GUIDED first)."""
        self.pilot.arm(timeout_s)

    def takeoff(self, alt_m: float, timeout_s: float = 30.0) -> None:
        """Take off to ``alt_m`` [m] above home; returns once the true height is there."""
        self.pilot.takeoff(alt_m, timeout_s)

    def land(self) -> None:
        self.pilot.land()

    def wait_mode(self, name: str, timeout_s: float = 10.0) -> None:
        """Wait until the HEARTBEAT shows mode ``name`` (``"Hold"``, ``"Offboard"``, ``"GUIDED"``, ...)."""
        self.pilot.wait_mode(name, timeout_s)

    def wait_landed(self, timeout_s: float = 30.0, disarmed: bool = True) -> None:
        """Wait for landed_state ON_GROUND and (by default) the automatic disarm."""
        self.pilot.wait_landed(timeout_s, disarmed)

    def fly_setpoints(self, setpoints, hold_last_s: float = 5.0, rate_hz: float = 20.0) -> None:
        """Fly ``[(t, x, y, z, yaw), ...]`` ENU over MAVLink (PX4 Offboard / ArduPilot GUIDED)."""
        self.pilot.fly_setpoints(setpoints, hold_last_s, rate_hz)

    def fly_trajectory(self, fn, duration_s: float, rate_hz: float = 20.0) -> None:
        """Fly ``fn(t) -> (x, y, z, yaw)`` ENU for ``duration_s`` over MAVLink."""
        self.pilot.fly_trajectory(fn, duration_s, rate_hz)

    def stop(self, grace_s: float = 3.0) -> None:
        """Stop everything this handle started (idempotent; safe after a failed start)."""
        if self._pilot is not None:
            self._pilot = None
        if self._mavlink is not None:
            try:
                self._mavlink.close()
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
            self._mavlink = None
        try:
            for c in (self.plant, self.gateway, self.router):  # the plant first: it flushes its log while
                if c is not None:                                # the gateway lives; the router last
                    c.stop(grace_s)
        finally:
            if self.observer is not None:
                self.observer.close()
            self._stopped = True

    def __enter__(self) -> Sitl:
        return self.start() if self.files is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def pids(self) -> list[int]:
        return [c.pid for c in self.children]

    def logs(self, lines: int = 40) -> str:
        """Tails of the plant's and the gateway's output."""
        return "\n".join(f"--- {c.name} ({c.log_path}) ---\n{tail(c.text, lines)}" for c in self.children)

    def _fail(self, what: str) -> SitlError:
        return SitlError(f"{what}\n{self.logs()}")

    def _check_running(self) -> None:
        for c in self.children:
            if not c.alive():
                raise self._fail(f"{c.name} exited with code {c.returncode}")

    # ------------------------------------------------------------------ ground truth and link
    def truth(self, timeout_s: float = 10.0) -> Truth:
        """The newest true plant state (ENU position / velocity, body->world quaternion, FLU rates) seen on
        Zenoh; waits (bounded) for the first one."""
        assert self.observer is not None, "not started"
        if not self.observer.wait(lambda o: o.count > 0, timeout_s):
            raise self._fail(f"no plant state on {keys.state(self.options.vehicle_id)} within {timeout_s} s")
        return self.observer.latest()

    def truth_history(self) -> tuple[np.ndarray, np.ndarray]:
        """Every true state seen live: ``(t_s (K,), x (K, 13))`` (state layout of ``qdelay_sitl.model.state``)."""
        assert self.observer is not None, "not started"
        return self.observer.history()

    def sim_time(self) -> float:
        """Sim time [s] of the newest true state (NaN before any)."""
        t = self.observer.latest() if self.observer is not None else None
        return math.nan if t is None else t.t_s

    def link_stats(self, timeout_s: float = 10.0) -> wire.LinkStats:
        """The plant's newest command-path statistics (``qdelay/<vehicle>/link``). After the flight ended
        (or ``stop()``), the final ones from the plant's flight log."""
        if self._stopped or (self.plant is not None and not self.plant.alive()):
            if self.files is not None and self.files.plant_log.exists():
                return wire.LinkStats(**self.flight_log()["meta"]["link"])
        assert self.observer is not None, "not started"
        if not self.observer.wait(lambda o: o.link()[0] is not None, timeout_s):
            raise self._fail(f"no link statistics on {keys.link(self.options.vehicle_id)} within {timeout_s} s")
        return self.observer.link()[0]

    def set_delay(self, delay: dict) -> None:
        """Change the injected delay profile of the running plant (``qdelay/<vehicle>/delay/set``)."""
        from qdelay_sitl.config.toml_writer import toml_value
        from qdelay_sitl.delay import profile_from_config

        if self.options.security != "open":
            raise SitlError(f"set_delay: with security={self.options.security!r} the ground-truth tap is a "
                            "read-only observer, and the router lets nobody put qdelay/<v>/delay/set")
        profile_from_config(delay, Path.cwd(), source="set_delay", key="delay")  # bad table: error here
        text = "\n".join(f"{k} = {toml_value(v)}" for k, v in delay.items()) + "\n"
        self.observer.session.put(keys.delay_set(self.options.vehicle_id), text.encode())

    def flight_log(self) -> dict:
        """The plant's flight log (written when the plant exits): arrays ``step``, ``t_s``, ``p_enu_m``,
        ``q_wxyz``, ``rotor_rad_s``, ``injected_delay_s``, ... and ``meta`` (dict)."""
        path = self.files.plant_log
        if not path.exists():
            if self.plant is not None and self.plant.alive():
                raise SitlError("the plant writes its flight log when it exits: call run_to_end() or stop() first")
            raise self._fail(f"no flight log at {path}")
        with np.load(path) as z:
            out = {k: z[k] for k in z.files if k != "meta"}
            out["meta"] = json.loads(str(z["meta"]))
        out["t_s"] = out["step"] * self.scenario.control_dt_s
        return out

    # ------------------------------------------------------------------ built-in trajectory flights
    def run_to_end(self, timeout_s: float | None = None):
        """Wait for the plant to fly the scenario's own trajectory to its end (``duration_s``), stop the
        gateway, and return the flight's ``RunResult`` (``qdelay_sitl.tools.flight_result``: same log grid and
        metrics as ``qdelay-sitl fly``). For scenarios whose reference is the scenario trajectory (the
        paper rows); not with MAVLink, where the ground station gives the reference.

        Args:
            timeout_s: wall-clock bound; default 30 s + the sim duration (lockstep runs faster than
                real time, realtime at 1x).
        """
        from qdelay_sitl.tools.flight_result import result_from_logs

        if self.identity != "off":
            raise SitlError("run_to_end() flies the scenario trajectory; with MAVLink fly it with "
                            "fly_setpoints() / fly_trajectory()")
        s = self.scenario
        bound = timeout_s if timeout_s is not None else 30.0 + s.duration_s
        try:
            code = self.plant.wait_exit(bound)
        except ProcessError as e:
            raise self._fail(f"the flight did not end within {bound} s ({e.args[0].splitlines()[0]})") from None
        if code != 0:
            raise self._fail(f"the plant exited with code {code}")
        self.gateway.stop()
        ctrl = self.config.controller or s.controller.kind
        self.result = result_from_logs(s, ctrl, s.delay_on, self.files.plant_log, self.files.gateway_log,
                                       self.config.mode)
        self._stopped = True
        if self.observer is not None:
            self.observer.close()
        return self.result

    # ------------------------------------------------------------------ tracking
    def tracking(self, since_s: float | None = None, settle_s: float = 0.0) -> TrackingReport:
        """Tracking error of the true position against the commanded path.

        * After ``run_to_end()``: the flight log against the scenario trajectory (``since_s`` defaults
          to the scenario's metric window start, as the paper rows are scored).
        * After ``fly_setpoints()`` / ``fly_trajectory()``: the live ground truth against what was
          commanded, in sim time (``settle_s`` skips that long after each setpoint change).
        """
        if self.commanded:
            t, x = self.truth_history()
            return tracking_report(t, x[:, 0:3], self.commanded.sample(t, settle_s), since_s or 0.0,
                                   source=f"the commanded {self.commanded.source}")
        if self.result is not None:
            r = self.result
            start = self.scenario.metrics_t_start_s if since_s is None else since_s
            if r.diverged and r.meta.get("stopped_at_s") is not None:
                raise AssertionError(f"the flight diverged: the plant stopped it at t = {r.meta['stopped_at_s']:.2f} s "
                                     f"(divergence bound {self.scenario.divergence_bound_m} m)")
            return tracking_report(r.t_s, r.p_enu_m, r.p_ref_enu_m, start,
                                   source=f"the {self.scenario.trajectory!r} trajectory of {r.scenario}")
        raise SitlError("nothing to compare with: fly_setpoints()/fly_trajectory() or run_to_end() first")

    def assert_tracks(self, rmse_below, since_s: float | None = None, settle_s: float = 0.0) -> TrackingReport:
        """Assert the per-axis position RMSE is below ``rmse_below`` [m] (one number for every axis, or
        ``(x, y, z)``); the message gives every axis, the 3-D RMSE, the worst error and the window."""
        return check_tracks(self.tracking(since_s, settle_s), rmse_below)

    # ------------------------------------------------------------------ waiting
    def wait_until(self, predicate, timeout_s: float, what: str, poll_s: float = 0.02):
        """Poll ``predicate()`` until truthy (returned) or ``timeout_s``; fails if a process exits."""
        deadline = time.monotonic() + timeout_s
        while True:
            v = predicate()
            if v:
                return v
            self._check_running()
            if time.monotonic() >= deadline:
                raise self._fail(f"timed out after {timeout_s} s waiting for {what}")
            time.sleep(poll_s)

    def wait_sim_time(self, t_s: float, timeout_s: float = 30.0) -> Truth:
        """Wait until the plant's sim time reaches ``t_s`` [s]; returns that truth sample."""
        self.wait_until(lambda: self.sim_time() >= t_s, timeout_s, f"sim time {t_s} s")
        return self.observer.latest()
