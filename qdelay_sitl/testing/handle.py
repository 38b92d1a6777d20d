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

from pathlib import Path

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.testing.options import SitlOptions, Written, write_configs
from qdelay_sitl.testing.processes import Child, ProcessError, python_module, tail
from qdelay_sitl.testing.tracking import CommandedPath
from qdelay_sitl.testing.truth import Observer
from qdelay_sitl.testing.vehicle_api import SitlError, VehicleApi

__all__ = ["Sitl", "SitlError"]


class Sitl(VehicleApi):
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

    # ---- the hooks of VehicleApi (qdelay_sitl.testing.vehicle_api): this handle is its own one vehicle
    @property
    def vehicles(self) -> list[Sitl]:
        """The per-vehicle handles: ``[self]`` (a fleet's ``FleetSitl.vehicles`` has one per vehicle)."""
        return [self]

    @property
    def vehicle_id(self) -> str:
        return self.options.vehicle_id

    @property
    def security(self) -> str:
        return self.options.security

    @property
    def _plant_log(self) -> Path | None:
        return self.files.plant_log if self.files is not None else None

    def _plant_running(self) -> bool:
        return self.plant is not None and self.plant.alive()

    def _plant_exited(self) -> bool:
        return self.plant is not None and not self.plant.alive()

    def _write(self) -> Written:
        """Write and load the configs. MAVLink is on when the options say so or, with ``identity=None``,
        when the scenario's ``[sitl.gateway] mavlink`` says so; then the configs are written again with
        the link to this handle's own client socket."""
        files = write_configs(self.options, self.directory, {"mavlink": "off"} if self.options.identity == "off"
                              else {})
        ident = self.options.identity or files.cfg.mavlink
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

