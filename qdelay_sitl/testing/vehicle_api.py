"""The per-vehicle API of the pytest kit: what a test does with one vehicle of a running SITL (MAVLink pilot,
ground truth, link statistics, delay changes, flight log, tracking, bounded waits).

``VehicleApi`` is a mixin: ``Sitl`` (one plant + gateway pair, ``qdelay_sitl.testing.handle``) is one, and each
vehicle of a fleet (``FleetVehicle``, ``qdelay_sitl.testing.fleet``) is one, so ``sitl.truth()`` and
``fleet.vehicles[i].truth()`` are the same code. A class using it provides the attributes and hooks listed in
``VehicleApi``'s docstring.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from qdelay_sitl import wire
from qdelay_sitl.testing.tracking import TrackingReport, check_tracks, tracking_report
from qdelay_sitl.testing.truth import Truth
from qdelay_sitl.wire import keys


class SitlError(AssertionError):
    """The SITL did not do what a helper waited for (the message carries the processes' log tails)."""


class VehicleApi:
    """What a test does with one vehicle. The using class provides:

    * ``vehicle_id`` (the Zenoh key chunk), ``scenario`` (its resolved ``Scenario``), ``security``;
    * ``observer`` (``Observer`` of its keys, or None before start), ``commanded`` (``CommandedPath``),
      ``result`` (a ``RunResult`` after a built-in flight, else None), ``_mavlink`` / ``_pilot`` (the
      pymavlink connection and ``MavlinkPilot``, or None without MAVLink), ``_stopped``;
    * ``_plant_log`` (path of its flight log, or None), ``_plant_running()`` / ``_plant_exited()`` (the
      process simulating it), ``_check_running()`` (raise if a process died) and ``_fail(what)`` (a
      ``SitlError`` with the log tails).
    """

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


    # ------------------------------------------------------------------ ground truth and link
    def truth(self, timeout_s: float = 10.0) -> Truth:
        """The newest true plant state (ENU position / velocity, body->world quaternion, FLU rates) seen on
        Zenoh; waits (bounded) for the first one."""
        assert self.observer is not None, "not started"
        if not self.observer.wait(lambda o: o.count > 0, timeout_s):
            raise self._fail(f"no plant state on {keys.state(self.vehicle_id)} within {timeout_s} s")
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
        if self._stopped or self._plant_exited():
            if self._plant_log is not None and self._plant_log.exists():
                return wire.LinkStats(**self.flight_log()["meta"]["link"])
        assert self.observer is not None, "not started"
        if not self.observer.wait(lambda o: o.link()[0] is not None, timeout_s):
            raise self._fail(f"no link statistics on {keys.link(self.vehicle_id)} within {timeout_s} s")
        return self.observer.link()[0]

    def set_delay(self, delay: dict) -> None:
        """Change the injected delay profile of the running plant (``qdelay/<vehicle>/delay/set``)."""
        from qdelay_sitl.config.toml_writer import toml_value
        from qdelay_sitl.delay import profile_from_config

        if self.security != "open":
            raise SitlError(f"set_delay: with security={self.security!r} the ground-truth tap is a "
                            "read-only observer, and the router lets nobody put qdelay/<v>/delay/set")
        profile_from_config(delay, Path.cwd(), source="set_delay", key="delay")  # bad table: error here
        text = "\n".join(f"{k} = {toml_value(v)}" for k, v in delay.items()) + "\n"
        self.observer.session.put(keys.delay_set(self.vehicle_id), text.encode())

    def flight_log(self) -> dict:
        """The plant's flight log (written when the plant exits): arrays ``step``, ``t_s``, ``p_enu_m``,
        ``q_wxyz``, ``rotor_rad_s``, ``injected_delay_s``, ... and ``meta`` (dict)."""
        path = self._plant_log
        if path is None or not path.exists():
            if self._plant_running():
                raise SitlError("the plant writes its flight log when it exits: call run_to_end() or stop() first")
            raise self._fail(f"no flight log at {path}")
        with np.load(path) as z:
            out = {k: z[k] for k in z.files if k != "meta"}
            out["meta"] = json.loads(str(z["meta"]))
        out["t_s"] = out["step"] * self.scenario.control_dt_s
        return out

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
