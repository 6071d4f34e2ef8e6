"""The wire-order builders of ODOMETRY, HIL_STATE_QUATERNION and SCALED_PRESSURE and HilServer's one-call
framing of them (``_put_wire``) against the plain constructor-order builders they replace (kept here as the
oracles): equal values bit for bit, and the server's bytes equal pymavlink's encoding of the oracle's
message, on random and edge values (NaN, inf, -0.0, values beyond the int16 / float32 ranges)."""

from __future__ import annotations

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import parse_endpoint
from common.geo import DEFAULT_ORIGIN, GeoOrigin
from tests.vehicle_sim.faces._edge_values import EDGES, edge_vector
from vehicle_sim.faces.px4_hil import _ODOMETRY_PLAN as _ODO_PLAN
from vehicle_sim.faces.px4_hil import (
    _PRESSURE_PLAN,
    _TRUTH_PLAN,
    HilServer,
    _i16,
    _odometry_args_of,
    _truth_args_of,
    hil_state_quaternion_args,
    hil_state_quaternion_wire,
    odometry_args,
    odometry_wire,
    scaled_pressure_args,
)
from vehicle_sim.sensors.navfix import NavFixSample
from vehicle_sim.sensors.pressure import G_STANDARD, PressureSample, PressureSpec
from vehicle_sim.sensors.truth import Truth

_F = mavlink2


# ------------------------------------------------------------------------------------------ the oracles
def _plain_upper_tri_diag(diag: np.ndarray) -> list[float]:
    out = [0.0] * 21
    idx = 0
    for r in range(6):
        for c in range(r, 6):
            if r == c:
                out[idx] = float(diag[r])
            idx += 1
    return out


def plain_odometry_args(fix: NavFixSample) -> tuple:
    """The constructor-order ODOMETRY builder the wire-order one replaced."""
    pos_var = np.concatenate([fix.position_std**2, np.full(3, fix.attitude_std**2)])
    vel_var = np.concatenate([np.full(3, fix.velocity_std**2), np.full(3, fix.rate_std**2)])
    p, v, w = fix.position_ned, fix.velocity_body, fix.rates_body
    return (
        round(fix.t_s * 1e6),
        _F.MAV_FRAME_LOCAL_NED,
        _F.MAV_FRAME_BODY_FRD,
        float(p[0]),
        float(p[1]),
        float(p[2]),
        [float(x) for x in fix.q_wxyz],
        float(v[0]),
        float(v[1]),
        float(v[2]),
        float(w[0]),
        float(w[1]),
        float(w[2]),
        _plain_upper_tri_diag(pos_var),
        _plain_upper_tri_diag(vel_var),
        0,
        _F.MAV_ESTIMATOR_TYPE_VISION,
        100,
    )


def _plain_floats(x) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) and x.dtype == np.float64 else [float(v) for v in x]


def plain_hil_state_quaternion_args(truth: Truth, origin: GeoOrigin, g: float = G_STANDARD) -> tuple:
    """The constructor-order HIL_STATE_QUATERNION builder the wire-order one replaced."""
    n, e, d = (float(x) for x in truth.p_ned)
    lat, lon, alt = origin.to_geodetic(n, e, d)
    v = _plain_floats(truth.v_ned)
    fx, fy, fz = _plain_floats(truth.specific_force_body)
    wx, wy, wz = _plain_floats(truth.nu[3:6])
    return (
        round(truth.t_s * 1e6),
        _plain_floats(truth.q_wxyz),
        wx,
        wy,
        wz,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000.0),
        _i16(v[0] * 100.0),
        _i16(v[1] * 100.0),
        _i16(v[2] * 100.0),
        0,
        0,
        _i16(fx / g * 1000.0),
        _i16(fy / g * 1000.0),
        _i16(fz / g * 1000.0),
    )


# ------------------------------------------------------------------------------------------ helpers
def _bits(x):
    """A value as comparable bits: floats by their IEEE 754 bytes (NaN, -0.0), ints as they are, lists
    element by element."""
    if isinstance(x, list | tuple):
        return [type(x).__name__, *(_bits(v) for v in x)]
    if isinstance(x, float):
        return ("f", struct.pack("<d", x))
    return (type(x).__name__, x)


_EDGES = EDGES
_vec = edge_vector


def _truths(rng, count: int):
    for k in range(count):
        edges = k % 3 == 2
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q)
        if edges and k % 2:
            q = _vec(rng, 4, 1.0, True)
        yield Truth(k * 0.02 + rng.random(), _vec(rng, 3, 80, edges), q, _vec(rng, 6, 2, edges),
                    _vec(rng, 3, 20, edges))  # fmt: skip


def _fixes(rng, count: int):
    for k in range(count):
        edges = k % 3 == 2
        q = rng.normal(size=4)
        yield NavFixSample(
            k * 0.1 + rng.random(),
            _vec(rng, 3, 50, edges),
            _vec(rng, 3, 1, edges),
            q / np.linalg.norm(q),
            _vec(rng, 3, 0.5, edges),
            np.abs(_vec(rng, 3, 0.2, edges)),
            abs(float(rng.normal(0, 0.05))) if not edges else _EDGES[k % len(_EDGES)],
            abs(float(rng.normal(0, 0.01))),
            float(np.float64(rng.random())),
        )


# ------------------------------------------------------------------------------------------ the tests
def test_odometry_builders_equal_the_plain_builder_bit_for_bit():
    rng = np.random.default_rng(11)
    for fix in _fixes(rng, 400):
        want = plain_odometry_args(fix)
        assert _bits(odometry_args(fix)) == _bits(want)
        assert _bits(_odometry_args_of(odometry_wire(fix))) == _bits(want)


def test_hil_state_quaternion_builders_equal_the_plain_builder_bit_for_bit():
    rng = np.random.default_rng(12)
    origin = GeoOrigin(-33.9, 151.2, 3.0)
    for k, truth in enumerate(_truths(rng, 600)):
        o = DEFAULT_ORIGIN if k % 2 else origin
        g = G_STANDARD if k % 3 else 9.81
        try:
            want = plain_hil_state_quaternion_args(truth, o, g)
        except (ValueError, OverflowError) as exc:  # round() of NaN / inf: the same error both ways
            try:
                hil_state_quaternion_args(truth, o, g)
            except type(exc):
                continue
            raise AssertionError("the plain builder raised, the wire one did not") from exc
        assert _bits(hil_state_quaternion_args(truth, o, g)) == _bits(want)


def test_the_servers_frames_equal_pymavlink_of_the_plain_builders():
    """HilServer._put_wire (one compiled call; pymavlink for what it cannot frame, e.g. a float beyond
    float32) writes the bytes pymavlink writes for the oracle's message, or raises as pymavlink does."""
    srv = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec())
    ref = MavCodec(1, 51)
    rng = np.random.default_rng(13)
    framed = {"ODOMETRY": 0, "HIL_STATE_QUATERNION": 0, "SCALED_PRESSURE": 0}

    def check(name, cls, plan, wire, args_of, want_args):
        try:
            want = ref.encode(cls(*want_args))
        except Exception as exc:  # pymavlink's own refusal (struct.error), whatever it is
            try:
                srv._put_wire(plan, wire, args_of)
            except type(exc):
                return
            raise AssertionError(f"{name}: pymavlink refused, the server framed it") from exc
        srv._put_wire(plan, wire, args_of)
        assert srv._buf[: srv._pos].tobytes() == want, name
        srv._pos = srv._held_count = 0
        framed[name] += 1

    try:
        for fix in _fixes(rng, 300):
            check("ODOMETRY", _F.MAVLink_odometry_message, _ODO_PLAN, odometry_wire(fix), _odometry_args_of,
                  plain_odometry_args(fix))  # fmt: skip
        for truth in _truths(rng, 300):
            try:
                want_args = plain_hil_state_quaternion_args(truth, DEFAULT_ORIGIN)
            except (ValueError, OverflowError):
                continue
            wire = hil_state_quaternion_wire(truth, DEFAULT_ORIGIN)
            check("HIL_STATE_QUATERNION", _F.MAVLink_hil_state_quaternion_message, _TRUTH_PLAN, wire,
                  _truth_args_of, want_args)  # fmt: skip
        for k in range(300):
            p = PressureSample(k * 0.02, float(_vec(rng, 1, 2e5, k % 3 == 2)[0]) + 1e5, rng.normal(10, 40))
            try:
                args = scaled_pressure_args(p)
            except (ValueError, OverflowError):
                continue
            check("SCALED_PRESSURE", _F.MAVLink_scaled_pressure_message, _PRESSURE_PLAN, list(args), tuple,
                  args)  # fmt: skip
    finally:
        srv.close()
    assert min(framed.values()) > 100, framed  # most of them framed, not all refused


def _plain_i16(x: float) -> int:
    return int(max(-32768, min(32767, round(x))))


def test_i16_equals_the_plain_clamp():
    rng = np.random.default_rng(14)
    values = [*rng.normal(0, 3e4, 2000), *rng.uniform(-40000, 40000, 2000), 32767.5, 32766.5, -32768.5,
              -32767.5, 0.5, -0.5, -0.0, 1e300, -1e300, 32767.0, -32768.0, 32768.0, -32769.0]  # fmt: skip
    for x in values:
        got, want = _i16(float(x)), _plain_i16(float(x))
        assert got == want and type(got) is type(want), x
    for bad in (math.nan, math.inf, -math.inf):  # round() refuses them both ways
        for f in (_i16, _plain_i16):
            try:
                f(bad)
            except (ValueError, OverflowError) as exc:
                kind = type(exc)
            else:
                raise AssertionError("round() of a non-finite value did not raise")
            assert kind is (ValueError if math.isnan(bad) else OverflowError)
