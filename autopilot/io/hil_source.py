"""HilSource: the simulator's HIL link (PX4 simulator API) as the autopilot's SensorSource.

HIL_SENSOR gives an ImuSample (when its accel or gyro bits are set), a PressureSample (abs_pressure bit) and
then the SensorFrame of its time_usec; ODOMETRY a NavFixSample; HIL_GPS with a 3-D fix a GpsSample;
NAMED_VALUE_INT "LEAK" a LeakSample. Wire units become SI here (hPa -> Pa, degE7 -> deg, mm -> m, cm/s -> m/s,
cm -> m; 65535 = unknown accuracy). The answer to a frame is HIL_ACTUATOR_CONTROLS (autopilot.io.sink
HilActuatorSink, on the same HilClient).
"""

from __future__ import annotations

import numpy as np

from autopilot.io.hil_client import HilClient
from autopilot.io.samples import GpsSample, ImuSample, LeakSample, NavFixSample, PressureSample, SensorFrame
from bridge.mavlink.hil_contract import ABS_PRESSURE_BIT, ACCEL_BITS, GYRO_BITS, MAG_BITS

GPS_FIX_3D = 3
UNKNOWN_ACCURACY_CM = 65535


def _hil_sensor(msg, out: list) -> None:
    t = msg.time_usec * 1e-6
    bits = int(msg.fields_updated)
    if bits & (ACCEL_BITS | GYRO_BITS):
        # float64 arrays of 3: the estimator's one-call path (lists would take its general one)
        mag = np.array((msg.xmag, msg.ymag, msg.zmag)) if bits & MAG_BITS else None
        acc, gyr = np.array((msg.xacc, msg.yacc, msg.zacc)), np.array((msg.xgyro, msg.ygyro, msg.zgyro))
        out.append(ImuSample(t, acc, gyr, mag))
    if bits & ABS_PRESSURE_BIT:
        out.append(PressureSample(t, float(msg.abs_pressure) * 100.0))
    out.append(SensorFrame(t, int(msg.time_usec)))


def _odometry(msg, out: list) -> None:
    q = list(msg.q)
    pos, vel = np.array([msg.x, msg.y, msg.z]), np.array([msg.vx, msg.vy, msg.vz])
    out.append(NavFixSample(msg.time_usec * 1e-6, pos, vel, q if any(q) else None))


def _hil_gps(msg, out: list) -> None:
    if msg.fix_type < GPS_FIX_3D:
        return
    eph = None if msg.eph == UNKNOWN_ACCURACY_CM else msg.eph * 0.01
    epv = None if msg.epv == UNKNOWN_ACCURACY_CM else msg.epv * 0.01
    vel = [msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01]
    t = msg.time_usec * 1e-6
    out.append(GpsSample(t, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, vel, eph, epv))


def _named_value_int(msg, out: list) -> None:
    name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else str(msg.name)
    if name.split("\x00")[0] == "LEAK":
        out.append(LeakSample(msg.time_boot_ms * 1e-3, int(msg.value) == 1))


DECODERS = {
    "HIL_SENSOR": _hil_sensor,
    "ODOMETRY": _odometry,
    "HIL_GPS": _hil_gps,
    "NAMED_VALUE_INT": _named_value_int,
}


class HilSource:
    """SensorSource over a HilClient (autopilot.io.hil_client): connect, wait, poll -> samples."""

    def __init__(self, client: HilClient) -> None:
        self.client = client
        self.endpoint = client.endpoint
        self._connects = 0

    @property
    def connected(self) -> bool:
        return self.client.connected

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
        out: list = []
        for msg in self.client.poll():
            decode = DECODERS.get(msg.get_type())
            if decode is not None:
                decode(msg, out)
        return out

    def counters(self) -> dict:
        c = self.client.counters
        return {"messages": c.messages, "bad_bytes": c.bad_bytes, "reconnects": c.reconnects}

    def close(self) -> None:
        self.client.close()
