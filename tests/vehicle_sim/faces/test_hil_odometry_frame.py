"""HilServer's one-call ODOMETRY framing (px4_hil.odometry_frame through ``_put_odometry``) against the
framing it replaces, kept here as the oracle (``_put_wire`` of ``odometry_wire``): the same bytes and frame
count, or the same exception, on random and edge values (NaN, inf, -0.0, halves of a microsecond, values
beyond float32), a non-finite or negative time, vectors of other lengths, and vectors of other types than the
kernel's one signature (read-only, float32, lists), which go the general way."""

from __future__ import annotations

import math

import numpy as np

from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import parse_endpoint
from bridge.mavlink.hil_frames import PLANS
from tests.vehicle_sim.faces._edge_values import EDGES, edge_vector
from vehicle_sim.faces.px4_hil import (
    _ODOMETRY_PLAN,
    HilServer,
    _odometry_args_of,
    odometry_frame,
    odometry_msg,
    odometry_wire,
)
from vehicle_sim.sensors.navfix import NavFixSample

_EDGES = (*EDGES, 0.125, -0.375, 1e12)


def _fix(rng, k: int) -> NavFixSample:
    """A navigation fix; every third with edge values, some with odd times, lengths and types."""
    edges = k % 3 == 2
    t = 0.02 * (k + 1)
    if k % 13 == 4:
        t = (k + 0.5) * 1e-6  # a half microsecond: round() to even
    elif k % 29 == 6:
        t = (math.nan, math.inf, -0.01, 1e13)[k % 4]
    q = rng.normal(size=4)
    q = q / np.linalg.norm(q)
    vecs = [edge_vector(rng, 3, 50, edges, _EDGES), edge_vector(rng, 3, 2, edges, _EDGES), q]
    vecs += [edge_vector(rng, 3, 1, edges, _EDGES), np.abs(edge_vector(rng, 3, 0.1, edges, _EDGES))]
    if k % 17 == 8:  # a vector of another length (position of 4: odometry_wire takes its first 3)
        j = k % 5
        vecs[j] = np.append(vecs[j], 0.5) if j != 1 else vecs[j][:2]
    if k % 19 == 9:  # another type than the kernel's: read-only, float32, a list
        j, kind = k % 5, k % 3
        if kind == 0:
            vecs[j].setflags(write=False)
        elif kind == 1:
            vecs[j] = vecs[j].astype(np.float32)
        else:
            vecs[j] = vecs[j].tolist()
    stds = [float(x) for x in np.abs(edge_vector(rng, 3, 0.05, edges, _EDGES))]
    return NavFixSample(t, vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], *stds)


def _outcome(srv: HilServer, f, fix):
    """What ``f(fix)`` frames into srv's empty buffer: (bytes, frames counted, None) or the exception."""
    srv._pos = srv._held_count = 0
    try:
        f(fix)
    except (
        Exception
    ) as exc:  # the plain builder's refusals (round() of NaN, pymavlink's struct.error), as they are
        return None, None, type(exc)
    return srv._buf[: srv._pos].tobytes(), srv._held_count, None


def test_odometry_frame_equals_the_plain_framing_bit_for_bit():
    a = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8)
    b = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8)
    rng = np.random.default_rng(41)
    ok = failed = 0
    try:
        for k in range(3000):
            fix = _fix(rng, k)
            want = _outcome(
                a, lambda f: a._put_wire(_ODOMETRY_PLAN, odometry_wire(f), _odometry_args_of), fix
            )
            got = _outcome(b, b._put_odometry, fix)
            assert got == want, f"fix {k}"
            ok += want[2] is None
            failed += want[2] is not None
    finally:
        a.close()
        b.close()
    assert ok > 2000 and failed > 100, (ok, failed)  # both outcomes met


def test_odometry_frame_reads_as_pymavlink_of_odometry_msg():
    """A plain fix's compiled frame is pymavlink's encoding of odometry_msg (not only the old framing's)."""
    srv = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8)
    ref = MavCodec(1, 51)
    rng = np.random.default_rng(42)
    try:
        for k in range(0, 600, 3):  # no edges
            fix = _fix(rng, k)
            if k % 29 == 6 or k % 17 == 8 or k % 19 == 9:  # (odd times, lengths, types: the test above)
                continue
            got, n, exc = _outcome(srv, srv._put_odometry, fix)
            assert exc is None and n == 1
            assert got == ref.encode(odometry_msg(fix)), f"fix {k}"
            # the compiled call framed it (not the general way)
            seq, sysid, compid = srv._codec.header
            a, v, r = fix.attitude_std**2, fix.velocity_std**2, fix.rate_std**2
            end = odometry_frame(
                np.zeros(300, np.uint8), 0, PLANS, seq, sysid, compid, fix.t_s, fix.position_ned, fix.q_wxyz,
                fix.velocity_body, fix.rates_body, fix.position_std, a, v, r,
            )  # fmt: skip
            assert end == len(got), f"fix {k}"
    finally:
        srv.close()
