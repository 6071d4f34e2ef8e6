"""HilSource: the simulator's HIL link (PX4 simulator API) as the autopilot's SensorSource.

HIL_SENSOR gives one SensorInstant of its time_usec: the IMU part when its accel or gyro bits are set
(the magnetometer with its bits), the pressure part with the abs_pressure bit (the intake treats it as the
ImuSample, PressureSample and SensorFrame it stands for); ODOMETRY a NavFixSample; HIL_GPS with a 3-D fix
a GpsSample; NAMED_VALUE_INT "LEAK" a LeakSample. Wire units become SI here (hPa -> Pa, degE7 -> deg,
mm -> m, cm/s -> m/s, cm -> m; 65535 = unknown accuracy). The answer to a frame is HIL_ACTUATOR_CONTROLS
(autopilot.io.sink HilActuatorSink, on the same HilClient).

A decoder reads one frame's row of wire values (bridge.mavlink.codec.Frames, one compiled scan per TCP read):
no message object per frame; the IMU, position and velocity arrays are views of the read's fresh matrix.
"""

from __future__ import annotations

import numpy as np

from autopilot.io.hil_client import HilClient
from autopilot.io.samples import GpsSample, LeakSample, NavFixSample, SensorInstant, SensorRun
from bridge.mavlink.codec import field_slice
from bridge.mavlink.hil_contract import ABS_PRESSURE_BIT, ACCEL_BITS, GYRO_BITS, LEAK_NAME, MAG_BITS
from bridge.mavlink.hil_frames import HIL_TYPES

GPS_FIX_3D = 3
UNKNOWN_ACCURACY_CM = 65535


_C = {c.msgname: {n: field_slice(c, n) for n in c.fieldnames} for c in HIL_TYPES}
_S, _O, _G, _N = _C["HIL_SENSOR"], _C["ODOMETRY"], _C["HIL_GPS"], _C["NAMED_VALUE_INT"]
_ACC, _GYR, _MAG = (
    slice(_S["xacc"].start, _S["zacc"].stop),
    slice(_S["xgyro"].start, _S["zgyro"].stop),
    slice(_S["xmag"].start, _S["zmag"].stop),
)
_BITS, _ABS_P = _S["fields_updated"].start, _S["abs_pressure"].start
_POS, _VEL, _Q = slice(_O["x"].start, _O["z"].stop), slice(_O["vx"].start, _O["vz"].stop), _O["q"]
_G_COLS = tuple(_G[n].start for n in ("fix_type", "lat", "lon", "alt", "eph", "epv", "vn", "ve", "vd"))
_LEAK_NAME = [float(b) for b in (LEAK_NAME.encode() + b"\0")]  # the name's bytes up to its NUL
_NAME = slice(_N["name"].start, _N["name"].start + len(_LEAK_NAME))
_TBOOT, _VALUE = _N["time_boot_ms"].start, _N["value"].start


# decoders: a frame's wire values (a row of bridge.mavlink.codec.Frames.vals; views of it are kept, it is a
# fresh array per read) and its exact time_usec -> samples
def _hil_sensor(row, t_us: int, out: list) -> None:
    t = t_us * 1e-6
    bits = int(row[_BITS])
    imu = bits & (ACCEL_BITS | GYRO_BITS)
    # one SensorInstant (IMU, pressure, end of the instant) instead of three samples; the IMU arrays are
    # float64 views of the read's matrix (the estimator's one-call path)
    out.append(
        SensorInstant(
            t,
            t_us,
            row[_ACC] if imu else None,
            row[_GYR] if imu else None,
            row[_MAG] if imu and bits & MAG_BITS else None,
            float(row[_ABS_P]) * 100.0 if bits & ABS_PRESSURE_BIT else None,
        )
    )


def _odometry(row, t_us: int, out: list) -> None:
    # the quaternion a float64 view like the position and velocity: the estimator's one-call path takes the
    # three together (a list there costs numba's type resolution and a TypeError, ~100+ us, then the general
    # path, which converts it to the same float64 values)
    q = row[_Q]
    out.append(NavFixSample(t_us * 1e-6, row[_POS], row[_VEL], q if q.any() else None))


def _hil_gps(row, t_us: int, out: list) -> None:
    fix, lat, lon, alt, eph, epv, vn, ve, vd = (row[j] for j in _G_COLS)
    if fix < GPS_FIX_3D:
        return
    eph = None if eph == UNKNOWN_ACCURACY_CM else float(eph) * 0.01
    epv = None if epv == UNKNOWN_ACCURACY_CM else float(epv) * 0.01
    vel = [float(vn) * 0.01, float(ve) * 0.01, float(vd) * 0.01]
    out.append(GpsSample(t_us * 1e-6, float(lat) * 1e-7, float(lon) * 1e-7, float(alt) * 1e-3, vel, eph, epv))


def _named_value_int(row, _t_us: int, out: list) -> None:
    if row[_NAME].tolist() == _LEAK_NAME:  # the name is "LEAK" (up to its first NUL)
        out.append(LeakSample(float(row[_TBOOT]) * 1e-3, int(row[_VALUE]) == 1))


def _sensor_run(vals, t_us: list[int], rows: list[int]) -> SensorRun:
    """The HIL_SENSORs of `rows` of one read as one SensorRun (their instants as _hil_sensor gives them):
    views of the read's rows, no per-instant object."""
    k0, k1 = rows[0], rows[-1] + 1
    if k1 - k0 == len(rows):  # adjacent: views
        sub, us = vals[k0:k1], t_us[k0:k1]
    else:  # a truth frame between them: a fresh matrix of the rows (take: vals[rows] for half its cost)
        sub, us = vals.take(rows, 0), [t_us[i] for i in rows]
    ts = [u * 1e-6 for u in us]
    return SensorRun(
        np.array(ts), ts, us, sub[:, _ACC], sub[:, _GYR], sub[:, _MAG], sub[:, _ABS_P], 100.0, sub[:, _BITS],
        ACCEL_BITS | GYRO_BITS, MAG_BITS, ABS_PRESSURE_BIT,
    )  # fmt: skip


DECODERS = {
    "HIL_SENSOR": _hil_sensor,
    "ODOMETRY": _odometry,
    "HIL_GPS": _hil_gps,
    "NAMED_VALUE_INT": _named_value_int,
}
_BY_PLAN = tuple(DECODERS.get(c.msgname) for c in HIL_TYPES)  # the truth and the rest: none
_SENSOR_PLAN = next(i for i, c in enumerate(HIL_TYPES) if c.msgname == "HIL_SENSOR")


class HilSource:
    """SensorSource over a HilClient (autopilot.io.hil_client): connect, wait, poll -> samples."""

    def __init__(self, client: HilClient) -> None:
        self.client = client
        self.endpoint = client.endpoint
        self.peer = "the simulator"
        self._connects = 0

    @property
    def connected(self) -> bool:
        return self.client.sock is not None  # HilClient.connected, read once per pass of the loop

    def connect(self, timeout_s: float) -> None:
        """Connect the link; every connect after the first counts as a reconnect."""
        self.client.connect(timeout_s=timeout_s)
        if self._connects:
            self.client.counters.reconnects += 1
        self._connects += 1

    def fds(self) -> list[int]:
        fd = self.client.fileno()
        return [fd] if fd >= 0 else []

    def poll(self, now: float) -> list:
        """The samples of every read, in order; a read's HIL_SENSORs with nothing decoded between them (the
        truth is skipped) as one SensorRun when there are two or more, else a SensorInstant."""
        out: list = []
        by_plan, sensor = _BY_PLAN, _SENSOR_PLAN
        for frames in self.client.poll():
            vals, t_us, plans = frames.vals, frames.time_usec, frames.plans
            rows: list[int] = []
            for k, p in enumerate(plans):
                if p == sensor:
                    rows.append(k)
                    continue
                decode = by_plan[p]
                if decode is not None:
                    if rows:
                        self._sensors(vals, t_us, rows, out)
                        rows = []
                    decode(vals[k], t_us[k], out)
            if rows:
                self._sensors(vals, t_us, rows, out)
        return out

    @staticmethod
    def _sensors(vals, t_us, rows: list[int], out: list) -> None:
        if len(rows) == 1:
            _hil_sensor(vals[rows[0]], t_us[rows[0]], out)
        else:
            out.append(_sensor_run(vals, t_us, rows))

    def counters(self) -> dict:
        c = self.client.counters
        return {"messages": c.messages, "bad_bytes": c.bad_bytes, "reconnects": c.reconnects}

    def close(self) -> None:
        self.client.close()
