"""The underwater kind (vehicle file kind = "underwater", the default): AutopilotCore with the navigation fix,
the underwater failsafes (autopilot.failsafe.monitor: lost sources, ESCs, leak, fence, depth) and WATER_RHO.

No payload actions: a mission's release item is refused with a STATUSTEXT.
"""

from __future__ import annotations

import math
import time

import numpy as np

from autopilot.core import AutopilotCore
from autopilot.failsafe.monitor import Decision, FailsafeMonitor, Observation
from autopilot.kinds.profile import MAV_SEVERITY_WARNING, KindParts, LoopFacts, announce
from autopilot.types import ParamSpec

MAV_TYPE_SUBMARINE = 12  # MAVLink common.xml


def health_check(estimator, name: str, what: str):
    """A pre-arm check: None while the estimator's `name` source is healthy, else "no <what>"."""
    return lambda: None if estimator.health.get(name, False) else f"no {what}"


class UnderwaterProfile:
    """KindProfile of an underwater vehicle (autopilot.kinds.profile)."""

    kind = "underwater"
    core_class = AutopilotCore
    mav_type = MAV_TYPE_SUBMARINE
    position_source = "navfix"

    def __init__(self, parts: KindParts) -> None:
        self.parts = parts
        self.core = parts.core
        self.commander = parts.commander
        self.monitor = FailsafeMonitor(b_matrix=parts.vehicle.b_matrix)
        self.decision = Decision(thrusters=np.ones(self.monitor.n, dtype=bool))
        self._home_ned: tuple | None = None  # ((home lat, lon, alt, origin), its NED) for _home_distance
        self._applied: tuple = (None, None)  # the (mask, axes) objects last handed to the core

    def kind_params(self) -> list:
        est = self.core.estimator
        spec = ParamSpec("WATER_RHO", est.rho, 900.0, 1100.0, "kg/m^3", "water density for depth")
        return [(spec, lambda: self.core.estimator.rho, self._set_rho)]

    def _set_rho(self, v: float) -> None:
        self.core.estimator.rho = float(v)

    def commands(self) -> dict:
        """None of its own: the generic handler's commands."""
        return {}

    def pre_arm_checks(self, leak) -> list:
        est = self.core.estimator
        return [
            ("imu", health_check(est, "imu", "IMU data")),
            ("pressure", health_check(est, "pressure", "pressure sensor data")),
            ("navfix", health_check(est, "navfix", "navigation fix")),
            ("leak", lambda: "leak detected" if leak() else None),
        ]

    def gps_kwargs(self, sample) -> dict:
        return {}

    def _home_distance(self, north: float, east: float) -> float | None:
        """Horizontal distance (m) of the estimate at north, east (NED m, Python floats) from home; None
        without a home or a finite position."""
        h = self.commander.home
        if h is None or not (math.isfinite(north) and math.isfinite(east)):
            return None
        origin = self.core.config.origin
        key = (h.lat_deg, h.lon_deg, h.alt_m, origin)
        if self._home_ned is None or self._home_ned[0] != key:  # home or origin moved: convert once
            self._home_ned = (key, origin.to_ned(h.lat_deg, h.lon_deg, h.alt_m))
        n, e, _ = self._home_ned[1]
        return float(math.hypot(north - n, east - e))

    def failsafe_step(self, t: float, facts: LoopFacts) -> None:
        eta, _ = self.core.estimator.estimate()
        north, east, depth = eta[:3].tolist()  # Python floats: the same numbers, read once
        c = self.commander
        esc = self.parts.esc
        obs = Observation(
            t=t,
            wall=time.monotonic(),
            armed=c.armed,
            mode=c.mode,
            gcs_last=facts.gcs_last,
            imu_last=facts.sensor_last.get("imu"),
            pressure_last=facts.sensor_last.get("pressure"),
            nav_last=facts.sensor_last.get("nav"),
            escs=None if esc is None else esc.bank(t, self.parts.vehicle.thrusters, facts.last_commands),
            leak=facts.leak,
            depth_m=depth,
            home_distance_m=self._home_distance(north, east),
            overruns=facts.overruns,
            can=None if esc is None else esc.can_observation(),
        )
        d = self.decision = self.monitor.update(obs)
        statustext = self.parts.statustext
        if d.texts:
            announce(statustext, t, d.texts)
        c.degraded = bool(d.active)
        c.position_lost = d.position_lost
        if d.mode is not None and c.failsafe_set_mode(d.mode, d.reason):
            statustext(MAV_SEVERITY_WARNING, f"Failsafe mode {d.mode.value}: {d.reason}")
        if d.thrusters is not self._applied[0]:  # the monitor hands the same mask object until it changes
            self.core.set_thrusters_enabled(d.thrusters)
        if d.axes is not self._applied[1]:  # one of the monitor's AXES_* tuples
            self.core.set_axes(d.axes)
        self._applied = (d.thrusters, d.axes)

    def after_step(self, step) -> None:
        if step.actions:
            self.parts.statustext(MAV_SEVERITY_WARNING, "Mission: no payload release on this vehicle")

    def telemetry(self, tele: dict) -> dict:
        return tele

    def landed_state(self) -> int:
        return 0
