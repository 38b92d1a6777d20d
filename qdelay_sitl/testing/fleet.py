"""``FleetSitl``: a fleet of N vehicles (issue 10) as real processes for a test, started the way a user starts
one: ``qdelay-sitl up --vehicles N`` (a Python Zenoh router, ONE plant process simulating the N vehicles, ONE
gateway process serving them, both clients of the router), on free loopback ports.

::

    fleet = sitl_factory(vehicles=4, identity="px4")
    for v in fleet.vehicles:                   # FleetVehicle: the per-vehicle API of Sitl
        v.takeoff(2.0)
    fleet.vehicles[1].fly_setpoints([(0.0, 1.0, 0.0, 2.0, 0.0)])
    print(fleet.vehicles[2].truth().p_enu_m)

Vehicle i is ``uav{i+1}`` (MAVLink system id i + 1). Its MAVLink links go to the fleet's GCS port
(``gcs_port``: nothing of the kit listens there, a test's own ground station can) and to its API port
``api_port_base + i``, where the kit holds a pymavlink client (``vehicles[i].mavlink`` / ``.pilot``);
``vehicles[i].close_mavlink()`` frees that port for another client (MAVSDK). Ground truth comes live from one
passive observer per vehicle on the router and, after the flight, from ``<dir>/uav{i+1}/plant.npz``.

``stop()`` sends SIGTERM to ``up`` (it stops router, plant and gateway, well under 1 s on a quiet machine;
the plant flushes the flight logs), SIGKILL after a grace period, then kills whatever process still names
this fleet's directory on its command line, so nothing is left behind even if ``up`` itself was killed.
"""

from __future__ import annotations

import os
import random
import signal
from pathlib import Path

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.launcher import free_ports
from qdelay_sitl.testing.options import SitlOptions, Written, write_configs
from qdelay_sitl.testing.processes import Child, ProcessError, python_module, tail
from qdelay_sitl.testing.tracking import CommandedPath
from qdelay_sitl.testing.truth import Observer
from qdelay_sitl.testing.vehicle_api import SitlError, VehicleApi

MAX_PORT = 65535 - 10  # load_fleet's bound on api_port_base (room for 10 vehicles)


def _mavlink_client(port: int):
    """A pymavlink client bound to ``127.0.0.1:port`` (``OSError`` if the port is taken)."""
    os.environ.setdefault("MAVLINK20", "1")  # pymavlink picks the wire version from this at import
    from pymavlink import mavutil

    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                      dialect="ardupilotmega", autoreconnect=False)


def bind_port_block(n: int, bind=_mavlink_client, tries: int = 64,
                    rng: random.Random | None = None) -> tuple[int, list]:
    """Bind ``n`` consecutive loopback UDP ports with ``bind(port)`` (each vehicle's API client); returns
    ``(first port, bound objects)``. A port that is taken (``OSError``) closes the block and tries another.

    Raises:
        OSError: no free block within ``tries`` attempts.
    """
    rng = rng or random.Random()
    for _ in range(tries):
        base = rng.randrange(20000, MAX_PORT - n)
        got = []
        try:
            for i in range(n):
                got.append(bind(base + i))
            return base, got
        except OSError:
            for g in got:
                g.close()
    raise OSError(f"no {n} consecutive free UDP ports on 127.0.0.1 in {tries} tries")


def processes_naming(text: str) -> list[int]:
    """PIDs (not this one) whose command line contains ``text`` (Linux ``/proc``; empty elsewhere)."""
    out, me = [], os.getpid()
    proc = Path("/proc")
    if not proc.is_dir():
        return out
    for d in proc.iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            out.append(int(d.name))
    return out


class FleetVehicle(VehicleApi):
    """Vehicle ``index`` of a ``FleetSitl``: the per-vehicle API of ``Sitl`` (``qdelay_sitl.testing.vehicle_api``)."""

    def __init__(self, fleet: FleetSitl, index: int, cfg, scenario, mavlink=None) -> None:
        self.fleet, self.index = fleet, index
        self.config, self.scenario = cfg, scenario
        self.vehicle_id: str = cfg.vehicle_id
        self.sysid = index + 1
        self.security = "open"
        self.observer: Observer | None = None
        self.commanded = CommandedPath()
        self.result = None
        self._mavlink = mavlink
        self._pilot = None
        self.mavlink_port = fleet.api_port_base + index

    @property
    def identity(self) -> str:
        return self.fleet.identity

    @property
    def _stopped(self) -> bool:
        return self.fleet._stopped

    @property
    def _plant_log(self) -> Path | None:
        return self.config.plant.log

    @property
    def gateway_log(self) -> Path | None:
        return self.config.gateway.log

    def tlogs(self) -> list[Path]:
        """This vehicle's MAVLink .tlog files (one per session: ``<stem>-<UTC stamp>.tlog`` beside its logs)."""
        t = self.config.gateway.mavlink_tlog
        if t is None or not t.parent.is_dir():
            return []
        return sorted(t.parent.glob(f"{t.stem}*{t.suffix}"))

    def _plant_running(self) -> bool:
        return self.fleet.up is not None and self.fleet.up.alive()

    def _plant_exited(self) -> bool:
        return self.fleet.up is not None and not self.fleet.up.alive()

    def _check_running(self) -> None:
        self.fleet._check_running()

    def _fail(self, what: str) -> SitlError:
        return self.fleet._fail(f"{self.vehicle_id}: {what}")

    def _connect_pilot(self, timeout_s: float) -> None:
        from qdelay_sitl.testing.pilot import MavlinkPilot

        hb = self._mavlink.wait_heartbeat(timeout=timeout_s)
        if hb is None:
            raise self._fail(f"no MAVLink HEARTBEAT on API port {self.mavlink_port} within {timeout_s} s")
        if hb.get_srcSystem() != self.sysid:
            raise self._fail(f"HEARTBEAT on API port {self.mavlink_port} from system {hb.get_srcSystem()}, "
                             f"expected {self.sysid}")
        self._pilot = MavlinkPilot(self._mavlink, self.identity, self.observer.latest, self.commanded,
                                   self._check_running)

    def close_mavlink(self) -> int:
        """Close the kit's client on this vehicle's API port (its pilot goes with it), so another client
        (MAVSDK, MAVProxy) can bind the port; returns the port."""
        self._pilot = None
        if self._mavlink is not None:
            try:
                self._mavlink.close()
            except Exception:  # noqa: BLE001 - closing must not fail a test
                pass
            self._mavlink = None
        return self.mavlink_port


class FleetSitl:
    """``qdelay-sitl up --vehicles N`` of one test (module docstring).

    Args:
        options: what every vehicle flies (``SitlOptions``; ``vehicles`` > 1, ``per_vehicle`` tables).
        directory: configs, ``up.log`` and each vehicle's ``uav{i+1}/`` logs go here.
        start_timeout_s: bound on start-up (router, JIT warm-up of both processes, first heartbeats) [s].
    """

    def __init__(self, options: SitlOptions, directory: Path, start_timeout_s: float = 90.0) -> None:
        self.options = options.check()
        if self.options.vehicles < 2:
            raise ValueError("FleetSitl flies 2 or more vehicles; one is a Sitl")
        self.directory = Path(directory)
        self.start_timeout_s = start_timeout_s
        self.files: Written | None = None
        self.up: Child | None = None
        self.vehicles: list[FleetVehicle] = []
        self.identity = "off"
        self.gcs_port = 0
        self.api_port_base = 0
        self.router_endpoint = ""
        self._clients: list = []
        self._stopped = False

    @property
    def children(self) -> list[Child]:
        return [self.up] if self.up is not None else []

    def _write(self) -> Written:
        """Write the configs (``write_configs``); with MAVLink, bind the vehicles' API clients first."""
        files = write_configs(self.options, self.directory, {"mavlink": "off"} if self.options.identity == "off"
                              else {})
        self.identity = self.options.identity or files.cfg.mavlink
        n = self.options.vehicles
        if self.identity == "off":
            self.api_port_base = bind_port_block(n, _udp_probe)[0]
            return files
        self.api_port_base, self._clients = bind_port_block(n)
        extra = {"mavlink": self.identity, "mavlink_tlog": str(self.directory.resolve() / "mavlink.tlog")}
        return write_configs(self.options.with_(identity=self.identity), self.directory, extra)

    def start(self) -> FleetSitl:
        """Write the configs, start ``up``, wait for the router, every vehicle's plant and gateway ready
        lines and (with MAVLink) each vehicle's HEARTBEAT on its API port."""
        from qdelay_sitl.console.settings import load_fleet

        try:
            self.files = f = self._write()
            n = self.options.vehicles
            (self.gcs_port,) = _free_udp_ports(1, avoid=range(self.api_port_base, self.api_port_base + n))
            (rport,) = free_ports(1)
            self.router_endpoint = f"tcp/127.0.0.1:{rport}"
            fleet = load_fleet(f.config_path, n, gcs_port=self.gcs_port, api_port_base=self.api_port_base)
            clients = self._clients or [None] * n
            self.vehicles = [FleetVehicle(self, i, cfg, scen, clients[i]) for i, (cfg, scen) in enumerate(fleet)]
            for v in self.vehicles:
                for p in (v._plant_log, v.gateway_log):
                    if p is not None:
                        p.unlink(missing_ok=True)
            argv = python_module("qdelay_sitl.cli", "up", "--config", str(f.config_path), "--vehicles", str(n),
                                 "--gcs-port", str(self.gcs_port), "--api-port-base", str(self.api_port_base),
                                 "--router-endpoint", self.router_endpoint)
            self.up = Child("up", argv, f.directory / "up.log")
            self.up.wait_for(r"router ready", self.start_timeout_s)
            tap = config_file("zenoh/client.json5")
            for v in self.vehicles:
                v.observer = Observer(tap, [self.router_endpoint], v.vehicle_id).open()
            for v in self.vehicles:
                self.up.wait_for(rf"gateway up: vehicle {v.vehicle_id}\b", self.start_timeout_s)
                self.up.wait_for(rf"plant up: vehicle {v.vehicle_id}\b", self.start_timeout_s)
            for v in self.vehicles:
                if v._mavlink is not None:
                    v._connect_pilot(self.start_timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self, grace_s: float = 8.0) -> None:
        """Stop everything this handle started (idempotent; safe after a failed start)."""
        for v in self.vehicles:
            v.close_mavlink()
        for c in self._clients:
            try:
                c.close()
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
        try:
            if self.up is not None:
                self.up.stop(grace_s)
        finally:
            for pid in self._ours():  # anything `up` left (it was killed, or a child hung)
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            for v in self.vehicles:
                if v.observer is not None:
                    v.observer.close()
            self._stopped = True

    def __enter__(self) -> FleetSitl:
        return self.start() if self.files is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _ours(self) -> set[int]:
        """Live processes of this fleet: plant and gateway name its config, the router its endpoint."""
        found: set[int] = set()
        if self.files is not None:
            found |= set(processes_naming(str(self.files.config_path)))
        if self.router_endpoint:
            found |= set(processes_naming(f"--listen {self.router_endpoint}"))
        return found

    def pids(self) -> list[int]:
        """``up`` and, while it runs, every process it started (router, plant, gateway)."""
        return sorted(self._ours() | {c.pid for c in self.children if c.alive()})

    def logs(self, lines: int = 60) -> str:
        return "\n".join(f"--- {c.name} ({c.log_path}) ---\n{tail(c.text, lines)}" for c in self.children)

    def _fail(self, what: str) -> SitlError:
        return SitlError(f"{what}\n{self.logs()}")

    def _check_running(self) -> None:
        if self.up is not None and not self.up.alive():
            raise self._fail(f"qdelay-sitl up exited with code {self.up.returncode}")

    def run_to_end(self, timeout_s: float | None = None) -> list:
        """Wait for the fleet's flight to end (every vehicle's ``duration_s``; ``up`` exits when the plant
        does) and return one ``RunResult`` per vehicle (also each vehicle's ``result``). Without MAVLink."""
        from qdelay_sitl.tools.flight_result import result_from_logs

        if self.identity != "off":
            raise SitlError("run_to_end() flies the scenario trajectory; with MAVLink fly the vehicles over it")
        bound = timeout_s if timeout_s is not None else 40.0 + max(v.scenario.duration_s for v in self.vehicles)
        try:
            code = self.up.wait_exit(bound)
        except ProcessError as e:
            raise self._fail(f"the flight did not end within {bound} s ({e.args[0].splitlines()[0]})") from None
        if code != 0:
            raise self._fail(f"qdelay-sitl up exited with code {code}")
        self.stop()
        for v in self.vehicles:
            s = v.scenario
            ctrl = v.config.controller or s.controller.kind
            v.result = result_from_logs(s, ctrl, s.delay_on, v._plant_log, v.gateway_log, v.config.mode)
        return [v.result for v in self.vehicles]


class _UdpProbe:
    """A bound UDP socket standing for a port of the block (no MAVLink client: identity off)."""

    def __init__(self, port: int) -> None:
        import socket

        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.s.bind(("127.0.0.1", port))
        except OSError:
            self.s.close()
            raise

    def close(self) -> None:
        self.s.close()


def _udp_probe(port: int) -> _UdpProbe:
    p = _UdpProbe(port)
    p.close()  # only checked free: nobody listens on a scripted fleet's API ports
    return p


def _free_udp_ports(n: int, avoid=()) -> list[int]:
    """``n`` UDP ports free on 127.0.0.1 now, none in ``avoid``."""
    import socket

    out: list[int] = []
    while len(out) < n:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p not in avoid and p not in out:
            out.append(p)
    return out
