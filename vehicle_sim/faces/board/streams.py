"""What the simulated board streams: per profile, each message's MAVLink id, its rate before anyone asks, and
(ArduSub) the REQUEST_DATA_STREAM group that carries it; StreamRates keeps the rates a client set.

Rates before any request: 1 Hz for every stream. A real board's start-up rates come from its parameters
(ArduSub SRn_*, PX4's mavlink instance mode); 1 Hz models "configured for a telemetry radio", so the client's
requests (SET_MESSAGE_INTERVAL, or REQUEST_DATA_STREAM on an old ArduSub) are what bring the rates up, and a
client that does not ask sees too slow a stream. ArduPilot's groups: RAW_SENSORS (1) = RAW_IMU, SCALED_IMU2/3,
SCALED_PRESSURE/2/3; EXTRA1 (10) = ATTITUDE, AHRS2; EXTRA3 (12) = AHRS, SYSTEM_TIME (GCS_Common.cpp).
`max_rate_hz` caps every stream (a slow link or a busy board); 0 = no cap.
"""

from __future__ import annotations

DEFAULT_HZ = 1.0
RAW_SENSORS, POSITION, EXTRA1, EXTRA3 = 1, 6, 10, 12

# name -> (msg id, REQUEST_DATA_STREAM group or None)
ARDUSUB = {
    "SCALED_IMU2": (116, RAW_SENSORS),
    "SCALED_PRESSURE": (29, RAW_SENSORS),
    "SCALED_PRESSURE2": (137, RAW_SENSORS),
    "ATTITUDE": (30, EXTRA1),
    "SYSTEM_TIME": (2, EXTRA3),
    "GLOBAL_POSITION_INT": (33, POSITION),
    "HOME_POSITION": (242, None),
    "GPS_GLOBAL_ORIGIN": (49, None),
}
PX4 = {
    "HIGHRES_IMU": (105, None),
    "SCALED_PRESSURE": (29, None),
    "ATTITUDE_QUATERNION": (31, None),
    "ODOMETRY": (331, None),
}
PROFILES = {"ardusub": ARDUSUB, "px4": PX4}
ARDUPILOT_STREAM_LIMIT_HZ = 50.0  # ArduPilot caps SET_MESSAGE_INTERVAL to its main loop's scheduler share


class StreamRates:
    """The current rate (Hz) of each stream of a profile; set by interval or by group (module docstring)."""

    def __init__(self, profile: str, max_rate_hz: float = 0.0) -> None:
        if profile not in PROFILES:
            raise ValueError(f"board profile {profile!r} unknown; use one of {', '.join(PROFILES)}")
        self.table = PROFILES[profile]
        self.max_rate_hz = float(max_rate_hz)
        self.hz = dict.fromkeys(self.table, DEFAULT_HZ)
        self._by_id = {mid: name for name, (mid, _g) in self.table.items()}

    def _cap(self, hz: float) -> float:
        return min(hz, self.max_rate_hz) if self.max_rate_hz > 0 else hz

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: interval us (-1 off, 0 default); False for a message we do not stream."""
        name = self._by_id.get(int(msg_id))
        if name is None:
            return False
        if interval_us < 0:
            self.hz[name] = 0.0
        elif interval_us == 0:
            self.hz[name] = DEFAULT_HZ
        else:
            self.hz[name] = self._cap(min(1e6 / interval_us, ARDUPILOT_STREAM_LIMIT_HZ))
        return True

    def set_group(self, group: int, hz: float, start: bool) -> None:
        """REQUEST_DATA_STREAM: every stream of `group` at `hz` (start) or off."""
        for name, (_mid, g) in self.table.items():
            if g == group:
                self.hz[name] = self._cap(float(hz)) if start else 0.0
