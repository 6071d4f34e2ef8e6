"""Hostile input on the HIL link (issue 9), both directions, seeded and time-bounded:

- a fuzzing client against the simulator's HIL TCP server: garbage streams, mutated MAVLink, hostile
  HIL_ACTUATOR_CONTROLS (NaN, +-1e38, wrong lockstep flags, huge times), abrupt resets, a client that never
  reads; the simulator keeps stepping and serves a well-behaved client afterwards;
- a fuzzing fake simulator against the autopilot's HIL client: a valid 250 Hz sensor stream laced with
  garbage, mutated frames, NaN/inf/absurd HIL_SENSOR, ODOMETRY and HIL_GPS fields, time jumps and a dropped
  connection;
  the autopilot keeps its loop rate, answers the GCS, only ever sends finite commands in [-1, 1] and its
  estimate stays finite.

Seed: HIL_FUZZ_SEED (printed); budget per direction: HIL_FUZZ_BUDGET_S (default 8 s).
"""

from __future__ import annotations

import math
import random
import select
import socket
import struct
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as C

from tests.integration._fuzz import MavlinkFuzzer
from tests.integration._probes import ProbeGcs, loop_rate, rate_between, read_stats, sim_time
from tests.integration.test_fuzz import BUDGET_S, MIN_RATE_FRACTION, RATE_HZ, fuzz_seed, sim_counter

pytestmark = [pytest.mark.integration, pytest.mark.reliability]

HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0)


def hostile_controls(rng: random.Random, enc) -> bytes:
    """A HIL_ACTUATOR_CONTROLS with NaN / huge / random controls, random flags and time."""
    ctl = [rng.choice(HOSTILE_FLOATS) if rng.random() < 0.3 else rng.uniform(-3, 3) for _ in range(16)]
    t = rng.choice((0, 2**64 - 1, rng.getrandbits(63)))
    return bytes(
        C.MAVLink_hil_actuator_controls_message(t, ctl, rng.getrandbits(8), rng.getrandbits(64)).pack(enc)
    )


def test_sim_hil_server_fuzz(spawn, free_tcp_port, reliability):
    """Fuzzing clients against vehicle_sim's HIL TCP server, then a well-behaved client."""
    seed = fuzz_seed()
    rng = random.Random(seed)
    fz = MavlinkFuzzer(seed, src_system=1, target_system=1)
    sim = spawn(
        "-m",
        "vehicle_sim",
        "--hil",
        f"tcp:{free_tcp_port}",
        "--bus",
        "none",
        "--status-every",
        "0.5",
        name="vehicle-sim",
    )
    sim.wait_for("READY", timeout=60)
    sim.wait_for("status t=", timeout=10)
    addr = ("127.0.0.1", free_tcp_port)
    t_sim0, wall0 = sim_time(sim.lines), time.monotonic()
    sent = connections = resets = stalls = 0
    t_end = time.monotonic() + BUDGET_S
    while time.monotonic() < t_end:
        s = socket.create_connection(addr, timeout=2.0)
        connections += 1
        style = rng.random()
        t_conn = time.monotonic() + rng.uniform(0.2, 1.5)
        try:
            while time.monotonic() < min(t_conn, t_end):
                pkt = hostile_controls(rng, fz.enc2) if rng.random() < 0.3 else fz.next()
                if rng.random() < 0.2:  # drip a packet byte by byte (half frames across reads)
                    for i in range(0, len(pkt), 3):
                        s.sendall(pkt[i : i + 3])
                else:
                    s.sendall(pkt)
                sent += 1
                if style < 0.8:  # most clients read what the simulator sends; some never do
                    while select.select([s], [], [], 0)[0]:
                        if not s.recv(65536):
                            break
                elif style >= 0.8:
                    stalls += 1 if sent % 500 == 0 else 0
                time.sleep(0.0005)
        except OSError:
            pass  # the simulator dropped us (a client that stopped reading): expected
        if rng.random() < 0.5:  # abortive close: RST instead of FIN
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            resets += 1
        s.close()
    t_sim1, wall1 = sim_time(sim.lines), time.monotonic()
    bad_bytes = sim_counter(sim.lines, "bad_mavlink_bytes")
    rejected = sim_counter(sim.lines, "rejected_controls")
    ok_before = sim_counter(sim.lines, "controls_ok")
    # a well-behaved client afterwards: gets HIL_SENSOR and its valid controls are taken
    from pymavlink import mavutil

    good = mavutil.mavlink_connection(f"tcp:127.0.0.1:{free_tcp_port}", source_system=1, dialect="common")
    try:
        got = 0
        deadline = time.monotonic() + 15
        while got < 20 and time.monotonic() < deadline:
            m = good.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.5)
            if m is not None:
                got += 1
                good.mav.hil_actuator_controls_send(m.time_usec, [0.1] * 8 + [0.0] * 8, 0, 0)
        time.sleep(1.2)
        ok_after = sim_counter(sim.lines, "controls_ok")
    finally:
        good.close()
    rtf = (t_sim1 - t_sim0) / (wall1 - wall0)
    print(f"sim HIL fuzz: {sent} packets over {connections} connections ({resets} resets); sim rtf {rtf:.2f}")
    print(f"bad bytes {bad_bytes}, rejected controls {rejected}, controls ok {ok_before} -> {ok_after}")
    assert sim.alive(), "vehicle_sim exited under HIL fuzzing"
    assert t_sim1 - t_sim0 > 0.5 * BUDGET_S, f"the simulator stopped stepping (sim t {t_sim0} -> {t_sim1})"
    assert bad_bytes > 0 and rejected > 0
    assert got >= 20, "a well-behaved client got no HIL_SENSOR stream after the fuzz"
    assert ok_after > ok_before, "the simulator did not take valid controls after the fuzz"
    reliability.record(
        "HIL link (sim side)",
        f"{sent} hostile packets over {connections} TCP connections in {BUDGET_S:g} s: garbage, mutated "
        "MAVLink, byte-wise drips, HIL_ACTUATOR_CONTROLS with NaN/+-1e38/random flags, RST closes, clients "
        f"that never read (seed {seed})",
        "simulator keeps stepping, rejects and counts bad controls, serves a good client afterwards",
        f"sim real-time factor {rtf:.2f} during the fuzz; {bad_bytes} bad bytes and {rejected} rejected "
        f"controls counted; afterwards a pymavlink client got {got} HIL_SENSOR and {ok_after - ok_before} "
        "controls accepted",
    )


# --------------------------------------------------------------------------------------------- fake simulator
class FakeSim(threading.Thread):
    """A hostile simulator: listens on a TCP port, streams valid HIL_SENSOR/ODOMETRY (250 Hz / 10 Hz) to the
    autopilot laced with fuzz, drops the connection once midway, and checks every HIL_ACTUATOR_CONTROLS."""

    def __init__(self, port: int, seed: int, duration_s: float) -> None:
        super().__init__(daemon=True)
        self.rng = random.Random(seed)
        self.fz = MavlinkFuzzer(seed, src_system=1, target_system=1)
        self.enc = C.MAVLink(None, 1, 51)
        self.rx = C.MAVLink(None)
        self.rx.robust_parsing = True
        self.duration_s = duration_s
        self.listener = socket.socket()
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", port))
        self.listener.listen(2)
        self.fuzzing = threading.Event()
        self.stop_flag = threading.Event()
        self.controls = 0
        self.bad_controls: list = []
        self.hostile = 0
        self.connections = 0
        self.t_us = 0

    def _sensor(self, hostile: bool) -> bytes:
        r = self.rng
        acc, gyro, mag = [0.0, 0.0, -9.81], [0.0, 0.0, 0.0], [0.2, 0.0, 0.4]
        p_hpa, bits = 1013.25 + 97.77, 0x1FFF  # 1 m deep (rho 997 kg/m^3)
        t = self.t_us
        if hostile:
            k = r.randrange(5)
            vals = acc + gyro + mag
            if k == 0:
                vals[r.randrange(9)] = r.choice(HOSTILE_FLOATS)
                acc, gyro, mag = vals[:3], vals[3:6], vals[6:]
            elif k == 1:
                p_hpa = r.choice((*HOSTILE_FLOATS, -5.0))
            elif k == 2:
                t = r.choice((0, 2**63, max(0, t - 10_000_000)))  # time jumps back / far ahead
            elif k == 3:
                bits = r.getrandbits(32)
            else:
                acc = [r.uniform(-1e6, 1e6) for _ in range(3)]
        m = C.MAVLink_hil_sensor_message(t, *acc, *gyro, *mag, p_hpa, 0.0, -1.0, 15.0, bits, 0)
        return bytes(m.pack(self.enc))

    def _odometry(self, hostile: bool) -> bytes:
        r = self.rng
        pos, q = [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]
        if hostile:
            pos[r.randrange(3)] = r.choice(HOSTILE_FLOATS)
            if r.random() < 0.5:
                q = [r.choice(HOSTILE_FLOATS) for _ in range(4)]
        m = C.MAVLink_odometry_message(
            self.t_us, 1, 12, *pos, q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.01] * 21, [0.01] * 21, 0, 3, 100
        )
        return bytes(m.pack(self.enc))

    def _gps(self) -> bytes:
        r = self.rng
        m = C.MAVLink_hil_gps_message(
            self.t_us,
            3,
            r.getrandbits(31) - 2**30,
            r.getrandbits(31) - 2**30,
            r.getrandbits(31) - 2**30,
            100,
            100,
            0,
            0,
            0,
            0,
            0,
            10,
            0,
            0,
        )
        return bytes(m.pack(self.enc))

    def _read(self, conn: socket.socket) -> None:
        while select.select([conn], [], [], 0)[0]:
            data = conn.recv(65536)
            if not data:
                raise ConnectionError("autopilot closed the HIL link")
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    self.controls += 1
                    c = list(m.controls)
                    if not all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in c):
                        self.bad_controls.append(c)

    def run(self) -> None:
        period = 0.004
        dropped = False
        while not self.stop_flag.is_set():
            self.listener.settimeout(1.0)
            try:
                conn, _ = self.listener.accept()
            except OSError:
                continue
            self.connections += 1
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            next_t = time.monotonic()
            try:
                while not self.stop_flag.is_set():
                    fuzz = self.fuzzing.is_set()
                    out = []
                    step = self.t_us // 4000
                    if step % 25 == 0:
                        out.append(self._odometry(fuzz and self.rng.random() < 0.5))
                    hostile = fuzz and self.rng.random() < 0.3
                    out.append(self._sensor(hostile))
                    if fuzz:
                        for _ in range(self.rng.randint(0, 3)):
                            r = self.rng.random()
                            out.append(self.fz.next() if r < 0.8 else self._gps())
                        self.hostile += len(out) - 1 + int(hostile)
                    conn.sendall(b"".join(out))
                    self.t_us += 4000
                    self._read(conn)
                    if fuzz and not dropped and self.hostile > 2000:  # drop the link once, mid-fuzz
                        dropped = True
                        conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                        break
                    next_t += period
                    time.sleep(max(0.0, next_t - time.monotonic()))
            except OSError:
                pass
            conn.close()
        self.listener.close()


@pytest.mark.slow  # ~18 s of fuzzed HIL stream
def test_autopilot_hil_client_fuzz(spawn, free_tcp_port, free_udp_ports, tmp_path, reliability):
    """The autopilot against a fake simulator that laces a valid sensor stream with hostile input."""
    seed = fuzz_seed()
    gcs_port, out_port = free_udp_ports(2)
    stats = tmp_path / "ap-stats.json"
    fake = FakeSim(free_tcp_port, seed, BUDGET_S)
    fake.start()
    ap = spawn(
        "-m",
        "autopilot",
        "--hil",
        f"tcp:127.0.0.1:{free_tcp_port}",
        "--bus",
        "none",
        "--output",
        "mavlink",
        "--rate",
        str(RATE_HZ),
        "--params",
        str(tmp_path / "params.json"),
        "--stats-file",
        str(stats),
        "--gcs",
        f"udpin:127.0.0.1:{gcs_port}",
        "--gcs",
        f"udpout:127.0.0.1:{out_port}",
        "--status-every",
        "1",
        name="autopilot",
    )
    gcs = ProbeGcs(gcs_port)
    try:
        ap.wait_for("READY", timeout=60)
        gcs.alive(timeout=15.0)
        base_rate, _, _ = loop_rate(stats, 2.0)
        a = read_stats(stats)
        fake.fuzzing.set()
        probes = 0
        t_end = time.monotonic() + BUDGET_S
        while time.monotonic() < t_end:
            gcs.alive(timeout=10.0)
            probes += 1
            assert ap.alive(), "the autopilot exited under HIL fuzzing"
        fake.fuzzing.clear()
        b = read_stats(stats)
        time.sleep(1.0)  # clean stream again: the estimate must come back finite
        after = gcs.alive(timeout=10.0)
        end_rate, _, _ = loop_rate(stats, 2.0)
        lp = gcs.latest("LOCAL_POSITION_NED")
        att = gcs.latest("ATTITUDE")
        c = read_stats(stats)
    finally:
        gcs.close()
        fake.stop_flag.set()
    rate = rate_between(a, b)
    bad = (b["hil_bad_bytes"] - a["hil_bad_bytes"]) + (b["hil_bad_values"] - a["hil_bad_values"])
    est = [lp.x, lp.y, lp.z, att.roll, att.pitch, att.yaw]
    print(
        f"autopilot HIL fuzz: {fake.hostile} hostile packets, {fake.controls} controls, "
        f"bad {fake.bad_controls[:3]}"
    )
    print(f"loop {rate:.1f} Hz (idle {base_rate:.1f}, after {end_rate:.1f}); bad in {bad}; est {est}; {c}")
    assert ap.alive()
    assert not fake.bad_controls, (
        f"the autopilot sent non-finite or out-of-range controls: {fake.bad_controls[:3]}"
    )
    assert fake.controls > 100
    assert bad > 0, "no hostile HIL input was counted"
    assert c["hil_reconnects"] >= 1 and fake.connections >= 2, (
        "the autopilot did not reconnect after the drop"
    )
    assert all(math.isfinite(v) for v in est), f"the estimate is not finite after the fuzz: {est}"
    # the clean stream says (0, 0, 1) m: one second of it must bring the estimate back near there
    assert max(abs(lp.x), abs(lp.y), abs(lp.z - 1.0)) < 5.0, f"estimate poisoned by the fuzz: {est}"
    for r in (rate, end_rate):
        assert r >= MIN_RATE_FRACTION * min(base_rate, RATE_HZ), (
            f"loop rate {r:.1f} Hz (idle {base_rate:.1f})"
        )
    reliability.record(
        "HIL link (autopilot side)",
        f"fake simulator: 250 Hz sensor stream with {fake.hostile} hostile packets in {BUDGET_S:g} s ("
        "garbage, "
        "mutated MAVLink, HIL_SENSOR with NaN/inf/1e6 values, bad pressure, time jumps, random field bits, "
        f"ODOMETRY NaN position/quaternion, absurd HIL_GPS), one dropped connection (seed {seed})",
        f"loop keeps >= {MIN_RATE_FRACTION:.0%} of {RATE_HZ:g} Hz, GCS answers, commands finite in [-1, 1], "
        "reconnects, estimate back near the true pose afterwards",
        f"loop {rate:.1f} Hz (idle {base_rate:.1f}, after {end_rate:.1f}); {probes} GCS probes passed; "
        f"{fake.controls} HIL_ACTUATOR_CONTROLS all finite in [-1, 1]; {bad} bad bytes/values counted; "
        f"reconnected {c['hil_reconnects']}x; estimate ({lp.x:.2f}, {lp.y:.2f}, {lp.z:.2f}) m vs (0, 0, 1); "
        f"PING {after['ping_rtt_s'] * 1e3:.0f} ms",
    )
