"""The VehicleView the GCS face streams from (autopilot.gcs.view): the estimate, health bits of SYS_STATUS,
ESC and battery telemetry, the controller's figures. Built from the loop's parts, read-only.
"""

from __future__ import annotations

import numpy as np

from autopilot.failsafe.monitor import S_GEOFENCE, S_PROPULSION, S_XY_CONTROL, S_Z_CONTROL, SX_LEAK
from autopilot.gcs.view import VehicleView

# MAV_SYS_STATUS_SENSOR bits
SENSOR_3D_GYRO, SENSOR_3D_ACCEL, SENSOR_3D_MAG, SENSOR_ABS_PRESSURE = 1, 2, 4, 8
SENSOR_GPS, SENSOR_MOTOR_OUTPUTS, SENSOR_AHRS, SENSOR_BATTERY = 32, 1 << 15, 1 << 21, 1 << 25
SENSOR_VISION_POSITION = 1 << 7  # external position (our ODOMETRY navfix: DVL/USBL-style)
SENSOR_PREARM_CHECK = 1 << 28  # healthy when every pre-arm check passes (or armed), as ArduPilot reports it
SYS_STATUS_EXTENSION_USED = 1 << 31  # the *_extended SYS_STATUS fields carry bits (the leak probe)
DEFAULT_PACK_VOLTAGE = 16.0  # V reported until an ESC says otherwise


def _health_bits(health: dict, position_source: str, prearm_ok: bool, seen: set) -> tuple[int, int]:
    """(present, healthy) MAV_SYS_STATUS_SENSOR bits of the sensors and the pre-arm state."""
    present = SENSOR_3D_GYRO | SENSOR_3D_ACCEL | SENSOR_3D_MAG | SENSOR_ABS_PRESSURE | SENSOR_AHRS
    present |= SENSOR_MOTOR_OUTPUTS | SENSOR_BATTERY | SENSOR_VISION_POSITION
    ok = SENSOR_MOTOR_OUTPUTS | SENSOR_BATTERY
    if health.get("imu"):
        ok |= SENSOR_3D_GYRO | SENSOR_3D_ACCEL | SENSOR_3D_MAG
    if health.get("navfix"):
        ok |= SENSOR_VISION_POSITION
    if health.get("imu") and health.get(position_source):
        ok |= SENSOR_AHRS  # attitude and position estimate
    present |= SENSOR_PREARM_CHECK
    if prearm_ok:
        ok |= SENSOR_PREARM_CHECK
    if health.get("pressure"):
        ok |= SENSOR_ABS_PRESSURE
    if "gps" in seen:
        present |= SENSOR_GPS
        if health.get("gps"):
            ok |= SENSOR_GPS
    return present, ok


def build_view(core, commander, profile, esc, time_boot_ms: int, step, seen: set) -> VehicleView:
    """The view at loop time time_boot_ms (ms): `step` the last StepOutput (None before the first), `seen`
    the sensor sources heard so far, `esc` the ESC feedback (None without a bus)."""
    eta, nu = core.estimator.estimate()
    if not np.all(np.isfinite(eta)):
        eta = np.zeros(6)
    if not np.all(np.isfinite(nu)):
        nu = np.zeros(6)
    lat, lon, alt = core.config.origin.to_geodetic(float(eta[0]), float(eta[1]), float(eta[2]))
    health = core.estimator.health
    prearm_ok = commander.armed or not commander.failing_checks()
    present, ok = _health_bits(health, profile.position_source, prearm_ok, seen)
    # failsafe view: control functions, fence, propulsion, leak probe; lost sources reported unhealthy
    fs = profile.decision
    p = profile.monitor.params
    present |= S_XY_CONTROL | S_Z_CONTROL | S_PROPULSION | SYS_STATUS_EXTENSION_USED
    ok |= S_XY_CONTROL | S_Z_CONTROL | S_PROPULSION | SYS_STATUS_EXTENSION_USED
    enabled = present
    if p.fence_enable or p.depth_max_m > 0:
        present |= S_GEOFENCE
        enabled |= S_GEOFENCE
        ok |= S_GEOFENCE
    ok &= ~fs.unhealthy
    enabled &= ~fs.disabled
    present_ext = SX_LEAK if "leak" in seen else 0
    escs = [] if esc is None else esc.telemetry()
    can = {} if esc is None else esc.can_counters()
    if not any(can.values()):
        can = {}  # no fault yet (every count 0, CAN_STATE 0 = ok): NAMED_VALUE_INT starts with the first
    return VehicleView(
        time_boot_ms=time_boot_ms,
        eta=eta,
        nu=nu,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        battery_voltage=next((e.voltage for e in escs if e.voltage > 0), DEFAULT_PACK_VOLTAGE),
        battery_current=sum(e.current for e in escs),
        esc=escs,
        actuators=[] if step is None else [float(c) for c in step.commands],
        sensors_present=present,
        sensors_enabled=enabled,
        sensors_health=ok,
        sensors_present_ext=present_ext,
        sensors_enabled_ext=present_ext,
        sensors_health_ext=present_ext & ~fs.unhealthy_ext,
        pressure_hpa=core.estimator.pressure_pa(float(eta[2])) / 100.0,
        gps_fix_type=3 if health.get("gps") else 0,
        controller_telemetry=profile.telemetry(dict(core.controller.telemetry())),
        can_counters=can,
        landed_state=profile.landed_state(),
    )
