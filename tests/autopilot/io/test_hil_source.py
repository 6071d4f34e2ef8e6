"""HilSource's decoding (autopilot.io.hil_source): HIL messages -> samples in SI units, a SensorFrame after
each HIL_SENSOR's samples; and the actuator sinks (autopilot.io.sink)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.estimation.navigation import NavigationEstimator
from autopilot.io import hil_source as hs
from autopilot.io.samples import GpsSample, LeakSample, NavFixSample, SensorInstant
from autopilot.io.sink import RawCommandSink
from bridge.mavlink import hil_contract as hc
from bridge.mavlink.codec import MavCodec, accept_mask
from bridge.mavlink.hil_contract import CAN_SENT, LOCKSTEP
from bridge.mavlink.hil_frames import HIL_TYPES


def decode(msg) -> list:
    """The samples of one message, through the wire: packed, scanned, decoded."""
    frames, _ = MavCodec().decode_frames(MavCodec().encode(msg), accept_mask(HIL_TYPES))
    out: list = []
    hs.DECODERS[msg.get_type()](frames.vals[0], frames.time_usec[0], out)
    return out


def hil_sensor(bits: int, time_usec: int = 1_500_000):
    return M.MAVLink_hil_sensor_message(
        time_usec, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.25, 0.0, 0.0, 20.0, bits, 0
    )


def test_hil_sensor_gives_one_instant_with_its_parts():
    bits = hc.ACCEL_BITS | hc.GYRO_BITS | hc.MAG_BITS | hc.ABS_PRESSURE_BIT
    (s,) = decode(hil_sensor(bits))
    assert isinstance(s, SensorInstant) and s.t == pytest.approx(1.5) and s.time_usec == 1_500_000
    assert s.accel.dtype == np.float64 and s.mag is not None and s.pressure_pa == pytest.approx(101325.0)
    (s,) = decode(hil_sensor(hc.ACCEL_BITS | hc.GYRO_BITS))
    assert s.accel is not None and s.mag is None and s.pressure_pa is None
    (s,) = decode(hil_sensor(0))
    assert s.accel is None and s.gyro is None and s.mag is None and s.pressure_pa is None


def test_gps_odometry_leak():
    gps = M.MAVLink_hil_gps_message(
        2_000_000, 3, 473977420, 85455940, 488000, 65535, 150, 20, 10, -30, 40, 0, 9
    )
    (s,) = decode(gps)
    assert (
        isinstance(s, GpsSample) and s.lat_deg == pytest.approx(47.397742) and s.alt_m == pytest.approx(488.0)
    )
    assert s.eph_m is None and s.epv_m == pytest.approx(1.5)
    assert s.accuracy_kwargs() == {"vel_ned": [0.1, -0.3, 0.4], "epv_m": 1.5}
    gps.fix_type = 2
    assert decode(gps) == []
    odo = M.MAVLink_odometry_message(
        3_000_000, 1, 12, 1.0, 2.0, 3.0, [0.0] * 4, 0.1, 0.2, 0.3, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0
    )
    (n,) = decode(odo)
    assert isinstance(n, NavFixSample) and n.quat is None and list(n.pos_ned) == [1.0, 2.0, 3.0]
    (leak,) = decode(M.MAVLink_named_value_int_message(4000, b"LEAK", 1))
    assert isinstance(leak, LeakSample) and leak.leak
    assert decode(M.MAVLink_named_value_int_message(4000, b"OTHER", 1)) == []


def test_raw_command_sink_maps_outputs_to_esc_slots():
    class Publisher:
        last_ok = True

        def publish(self, cmds):
            self.cmds = cmds

    pub = Publisher()
    sink = RawCommandSink(pub, [2, 0, 1])
    assert sink.send(10, np.array([0.5, -0.25, 1.0]), LOCKSTEP) == LOCKSTEP | CAN_SENT
    assert pub.cmds == [-0.25, 1.0, 0.5]
    pub.last_ok = False  # the bus refused a frame of it: no CAN_SENT, a lockstep simulator must not wait
    assert sink.send(11, np.array([0.5, -0.25, 1.0]), LOCKSTEP) == LOCKSTEP


def test_odometry_quaternion_takes_the_estimators_one_call_path(monkeypatch):
    """ODOMETRY's quaternion comes out a float64 array like its position and velocity, so a regular fix is the
    estimator's one compiled call (a list made numba refuse the call and the general path take every fix), and
    the estimator's state is the one the list gave (the general path converts it to the same float64s)."""
    q = [0.99, 0.05, -0.1, 0.05]
    odo = M.MAVLink_odometry_message(
        3_000_000, 1, 12, 1.0, 2.0, 3.0, q, 0.1, 0.2, 0.3, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0
    )
    (n,) = decode(odo)
    assert isinstance(n.quat, np.ndarray) and n.quat.dtype == np.float64
    assert n.quat.tolist() == np.float32(q).astype(float).tolist()  # the wire's float32 values
    general = []
    plain = NavigationEstimator._update_navfix
    monkeypatch.setattr(NavigationEstimator, "_update_navfix", lambda *a: (general.append(1), plain(*a))[1])
    ests = [NavigationEstimator(), NavigationEstimator()]
    for e in ests:
        e.update_imu(2.99, np.array([0.0, 0.0, -9.81]), np.zeros(3), None)
        e.update_navfix(2.995, n.pos_ned, n.vel_body, n.quat)  # the first fix: held position set up
    general.clear()
    ests[0].update_navfix(3.0, n.pos_ned, n.vel_body, n.quat)
    assert general == []  # the one-call path took it
    ests[1].update_navfix(3.0, n.pos_ned, n.vel_body, n.quat.tolist())  # the list: the general path
    assert general == [1]
    assert np.array_equal(ests[0]._s, ests[1]._s, equal_nan=True)
