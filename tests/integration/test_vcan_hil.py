"""A short HIL run with the thrusters on a real SocketCAN vcan0 (issue 7).

vehicle_sim and the autopilot run as two processes (the argv of hil.run.stack.StackConfig, started together
because each takes a minute to import in the VM), in lockstep so the slow Python of the vcan VM cannot
break the control loop; the simulator takes its thrust from CAN only (--actuators can). A pymavlink GCS
uploads a one-waypoint mission straight down to DEPTH_M below the start, arms and starts it, and waits for
MISSION_ITEM_REACHED plus HOLD_S sim seconds. Judged on the physics and on the wire, not on what the
autopilot believes:

- the simulator's truth log holds DEPTH_M (within TOL_M) from just after reaching until the end;
- the vertical thrusters produced thrust (truth thruster forces), so the depth is not the slow sinking of
  the slightly heavy hull (bluerov2-heavy: W - B = 0.98 N);
- the simulator counted a RawCommand per control step on the bus, took its thrust from CAN (src=can), and
  no lockstep wait for CAN timed out.

On vcan0 the run goes on with the bus's faults, in the middle of it (issue 17): `ip link set vcan0 down`
until the failsafe acted and FAULT_S sim s more, then up; then a root qdisc `pfifo limit 0` on vcan0
(every frame dropped by the kernel's queue: sends fail with the real ENOBUFS) likewise, then removed.
Each time the autopilot must stay up, its CAN failsafe act (STATUSTEXT "Failsafe: CAN bus down" / "...
frames refused (... No buffer space ...)", HEARTBEAT mode SURFACE) and clear when the bus is back, and
the counters show it (NAMED_VALUE_INT CAN_DOWN, CAN_ENOBUF; the autopilot's status line can_txerr; the
simulator's can_tx_refused). The depth is judged up to the first fault.

Parametrized over socketcan:vcan0 (marked vcan: skips without vcan0, fails inside the VM if it is unusable;
runs in the vcan VM of CI, `.ci/vcan-stage`) and an mcast bus (runs everywhere, ~4 s, so the test itself is
checked on every machine). The IMU runs at the 50 Hz control rate: one lockstep exchange per control step,
5x fewer than the default 250 Hz, because Python under TCG is 10-40x slower than on the host. Wall-clock
deadlines are generous; sim time is what the test measures.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import get_personality
from autopilot.types import Mode
from bridge.can import socketcan_available
from common.geo import DEFAULT_ORIGIN
from hil.run.process import ManagedProcess
from hil.run.stack import Stack, StackConfig
from tests.integration.clients import StatusTexts

pytestmark = [pytest.mark.integration, pytest.mark.can]

IN_VM = bool(os.environ.get("HIL_VCAN_VM"))
DEPTH_M = 0.5  # target depth below the surface (NED z, m)
TOL_M = 0.1  # |z - DEPTH_M| after reaching, m
HOLD_S = 1.5  # sim seconds to keep holding after the waypoint was reached
SETTLE_S = 0.5  # sim s after REACHED from which the truth must stay within TOL_M
VERTICAL = slice(4, 8)  # bluerov2-heavy thrusters 5..8 are the vertical ones (vehicle file)
# IMU at the control rate (see the module docstring): what is under test is the wire, not the IMU rate
SIM_RATES = ["--imu-rate", "50"]
REPLY_S = 60.0 if IN_VM else 20.0  # wall s for one answer of the autopilot (default of Gcs requests)
SPEED_FACTOR = 4.0  # lockstep at most 4x real time (vehicle-sim --speed-factor): see the test
ARMED_NEAR_SURFACE_M = 0.1  # truth depth when the autopilot armed: the step starts from the surface
WALL_S = 150.0 if IN_VM else 60.0  # wall-clock budget of the mission (generous; sim time is what counts)
FAULT_S = 0.5  # sim s each bus fault lasts once the failsafe acted (its clearing window is 0.5 s too)
# RawCommands the simulator waited for in vain: a frame sent just before `ip link set vcan0 down` that the
# simulator's socket never read (one per fault at most, both faults: 2; and the same at each return)
FAULT_WAIT_MISSES = 4
PX4 = get_personality("px4")


@pytest.fixture(params=[pytest.param("socketcan:vcan0", marks=pytest.mark.vcan), "mcast"])
def bus(request) -> str:
    if request.param == "mcast":
        return request.getfixturevalue("mcast_bus")
    ok, reason = socketcan_available(request.param.partition(":")[2])
    if not ok:
        if IN_VM:  # the VM always has vcan0: a skip there would hide a broken stage
            pytest.fail(f"inside the vcan VM but {request.param} is unusable: {reason}")
        pytest.skip(f"{reason}; run inside the VM: .ci/vcan-stage (see docs/vcan-vm.md)")
    return request.param


class Gcs:
    """A minimal pymavlink GCS (sysid 255) on the UDP port the autopilot sends to (udpout there).

    Requests are resent every RESEND_S until answered, as real GCSs do, so one datagram that a busy
    autopilot dropped cannot stall the test; `seen` counts what came from the vehicle (for failure text).
    """

    RESEND_S = 2.0

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )
        self.mav = self.conn.mav
        self._last_hb = 0.0
        self.seen: dict[str, int] = {}
        self.texts = StatusTexts()
        self.named: dict[str, int] = {}

    def recv(self, types: list[str], timeout: float):
        """Next message of one of `types` from system 1 within `timeout` wall s, else None."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            now = time.monotonic()
            if now - self._last_hb >= 0.5 and self.conn.target_system:  # once the vehicle spoke to us
                self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self._last_hb = now
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None or m.get_srcSystem() != 1:
                continue
            self.seen[m.get_type()] = self.seen.get(m.get_type(), 0) + 1
            if m.get_type() == "STATUSTEXT":
                self.texts.add(m)
            elif m.get_type() == "NAMED_VALUE_INT":
                self.named[m.name] = m.value
            if m.get_type() in types:
                return m
        return None

    def wait(self, types: list[str], timeout: float, cond=lambda m: True, what: str = "", resend=None):
        """First message of `types` satisfying cond within `timeout` wall s; resend() every RESEND_S."""
        deadline = time.monotonic() + timeout
        next_send = time.monotonic() + self.RESEND_S
        while (left := deadline - time.monotonic()) > 0:
            m = self.recv(types, min(left, max(next_send - time.monotonic(), 0.05)))
            if m is not None and cond(m):
                return m
            if resend is not None and time.monotonic() >= next_send:
                resend()
                next_send = time.monotonic() + self.RESEND_S
        raise AssertionError(
            f"no {what or '/'.join(types)} from the autopilot in {timeout:.0f} s; "
            f"received from it: {dict(sorted(self.seen.items()))}; sending to {self.conn.last_address}"
        )

    def wait_text(self, since: int, *parts: str) -> int:
        """Index of the first STATUSTEXT from `since` on that holds every one of `parts` (WALL_S at most)."""
        deadline = time.monotonic() + WALL_S
        while time.monotonic() < deadline:
            for i in range(since, len(self.texts)):
                if all(p in self.texts[i] for p in parts):
                    return i
            self.recv([], 0.2)
        raise AssertionError(f"no STATUSTEXT with {parts} in {WALL_S:.0f} s; texts {self.texts[since:]}")

    def command(self, cmd: int, *params: float, timeout: float = 0.0) -> int:
        """COMMAND_LONG to system 1 (resent with confirmation + 1 until acked); returns the ACK result."""
        p = [*params, *[0.0] * (7 - len(params))]
        confirmation = [0]

        def send() -> None:
            self.mav.command_long_send(1, 1, cmd, confirmation[0] % 256, *p)
            confirmation[0] += 1

        send()
        timeout = timeout or REPLY_S
        ack = self.wait(["COMMAND_ACK"], timeout, lambda m: m.command == cmd, f"COMMAND_ACK({cmd})", send)
        return ack.result

    def upload(self, items: list[tuple[float, float, float]], radius_m: float, timeout: float = 0.0) -> int:
        """Upload NAV_WAYPOINTs (lat deg, lon deg, relative alt m = -depth); returns the MISSION_ACK type."""

        def count() -> None:
            self.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)

        count()
        timeout = timeout or REPLY_S
        resend = count  # until the first request arrives; then the autopilot drives the retries
        while True:
            m = self.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout, resend=resend)
            resend = None
            if m.get_type() == "MISSION_ACK":
                return m.type
            lat, lon, alt = items[m.seq]
            self.mav.mission_item_int_send(
                1, 1, m.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                0, 1, 0.0, radius_m, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7), alt,
                M.MAV_MISSION_TYPE_MISSION,
            )  # fmt: skip

    def close(self) -> None:
        self.conn.close()


def fly_depth_step(gcs: Gcs, depth_m: float, sim_time: Callable[[], float]) -> dict:
    """Arm, fly one waypoint `depth_m` straight below the origin, then hold HOLD_S sim s.

    sim_time(): the simulator's latest sim time (s). Returns sim times of mission start and waypoint reached.
    """
    gcs.wait(["HEARTBEAT"], 30, what="HEARTBEAT")
    gcs.recv([], 0.5)  # let our heartbeats announce us before the first request
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(0.0, 0.0, 0.0)
    assert gcs.upload([(lat, lon, -depth_m)], radius_m=TOL_M / 2) == M.MAV_MISSION_ACCEPTED
    # arming waits for the estimator's first fixes (pre-arm checks): retry until accepted
    deadline = time.monotonic() + WALL_S
    while (res := gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)) != M.MAV_RESULT_ACCEPTED:
        assert time.monotonic() < deadline, f"arming refused (result {res})"
        gcs.recv([], 0.5)
    t_start = sim_time()
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    reached = gcs.wait(["MISSION_ITEM_REACHED"], WALL_S, lambda m: m.seq == 0, "MISSION_ITEM_REACHED(0)")
    t_reached = sim_time()
    deadline = time.monotonic() + WALL_S
    while sim_time() < t_reached + HOLD_S:  # keep holding; the GCS link stays served meanwhile
        assert time.monotonic() < deadline, f"the simulation stalled at t={sim_time():.2f} s"
        gcs.recv([], 0.2)
    return {"reached_seq": reached.seq, "t_start_s": t_start, "t_reached_s": t_reached}


def _sh(*argv: str) -> subprocess.CompletedProcess:
    exe = shutil.which(argv[0]) or shutil.which(argv[0], path="/usr/sbin:/sbin")
    assert exe, f"{argv[0]} not found (iproute2)"
    return subprocess.run([exe, *argv[1:]], capture_output=True, text=True, timeout=60, check=False)


def _hold_sim(gcs: Gcs, sim_time: Callable[[], float], dt: float) -> None:
    """Serve the GCS link until the simulator is `dt` sim s further."""
    t_end, deadline = sim_time() + dt, time.monotonic() + WALL_S
    while sim_time() < t_end:
        assert time.monotonic() < deadline, f"the simulation stalled at t={sim_time():.2f} s"
        gcs.recv([], 0.2)


def vcan_faults(gcs: Gcs, sim_time: Callable[[], float], autopilot) -> dict:
    """vcan0 down for FAULT_S, up; then every frame dropped by a pfifo of limit 0 (ENOBUFS) for FAULT_S,
    removed: each time the CAN failsafe must act (text, SURFACE) and clear. Returns what was seen."""
    out: dict = {"t_fault_s": sim_time()}
    n = len(gcs.texts)
    r = _sh("ip", "link", "set", "vcan0", "down")
    assert r.returncode == 0, r.stderr
    try:
        i = gcs.wait_text(n, "Failsafe: CAN bus down", "ESCs unreachable")
        out["down_text"] = gcs.texts[i]
        gcs.wait(
            ["HEARTBEAT"], WALL_S, lambda m: PX4.decode(m.custom_mode) is Mode.SURFACE, "HEARTBEAT SURFACE"
        )
        _hold_sim(gcs, sim_time, FAULT_S)
        assert autopilot.alive(), autopilot.output()[-2000:]
    finally:
        _sh("ip", "link", "set", "vcan0", "up")
    n = gcs.wait_text(n, "Failsafe cleared: CAN bus back")
    r = _sh("tc", "qdisc", "add", "dev", "vcan0", "root", "pfifo", "limit", "0")
    assert r.returncode == 0, f"tc qdisc add failed: {r.stderr.strip()}"
    try:
        i = gcs.wait_text(n, "Failsafe: CAN bus", "frames refused", "No buffer space")
        out["enobufs_text"] = gcs.texts[i]
        _hold_sim(gcs, sim_time, FAULT_S)
        assert autopilot.alive(), autopilot.output()[-2000:]
    finally:
        _sh("tc", "qdisc", "del", "dev", "vcan0", "root")
    gcs.wait_text(i, "Failsafe cleared: CAN bus back")
    deadline = time.monotonic() + WALL_S  # NAMED_VALUE_INT at 1 Hz (wall)
    while not (gcs.named.get("CAN_DOWN", 0) > 0 and gcs.named.get("CAN_ENOBUF", 0) > 0):
        assert time.monotonic() < deadline, f"CAN counters not in telemetry: {gcs.named}"
        gcs.recv([], 0.2)
    out["named"] = dict(gcs.named)
    return out


def sim_clock(sim) -> Callable[[], float]:
    """Latest sim time (s) from the simulator's status lines (printed every status_every sim s)."""

    def now() -> float:
        ts = re.findall(r"^status t=([0-9.]+)s", sim.output(), flags=re.M)
        return float(ts[-1]) if ts else 0.0

    return now


def start_both(stack: Stack, timeout: float) -> dict[str, float]:
    """Start simulator and autopilot at once (each takes a minute or more to import in the VM), wait for
    both READY; returns their start-up times (wall s). The autopilot gives up reaching the simulator 30 s
    after its own start-up: if the simulator was not listening by then, it is started again once it is."""
    t0 = time.monotonic()
    stack.check_ports()
    stack.sim = ManagedProcess(stack.config.sim_argv(), env=stack.env, name="vehicle-sim")
    stack.autopilot = ManagedProcess(stack.config.autopilot_argv(), env=stack.env, name="autopilot")
    stack.sim.wait_for("READY", timeout=timeout)
    t_sim = time.monotonic() - t0
    if not stack.autopilot.alive() and "cannot reach the simulator" in stack.autopilot.output():
        stack.autopilot.stop()
        stack.autopilot = ManagedProcess(stack.config.autopilot_argv(), env=stack.env, name="autopilot")
    stack.autopilot.wait_for("READY", timeout=timeout)
    return {"sim_ready_s": t_sim, "autopilot_ready_s": time.monotonic() - t0}


def last_status(output: str) -> dict[str, str]:
    """key=value pairs of the simulator's last status line."""
    lines = [x for x in output.splitlines() if x.startswith("status ")]
    assert lines, f"the simulator printed no status line:\n{output[-2000:]}"
    return dict(re.findall(r"(\w+)=(\S+)", lines[-1]))


# in the VM: 1.5-4 min by the host's load, plus the bus-fault phases: ~2.5 sim s, 50 s at the slowest rtf seen
@pytest.mark.timeout(900 if IN_VM else 120)
def test_depth_step_over_can(bus, tmp_path: Path, free_tcp_port, free_udp_ports):
    gcs_port = free_udp_ports(1)[0]
    truth = tmp_path / "truth.npz"
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=[gcs_port],
        bus=bus,
        lockstep=True,
        param_file=str(tmp_path / "params.json"),
        truth_log=str(truth),
        status_every=0.25,  # sim s in lockstep: the test's sim clock (sim_clock)
        # uncapped, lockstep ran at 32x on a fast host: the hull sank to 0.45 m in the 18 sim s the GCS took
        # to arm, and the step was not driven; at 4x the GCS exchange costs ~2 sim s (the VM runs below 1x)
        speed_factor=SPEED_FACTOR,
        # thrust from RawCommands only, so HIL_ACTUATOR_CONTROLS cannot mask a dead CAN path
        sim_args=["--actuators", "can", *SIM_RATES],
    )
    stack = Stack(cfg)
    gcs = Gcs(gcs_port)
    t0 = time.monotonic()
    try:
        startup = start_both(stack, timeout=420 if IN_VM else 60)
        t_fly = time.monotonic()
        flight = fly_depth_step(gcs, DEPTH_M, sim_clock(stack.sim))
        faults = (
            vcan_faults(gcs, sim_clock(stack.sim), stack.autopilot) if bus.startswith("socketcan") else {}
        )
    except BaseException:
        stack.stop()
        print("--- vehicle-sim\n" + (stack.sim.output()[-3000:] if stack.sim else ""))
        print("--- autopilot\n" + (stack.autopilot.output()[-3000:] if stack.autopilot else ""))
        raise
    finally:
        gcs.close()
    wall = time.monotonic() - t_fly
    alive = stack.autopilot.alive()
    stack.stop()  # SIGTERM: the simulator prints a last status line and writes the truth log
    sim_out = stack.sim.output()
    st = last_status(sim_out)
    ap_out = stack.autopilot.output()

    data = np.load(truth)
    t, z, forces = data["t"], data["eta"][:, 2], data["thruster_forces"]
    sim_s = float(t[-1])
    print(
        f"{bus}: ready after {startup['sim_ready_s']:.1f} s (sim) / {startup['autopilot_ready_s']:.1f} s "
        f"(autopilot); flight {sim_s:.1f} sim s in {wall:.1f} wall s (rtf {sim_s / wall:.2f}), total "
        f"{time.monotonic() - t0:.1f} s; "
        f"armed at t={flight['t_start_s']:.2f} s, reached at t={flight['t_reached_s']:.2f} s, "
        f"RawCommands {st.get('can_raw_commands')}, z(t): "
        + " ".join(f"{k}:{z[min(np.searchsorted(t, k), len(z) - 1)]:.2f}" for k in range(int(sim_s) + 1))
        + (f"; faults from t={faults['t_fault_s']:.2f} s: {faults}" if faults else "")
    )
    assert flight["reached_seq"] == 0
    # the sim clock read when REACHED arrived lags by up to one status period: judge from SETTLE_S later,
    # up to the first bus fault (then the vehicle surfaces)
    t_end = faults.get("t_fault_s", math.inf)
    hold = (t >= flight["t_reached_s"] + SETTLE_S) & (t < t_end)
    assert hold.any() and t[hold][-1] - t[hold][0] >= HOLD_S - SETTLE_S - 0.3, (
        f"truth log ends at {sim_s:.2f} s"
    )
    err = np.abs(z[hold] - DEPTH_M)
    assert err.max() < TOL_M, f"truth depth left {DEPTH_M} +- {TOL_M} m while holding: worst {err.max():.3f}"
    assert abs(z[0]) < 0.1, f"the vehicle did not start at the surface (z {z[0]:.2f} m)"
    z_armed = float(z[min(np.searchsorted(t, flight["t_start_s"]), len(z) - 1)])
    assert abs(z_armed) < ARMED_NEAR_SURFACE_M, f"the hull had sunk to {z_armed:.2f} m before it was armed"
    # the depth was driven, not sunk into
    assert np.abs(forces[:, VERTICAL]).max() > 1.0, "the vertical thrusters never produced thrust"
    raw = int(st["can_raw_commands"])
    # one RawCommand per autopilot step (50 Hz) at least over the armed part of the run (up to the faults)
    armed_s = min(sim_s, t_end) - flight["t_start_s"]
    assert raw >= 50 * armed_s * 0.9, f"only {raw} RawCommands in {armed_s:.1f} armed sim s"
    assert st["src"] == "can", f"simulator thrust source {st['src']!r}, not CAN"
    misses = FAULT_WAIT_MISSES if faults else 0
    assert int(st["can_wait_misses"]) <= misses, f"lockstep waits for CAN timed out: {st}"
    # a RawCommand is 3 frames: with frames refused (ENOBUFS) some transfers reach the ESCs cut short, which
    # their decoder counts as bad frames (at most one per refused frame); without faults there is none
    bad_frames = int(st.get("can_bad_frames", 0))
    assert bad_frames == 0 or faults, st
    if faults:  # the autopilot lived through both faults and counted them (and so did the simulator)
        assert int(st["can_tx_refused"]) > 0, st
        assert alive, ap_out[-2000:]
        assert "Traceback" not in ap_out, ap_out[-3000:]
        txerr = [int(v) for v in re.findall(r"\bcan_txerr=(\d+)", ap_out)]
        assert txerr and txerr[-1] > 0, ap_out[-1500:]
        assert bad_frames <= txerr[-1], (bad_frames, txerr[-1])
        assert re.findall(r"\bcan=(\S+)", ap_out)[-1] == "ok", "the bus is back: its state must be ok"
