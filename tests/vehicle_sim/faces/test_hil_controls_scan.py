"""The HIL server's inbound fast path: a read of whole HIL_ACTUATOR_CONTROLS frames checked and clipped in one
compiled call (px4_hil.scan_controls) gives what the plain path gives (the oracle below, the server's code
before it: codec.decode_frames then the plain-Python check validate_controls made, kept here as _rule), bit
for bit, on random and edge inputs; over a real TCP link the server takes a read with other messages or a
split frame the plain way."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import parse_endpoint
from bridge.mavlink.hil_frames import PLANS
from vehicle_sim.faces import px4_hil
from vehicle_sim.faces.px4_hil import MAX_CONTROLS, HilServer, scan_controls


def _rule(controls, n: int) -> tuple[np.ndarray | None, str]:
    """validate_controls' checks as plain Python (the oracle of px4_hil.controls_verdict): all 16 channels
    finite, the first n within 1 + CONTROL_TOLERANCE, clipped to [-1, 1] with -0.0 kept."""
    vals = np.asarray(controls, dtype=np.float64).tolist()
    if len(vals) != MAX_CONTROLS or not all(map(math.isfinite, vals)):
        return None, "non-finite"
    limit = 1.0 + px4_hil.CONTROL_TOLERANCE
    head = vals[:n]
    if head and (max(head) > limit or min(head) < -limit):
        return None, "out-of-range"
    return np.array([-1.0 if x < -1.0 else 1.0 if x > 1.0 else x for x in head]), ""


_TX = MavCodec(7, 1)


def _frame(t: int, controls, flags: int, mode: int) -> bytes:
    return _TX.encode(mavlink2.MAVLink_hil_actuator_controls_message(t, list(controls), mode, flags))


def _plain(data: bytes, n: int) -> tuple[list, list[str], int]:
    """The oracle: (accepted (time_usec, controls bytes, flags, mode), rejection reasons, messages counted)
    of one read by a fresh codec, as HilServer.poll computed them before the fast path."""
    codec = MavCodec()
    frames, others = codec.decode_frames(data, px4_hil._CONTROLS_ONLY)
    assert others == []
    vals, words = frames.vals, frames.word1 if frames.plans else ()
    ok, why_all = [], []
    for k, t_us in enumerate(frames.time_usec):
        row = vals[k]
        c, why = _rule(row[px4_hil._CONTROLS_COLS], n)
        if c is None:
            why_all.append(why)
        else:
            ok.append((int(t_us), c.tobytes(), int(words[k]), int(row[px4_hil._MODE_COL]), c.shape))
    return ok, why_all, codec.counters.messages


def _fast(data: bytes, n: int) -> tuple[list, list[str], int]:
    used, meta, ctl = scan_controls(
        np.frombuffer(data, np.uint8), PLANS, px4_hil._CONTROLS_ONLY, px4_hil._MODE_COL,
        px4_hil._CONTROLS_COLS.start, n, px4_hil._LIMIT,
    )  # fmt: skip
    assert used == len(data)
    ok, why_all = [], []
    for k, (verdict, t, flags, mode) in enumerate(meta.view(np.uint64).tolist()):
        if verdict:
            why_all.append(px4_hil._VERDICTS[verdict])
        else:
            ok.append((t, ctl[k].tobytes(), flags, mode, ctl[k].shape))
    return ok, why_all, meta.shape[0]


_EDGE = [0.0, -0.0, 1.0, -1.0, 1.0 + 1e-7, -1.0 - 1e-7, 1.0 + 1e-6, 1.0 + 2e-6, -1.0 - 2e-6, 0.3,
         float("nan"), float("inf"), -float("inf"), 1e30, -5e-324]  # fmt: skip


def _pick(rng, values: list):
    """One of ``values`` as it is (rng.choice would make the list a float64 array: 2**64 - 1 inexact)."""
    return values[int(rng.integers(len(values)))]


def _random_controls(rng) -> list[float]:
    c = rng.uniform(-1.0, 1.0, 16).astype(np.float32).astype(float).tolist()
    for _ in range(rng.integers(0, 3)):
        c[rng.integers(0, 16)] = _pick(rng, _EDGE)
    return c


@pytest.mark.parametrize("n", [0, 1, 4, 8, 16, 20])
def test_scan_controls_equals_decode_then_validate_on_random_and_edge_reads(n):
    """Reads of 1..6 frames (controls uniform in [-1, 1] with edge values put in: +-0, +-1, just inside and
    beyond the tolerance, NaN, +-inf; times and flags over 64 bits; every mode byte): the same controls
    accepted (values bit for bit, shapes), the same rejections in order, the same messages counted."""
    rng = np.random.default_rng(n + 100)
    seen = set()
    for _ in range(150):
        frames = []
        for _ in range(rng.integers(1, 7)):
            t = _pick(rng, [0, 1, 4000, (1 << 63) - 1, (1 << 64) - 1, int(rng.integers(0, 1 << 62))])
            flags = _pick(rng, [0, 1, 3, (1 << 64) - 1, int(rng.integers(0, 1 << 63))])
            frames.append(_frame(t, _random_controls(rng), flags, int(rng.integers(0, 256))))
        data = b"".join(frames)
        want = _plain(data, n)
        assert _fast(data, n) == want
        seen.update(want[1])
        seen.update("ok" for _ in want[0][:1])
    # every verdict was met (no channel is range-checked with n = 0)
    assert seen == {"ok", "non-finite"} | ({"out-of-range"} if n else set())


def test_server_poll_over_tcp_fast_and_plain_reads_agree():
    """A real HilServer on TCP, a client socket: a read of controls frames only (the compiled path), one
    with a HEARTBEAT among them and one frame split over two reads (the plain path) give the controls and
    the counters the oracle gives."""
    server = HilServer(parse_endpoint("tcpin:127.0.0.1:0"), 8)
    host, port = server.address
    client = socket.create_connection((host, port), timeout=2.0)
    try:
        deadline = time.monotonic() + 2.0
        while not server.connected and time.monotonic() < deadline:
            server.poll(0.05)
        rng = np.random.default_rng(3)
        reads = [b"".join(_frame(4000 * k, rng.uniform(-1, 1, 16).tolist(), 1, 0) for k in range(1, 4))]
        hb = _TX.encode(mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 0, 3))
        reads.append(_frame(16000, [0.1] * 16, 3, 0) + hb + _frame(20000, [0.2] * 16, 3, 0))
        split = _frame(24000, [0.4] * 16, 1, 0)
        reads += [split[:20], split[20:]]
        got = []
        for data in reads:
            client.sendall(data)
            deadline, ctls = time.monotonic() + 2.0, []
            while not ctls and time.monotonic() < deadline and data is not split[:20]:
                ctls, _new = server.poll(0.05)
            if data is split[:20]:
                time.sleep(0.05)
                ctls, _new = server.poll(0.05)
            got += [(c.time_usec, c.controls.tobytes(), c.flags, c.mode) for c in ctls]
        want = []
        for data in (reads[0], _frame(16000, [0.1] * 16, 3, 0) + _frame(20000, [0.2] * 16, 3, 0), split):
            want += [w[:4] for w in _plain(data, 8)[0]]
        assert got == want and len(want) == 6
        c = server.counters
        assert c.accepted_controls == 6 and server.rejections == {} and c.heartbeats == 1
        assert c.bad_frames == 0 and c.bad_bytes == 0
    finally:
        client.close()
        server.close()
