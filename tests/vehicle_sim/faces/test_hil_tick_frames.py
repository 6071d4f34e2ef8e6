"""HilServer's one-call framing of a waited tick (px4_hil.tick_frames: SCALED_PRESSURE, HIL_STATE_QUATERNION
and HIL_SENSOR) against the three framings it replaces, kept here as the oracle (``_put_wire`` of the
pressure and truth builders, then ``_put_sensor``): the same bytes, or, where it declines (a value only the
general way judges), nothing framed and the plain way's outcome; and ``send_frame``'s bytes on a real TCP
socket equal pymavlink's encoding of the plain builders' messages. Random and edge values: NaN, inf, -0.0,
halves that round to even, values beyond int16 / float32 / int32."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import parse_endpoint
from common.geo import DEFAULT_ORIGIN, GeoOrigin
from tests.vehicle_sim.faces._edge_values import EDGES, edge_vector
from vehicle_sim.faces.px4_hil import (
    _PRESSURE_PLAN,
    _TRUTH_PLAN,
    LEAK_PERIOD_US,
    HilServer,
    _geodetic_scales,
    _truth_args_of,
    hil_sensor_msg,
    hil_state_quaternion_msg,
    hil_state_quaternion_wire,
    leak_msg,
    scaled_pressure_args,
    scaled_pressure_msg,
)
from vehicle_sim.sensors.imu import ImuSample
from vehicle_sim.sensors.pressure import PressureSample, PressureSpec
from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.sensors.truth import Truth

_EDGES = (*EDGES, 0.125, -0.375, 1e12)


def _vec(rng, n: int, scale: float, edges: bool) -> np.ndarray:
    return edge_vector(rng, n, scale, edges, _EDGES)


def _tick(rng, k: int) -> tuple[SensorFrame, Truth]:
    """A waited tick's frame (IMU with or without a fresh mag, pressure) and truth; every third with edges."""
    edges = k % 3 == 2
    t_us = 4000 * (k + 1)
    q = rng.normal(size=4)
    q = q / np.linalg.norm(q)
    if k % 7 == 3:  # no rotation: v_ned = nu[:3] exactly, the halves below reach the int16 rounding
        q = np.array([1.0, 0.0, 0.0, 0.0])
    nu = _vec(rng, 6, 2, edges)
    if k % 5 == 1:
        nu[:3] = (0.125, -0.375, 0.005)  # 12.5, -37.5 cm/s: half to even
    truth = Truth(t_us * 1e-6, _vec(rng, 3, 80, edges), q, nu, _vec(rng, 3, 20, edges))
    imu = ImuSample(t_us * 1e-6, _vec(rng, 3, 10, edges), _vec(rng, 3, 1, edges), _vec(rng, 3, 0.5, edges),
                    bool(k % 2), k % 11 != 5)  # fmt: skip
    temp = float(_vec(rng, 1, 20, edges)[0]) if k % 4 else 10.125  # 1012.5 cdegC
    p = PressureSample(t_us * 1e-6, float(_vec(rng, 1, 2e5, edges)[0]) + 1e5, temp)
    return SensorFrame(t_us, imu, p, None, None), truth


def _plain(srv: HilServer, frame: SensorFrame, truth: Truth) -> None:
    """The oracle: the three framings tick_frames replaced, in send_frame's order."""
    srv._last_pressure = frame.pressure
    srv._put_wire(_PRESSURE_PLAN, list(scaled_pressure_args(frame.pressure)), tuple)
    srv._put_wire(_TRUTH_PLAN, hil_state_quaternion_wire(truth, srv.origin), _truth_args_of)
    srv._put_sensor(frame)


def _outcome(srv: HilServer, f, *args):
    """What ``f(*args)`` frames into srv's empty buffer: (bytes framed, None), (b"", None) when it returns
    False, or (None, the exception's type)."""
    srv._pos = srv._held_count = 0
    try:
        ok = f(*args)
    except Exception as exc:  # the plain builders' refusals (round() of NaN, struct.error), whatever they are
        return None, type(exc)
    return (srv._buf[: srv._pos].tobytes() if ok is not False else b""), None


@pytest.mark.parametrize("baro", ["water", "air"])
def test_tick_frames_equal_the_three_plain_framings_bit_for_bit(baro):
    a = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec(), baro=baro)
    b = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec(), baro=baro)
    rng = np.random.default_rng(31)
    fast = declined = 0
    try:
        for k in range(1500):
            frame, truth = _tick(rng, k)
            want = _outcome(a, _plain, a, frame, truth)
            got = _outcome(b, b._put_tick, frame, truth)
            if got[0] == b"":  # declined: nothing framed, the plain way then runs (and gives `want`)
                declined += 1
                continue
            assert got == want, f"tick {k}"
            assert b._held_count == 3
            fast += 1
    finally:
        a.close()
        b.close()
    assert fast > 1000 and declined > 50, (fast, declined)  # both branches taken


def test_send_frame_writes_pymavlink_of_the_plain_messages_on_a_real_socket():
    """The waited tick through send_frame (the one-call framing when no leak probe is due; the probe's
    message first when it is) reads on the client's socket as pymavlink's frames of the plain builders."""
    srv = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec())
    cli = socket.create_connection(srv.address, timeout=5)
    ref = MavCodec(1, 51)
    rng = np.random.default_rng(32)
    try:
        for _ in range(100):
            srv.poll(0.01)
            if srv.connected:
                break
        assert srv.connected
        sent = 0
        last = None  # (t_us, value) of the last leak probe message (LEAK_PERIOD_US, or at once on a change)
        for k in range(400):
            frame, truth = _tick(rng, 3 * k)  # no edges: every tick frames
            want = ref.encode(scaled_pressure_msg(frame.pressure)) + ref.encode(
                hil_state_quaternion_msg(truth, DEFAULT_ORIGIN)
            )
            if k % 50 == 7:
                srv.leak = not srv.leak  # the probe changed: its NAMED_VALUE_INT goes before HIL_SENSOR
            if last is None or last[1] != srv.leak or frame.t_us - last[0] >= LEAK_PERIOD_US:
                want += ref.encode(leak_msg(frame.t_us, srv.leak))
                last = (frame.t_us, srv.leak)
            want += ref.encode(hil_sensor_msg(frame.t_us, frame.imu, frame.pressure, True, srv.pressure_spec))
            assert srv.send_frame(frame, truth)
            got = b""
            while len(got) < len(want):
                got += cli.recv(65536)
            assert got == want, f"tick {k}"
            sent += 1
        assert sent == 400
    finally:
        cli.close()
        srv.close()


def test_geodetic_scales_give_to_geodetic_bit_for_bit():
    """_put_tick's geodetic conversion (the origin's divisors kept, _geodetic_scales) is to_geodetic's."""
    rng = np.random.default_rng(33)
    for origin in (
        DEFAULT_ORIGIN,
        GeoOrigin(-33.9, 151.2, 12.5),
        GeoOrigin(0.0, -179.9),
        GeoOrigin(89.9, 0.1),
    ):
        rm, k = _geodetic_scales(origin)
        for j in range(2000):
            n, e, d = (float(x) for x in edge_vector(rng, 3, 500, j % 4 == 3, _EDGES))
            want = origin.to_geodetic(n, e, d)
            got = (
                origin.lat_deg + math.degrees(n / rm),
                origin.lon_deg + math.degrees(e / k),
                origin.alt_m - d,
            )
            assert np.array_equal(np.array(got), np.array(want), equal_nan=True), (origin, n, e, d)
            assert [math.copysign(1, x) for x in got] == [math.copysign(1, x) for x in want]
