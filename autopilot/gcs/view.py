"""VehicleView: the snapshot of the vehicle the main loop hands the GCS face each step.

Frames and units (DESIGN.md): eta = [x, y, z, phi, theta, psi] NED m / rad (ZYX Euler), nu = [u, v, w, p, q,
r] body FRD m/s / rad/s, geodetic lat/lon in degrees and alt in m AMSL (alt = -depth with the surface at 0).
Armed state, mode, home and mission progress live in the Commander (the GCS face owns it, the loop reads it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class EscTelemetry:
    """One ESC's report: rpm (signed), voltage V, current A, temperature degC."""

    rpm: float = 0.0
    voltage: float = 0.0
    current: float = 0.0
    temperature: float = 0.0


@dataclass
class VehicleView:
    """What the loop knows of the vehicle at `time_boot_ms`."""

    time_boot_ms: int = 0
    eta: np.ndarray = field(default_factory=lambda: np.zeros(6))
    nu: np.ndarray = field(default_factory=lambda: np.zeros(6))
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0  # AMSL, m (negative below the surface)
    battery_voltage: float = 16.0  # V
    battery_current: float = 0.0  # A
    battery_remaining: int = -1  # %, -1 unknown
    battery_consumed_mah: float = 0.0
    esc: list[EscTelemetry] = field(default_factory=list)
    actuators: list[float] = field(default_factory=list)  # normalised thruster commands c_i in [-1, 1]
    sensors_present: int = 0  # MAV_SYS_STATUS_SENSOR bits
    sensors_enabled: int = 0
    sensors_health: int = 0
    # MAV_SYS_STATUS_SENSOR_EXTENDED bits (SYS_STATUS extension fields; e.g. the leak probe)
    sensors_present_ext: int = 0
    sensors_enabled_ext: int = 0
    sensors_health_ext: int = 0
    pressure_hpa: float = 1013.25  # absolute pressure at the vehicle
    water_temp_c: float = 15.0
    gps_fix_type: int = 0  # GPS_FIX_TYPE (0 no GPS; a fix only when surfaced)
    satellites: int = 0
    controller_telemetry: dict[str, float] = field(default_factory=dict)
    # the thrusters' CAN bus fault counters (NAMED_VALUE_INT name -> count); empty while there are none
    can_counters: dict[str, int] = field(default_factory=dict)
    landed_state: int = 0  # MAV_LANDED_STATE
    cpu_load: float = 0.0  # 0..1
    status_texts: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text); drained by poll
