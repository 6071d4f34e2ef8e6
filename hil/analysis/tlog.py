"""MAVLink telemetry logs (.tlog): each record is an 8-byte big-endian timestamp in microseconds since the
Unix epoch followed by one raw MAVLink packet -- the format QGroundControl and MAVProxy write and
pymavlink's ``mavutil.mavlink_connection('run.tlog')`` and MAVExplorer read.

``TlogWriter`` appends packets (pymavlink message objects, packed here as system 1 / component 1, MAVLink 2,
or raw bytes). ``synthesize_tlog`` writes what the autopilot's GCS face would have sent during an in-process
run, from the run arrays: HEARTBEAT 1 Hz, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and the
controller's telemetry as NAMED_VALUE_FLOAT at ``rate_hz``. The time base is fixed (T0_USEC + scenario time),
so two identical runs give identical files.
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from common.frames import rot_nb
from common.geo import DEFAULT_ORIGIN, GeoOrigin

T0_USEC = 1_767_225_600_000_000  # 2026-01-01T00:00:00Z: fixed base so logs are reproducible
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
PX4_MISSION_MODE = (4 << 16) | (4 << 24)  # PX4 custom_mode AUTO (main 4) . MISSION (sub 4)


FLUSH_PERIOD_S = 0.5  # records reach the file (the OS) at most this long (wall s) after the next write


class TlogWriter:
    """Append MAVLink packets with timestamps to a .tlog file. Use as a context manager or call close().

    Records are handed to the operating system every FLUSH_PERIOD_S of wall time (checked at each write), so a
    crash of the writing process (kill -9) loses at most the last FLUSH_PERIOD_S of a live log; every record
    is whole (a reader ignores a cut last record)."""

    def __init__(self, path: str | Path, system: int = 1, component: int = 1) -> None:
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self._mav.robust_parsing = True
        self.count = 0
        self._flushed = time.monotonic()

    def write(self, msg, t_usec: int) -> None:
        """One record: msg is a pymavlink message (packed here) or the bytes of a whole packet."""
        raw = bytes(msg) if isinstance(msg, bytes | bytearray) else msg.pack(self._mav)
        self._f.write(struct.pack(">Q", int(t_usec)) + raw)
        self.count += 1
        now = time.monotonic()
        if now - self._flushed >= FLUSH_PERIOD_S:
            self._f.flush()
            self._flushed = now

    def flush(self) -> None:
        self._f.flush()
        self._flushed = time.monotonic()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _finite(x: float, default: float = 0.0) -> float:
    return float(x) if math.isfinite(x) else default


def synthesize_tlog(
    path: str | Path,
    arrays: dict[str, np.ndarray],
    rate_hz: float = 4.0,
    origin: GeoOrigin = DEFAULT_ORIGIN,
    vehicle_type: int = mavlink.MAV_TYPE_SUBMARINE,
) -> int:
    """Write the GCS-side telemetry of an in-process run (estimates, as the autopilot would send them).
    Returns the number of packets written."""
    t = np.asarray(arrays["t"], float)
    eta = np.asarray(arrays.get("eta_est", arrays["eta"]), float)
    nu = np.asarray(arrays.get("nu_est", arrays["nu"]), float)
    tele = {k[5:]: np.asarray(v, float) for k, v in arrays.items() if k.startswith("tele_")}
    period = 1.0 / rate_hz
    next_t, next_hb = -math.inf, -math.inf
    with TlogWriter(path) as w:
        for k in range(len(t)):
            tk = float(t[k])
            us = T0_USEC + round(tk * 1e6)
            ms = max(0, round(tk * 1000.0)) & 0xFFFFFFFF
            if tk + 1e-9 >= next_hb:
                next_hb = tk + 1.0
                w.write(
                    mavlink.MAVLink_heartbeat_message(
                        vehicle_type,
                        mavlink.MAV_AUTOPILOT_PX4,
                        MAV_MODE_FLAG_SAFETY_ARMED | MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        PX4_MISSION_MODE,
                        mavlink.MAV_STATE_ACTIVE,
                        3,
                    ),
                    us,
                )
            if tk + 1e-9 < next_t:
                continue
            next_t = tk + period
            e = [_finite(v) for v in eta[k]]
            n = [_finite(v) for v in nu[k]]
            w.write(mavlink.MAVLink_attitude_message(ms, e[3], e[4], e[5], n[3], n[4], n[5]), us)
            v_ned = rot_nb(e[3], e[4], e[5]) @ np.array(n[:3])
            w.write(mavlink.MAVLink_local_position_ned_message(ms, e[0], e[1], e[2], *map(float, v_ned)), us)
            lat, lon, alt = origin.to_geodetic(e[0], e[1], e[2])
            w.write(
                mavlink.MAVLink_global_position_int_message(
                    ms,
                    round(lat * 1e7),
                    round(lon * 1e7),
                    round(alt * 1000),
                    round(-e[2] * 1000),
                    *[int(max(-32768, min(32767, round(v * 100)))) for v in v_ned],
                    round(math.degrees(e[5]) % 360 * 100),
                ),
                us,
            )
            for name, col in tele.items():
                w.write(
                    mavlink.MAVLink_named_value_float_message(ms, name[:10].encode(), _finite(col[k])), us
                )
        return w.count
