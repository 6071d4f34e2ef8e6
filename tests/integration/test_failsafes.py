"""Issue 9 failsafes on the whole stack: vehicle_sim + the real autopilot (hil.run.stack.Stack, lockstep, free
loopback ports, a private mcast CAN bus), a raw pymavlink GCS, faults from the simulator's live control port
(vehicle_sim --control-port, hil.commands.fault.send_fault). One test per fault: the expected failsafe
(STATUSTEXT,
HEARTBEAT mode and system_status, SYS_STATUS bits) and the recovery afterwards.

The vehicle dives on a one-waypoint mission (2 m, long hold) before each fault. Times are wall seconds; the
vehicle's behaviour is judged on the simulator's truth log where it matters (depth bound with a lost ESC).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import get_personality
from autopilot.types import Mode
from bridge.can.mcast import claim_bus
from common.geo import DEFAULT_ORIGIN
from hil.commands.fault import send_fault
from hil.run.stack import Stack, StackConfig
from tests.integration.clients import RecordingGcs

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.reliability]

PX4 = get_personality("px4")
NAN = math.nan
DIVE_M = 1.5
S = M  # MAV_SYS_STATUS_* bits


class Gcs(RecordingGcs):
    """A pymavlink GCS that keeps what it heard: STATUSTEXTs (chunks joined), the newest vehicle HEARTBEAT
    and SYS_STATUS. `beat` False stops its heartbeats (a GCS link loss) while it still listens."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.sys = None
        self.beat = True
        self._last_beat = 0.0
        self.unhealthy_seen = 0  # SYS_STATUS health bits reported unhealthy at least once (reset by tests)

    def pump(self, timeout: float = 0.1):
        if self.beat and time.monotonic() - self._last_beat > 0.5:
            self.send_heartbeat()
            self._last_beat = time.monotonic()
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return None
        t = m.get_type()
        if t == "STATUSTEXT":
            self.texts.add(m)
        elif t == "HEARTBEAT" and m.get_srcSystem() == 1 and m.type == M.MAV_TYPE_SUBMARINE:
            self.hb = m
        elif t == "SYS_STATUS":
            self.sys = m
            self.unhealthy_seen |= m.onboard_control_sensors_present & ~m.onboard_control_sensors_health
        return m

    def state(self) -> int | None:
        return None if self.hb is None else self.hb.system_status

    def set_mode(self, mode: Mode) -> None:
        cm = PX4.encode(mode)
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        res = self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        assert res == M.MAV_RESULT_ACCEPTED, f"mode {mode.value} refused ({res}): {self.texts[-3:]}"
        self.until(lambda: self.mode() is mode, 10, f"mode {mode.value}")

    def param_set(self, name: str, value: float) -> float:
        self.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        return self.wait("PARAM_VALUE", cond=lambda m: m.param_id == name).param_value

    def depth(self, timeout: float = 5.0) -> float:
        return -self.wait("GLOBAL_POSITION_INT", timeout).relative_alt / 1000.0

    def off_home(self, timeout: float = 5.0) -> float:
        """Horizontal distance (m) of the estimate from the origin (LOCAL_POSITION_NED)."""
        m = self.wait("LOCAL_POSITION_NED", timeout)
        return math.hypot(m.x, m.y)

    def health(self, bit: int) -> bool:
        return bool(self.sys.onboard_control_sensors_health & bit)


def wp(north: float, east: float, depth: float, hold_s: float = 0.0) -> tuple:
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(north, east, 0.0)
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return (rel, M.MAV_CMD_NAV_WAYPOINT, hold_s, 0.5, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), -depth)


def upload(gcs: Gcs, items: list[tuple]) -> None:
    def send(seq: int) -> None:
        frame, cmd, p1, p2, p3, p4, x, y, z = items[seq]
        gcs.mav.mission_item_int_send(
            1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, M.MAV_MISSION_TYPE_MISSION
        )

    assert gcs.upload_with(len(items), send) == M.MAV_MISSION_ACCEPTED


def _free_udp_ports(n: int) -> list[int]:
    """n distinct free loopback UDP ports (module-scoped stacks cannot use the function-scoped fixtures)."""
    ports: set[int] = set()
    while len(ports) < n:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
            sk.bind(("127.0.0.1", 0))
            ports.add(sk.getsockname()[1])
    return sorted(ports)


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


class Rig:
    """A running stack, its GCS and its fault port. `fault(spec)` sends a live fault (asserts the ack)."""

    def __init__(self, tmp: Path, params: dict[str, float] | None = None, lockstep: bool = True) -> None:
        out_port, gcs_port, self.ctl_port = _free_udp_ports(3)
        pf = tmp / "params.json"
        pf.write_text(json.dumps(params or {}))
        self.bus = claim_bus()  # a bus of this rig alone, held until close()
        self.cfg = StackConfig(
            hil_port=_free_tcp_port(),
            gcs_ports=[out_port],
            bus=self.bus.spec,
            lockstep=lockstep,
            param_file=str(pf),
            truth_log=str(tmp / "truth.npz"),
            status_every=0.5,
            control_port=self.ctl_port,
            autopilot_args=["--gcs", f"udpin:127.0.0.1:{gcs_port}"],
        )
        self.stack = Stack(self.cfg)
        self.stack.start()
        self.gcs = Gcs(gcs_port)
        self.gcs.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)

    def fault(self, spec: dict) -> dict:
        ack = send_fault(self.ctl_port, spec)
        assert ack.get("ok"), ack
        return ack

    def dive(self, mission: list[tuple] | None = None, settle: bool = True, home: bool = True) -> None:
        """Upload `mission` (default: hold DIVE_M m under the origin for 10 min), arm, start it, and (settle)
        wait until the vehicle is at DIVE_M (and, with `home`, within 0.5 m of the origin)."""
        gcs = self.gcs
        upload(gcs, mission or [wp(0.0, 0.0, DIVE_M, hold_s=600.0)])
        bit = M.MAV_SYS_STATUS_PREARM_CHECK
        gcs.wait("SYS_STATUS", 30, cond=lambda m: m.onboard_control_sensors_health & bit)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
        if settle:
            gcs.until(
                lambda: abs(gcs.depth() - DIVE_M) < 0.25 and (not home or gcs.off_home() < 0.5),
                40,
                f"at {DIVE_M} m",
            )

    def reset(self, home: bool = True) -> None:
        """Between tests on the shared rig: no fault, default failsafe params, nothing active, at depth."""
        self.fault({"target": "all", "mode": "clear"})
        self.gcs.beat = True
        sys_id = M.MAVLINK_MSG_ID_SYS_STATUS  # back to its default rate, if a test changed it
        assert self.gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, sys_id, 0) == M.MAV_RESULT_ACCEPTED
        for name, value in BASE_PARAMS.items():
            assert self.gcs.param_set(name, value) == pytest.approx(value)
        self.gcs.until(
            lambda: self.gcs.state() in (M.MAV_STATE_ACTIVE, M.MAV_STATE_STANDBY), 30, "no failsafe"
        )
        self.gcs.texts.clear()
        self.dive(home=home)

    def close(self) -> None:
        self.gcs.close()
        self.stack.stop()
        self.bus.close()


BASE_PARAMS = {
    "FS_GCS_ENABLE": 1,
    "FS_GCS_TIMEOUT": 5.0,
    "FS_PRESS_ENABLE": 3,
    "FS_LEAK_ENABLE": 2,
    "FS_DEPTH_MAX": 100.0,
    "FENCE_ENABLE": 0,
    "FENCE_RADIUS": 300.0,
    "WPNAV_SPEED": 1.0,
}


@pytest.fixture(scope="module")
def shared_rig(tmp_path_factory):
    """One lockstep stack for the failsafe tests that need no truth log (saves a start-up and a dive each)."""
    rig = Rig(tmp_path_factory.mktemp("failsafes"))
    yield rig
    lines = rig.stack.autopilot.output().splitlines()
    print("\n".join([ln for ln in lines if "autopilot: t=" not in ln][-60:]))  # shown when a test failed
    rig.close()


@pytest.fixture
def rig(shared_rig):
    shared_rig.reset()
    return shared_rig


@pytest.fixture
def own_rig(tmp_path):
    made: list[Rig] = []

    def make(**kw) -> Rig:
        r = Rig(tmp_path, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def row(reliability, fault: str, expected: str, observed: str) -> None:
    print(f"failsafe row: {fault}: {observed}")
    reliability.record("failsafe", fault, expected, observed)


# --- GCS link ----------------------------------------------------------------------------------------------
def test_gcs_heartbeat_lost_holds_then_operator_resumes(rig, reliability):
    gcs = rig.gcs
    gcs.param_set("FS_GCS_ENABLE", 2)
    gcs.param_set("FS_GCS_TIMEOUT", 2.0)
    gcs.beat = False  # the GCS stops its heartbeats but keeps listening
    t0 = time.monotonic()
    gcs.wait_text("GCS heartbeat lost", "holding")
    lost_after = time.monotonic() - t0
    gcs.until(lambda: gcs.mode() is Mode.HOLD and gcs.state() == M.MAV_STATE_CRITICAL, 10, "HOLD, CRITICAL")
    gcs.beat = True
    gcs.wait_text("GCS heartbeat back")
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "state ACTIVE")
    assert gcs.mode() is Mode.HOLD  # hold stays until the operator picks a mode
    gcs.set_mode(Mode.MISSION)
    row(
        reliability,
        "GCS heartbeat lost (FS_GCS_ENABLE 2, FS_GCS_TIMEOUT 2 s)",
        "HOLD + STATUSTEXT, state CRITICAL; back: announced, HOLD kept until the operator's mode",
        f"HOLD {lost_after:.1f} s after the last heartbeat, CRITICAL; back -> ACTIVE, MISSION on request",
    )


# --- sensors -----------------------------------------------------------------------------------------------
def test_nav_lost_degrades_to_depth_hold(rig, reliability):
    gcs = rig.gcs
    rig.fault({"target": "nav", "mode": "dropout"})
    gcs.wait_text("nav fix lost")
    gcs.until(lambda: gcs.mode() is Mode.DEPTH_HOLD and gcs.state() == M.MAV_STATE_CRITICAL, 10, "DEPTH_HOLD")
    xy = S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    gcs.until(lambda: not gcs.sys.onboard_control_sensors_enabled & xy, 5, "XY control disabled")
    assert not gcs.health(S.MAV_SYS_STATUS_SENSOR_VISION_POSITION)
    cm = PX4.encode(Mode.MISSION)
    res = gcs.command(M.MAV_CMD_DO_SET_MODE, 1, (cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
    assert res != M.MAV_RESULT_ACCEPTED  # no position modes without a position estimate
    depths = [gcs.depth() for _ in range(12)]  # GLOBAL_POSITION_INT: ~3 s of depth on pressure + IMU
    rig.fault({"target": "nav", "mode": "clear"})
    gcs.wait_text("nav fix back")
    gcs.set_mode(Mode.MISSION)
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "state ACTIVE")
    spread = max(depths) - min(depths)
    assert spread < 0.3, f"depth wandered {spread:.2f} m on pressure + IMU alone"
    row(
        reliability,
        "nav fix dropout (no ODOMETRY / HIL_GPS)",
        "warn, DEPTH_HOLD on pressure+IMU, CRITICAL, MISSION refused; back: announced, MISSION allowed",
        f"DEPTH_HOLD, depth spread {spread * 100:.0f} cm, MISSION refused; back -> MISSION, ACTIVE",
    )


def surfacing_failsafe(rig: Rig, start: dict, stop: dict, lost: tuple, back: str, healthy) -> float:
    """Fault `start` at depth: the failsafe surfaces (STATUSTEXT `lost`, SURFACE, EMERGENCY, healthy(sys)
    false) and the vehicle rises 0.7 m; fault `stop`: STATUSTEXT `back`, healthy(sys) true, SURFACE kept
    until the operator's DEPTH_HOLD, then ACTIVE. Returns the depth when the fault started."""
    gcs = rig.gcs
    d0 = gcs.depth()
    rig.fault(start)
    gcs.wait_text(*lost)
    gcs.until(lambda: gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY, 10, "SURFACE")
    gcs.until(lambda: not healthy(gcs.sys), 5, "SYS_STATUS: the lost part unhealthy")
    gcs.until(lambda: gcs.depth() < d0 - 0.7, 30, "ascent")
    rig.fault(stop)
    gcs.wait_text(back)
    gcs.until(lambda: healthy(gcs.sys), 5, "SYS_STATUS: healthy again")
    assert gcs.mode() is Mode.SURFACE  # until the operator picks a mode (ArduSub)
    gcs.set_mode(Mode.DEPTH_HOLD)
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "state ACTIVE")
    return d0


def test_imu_lost_surfaces_on_heave_control(rig, reliability):
    d0 = surfacing_failsafe(
        rig,
        {"target": "imu", "mode": "dropout"},
        {"target": "imu", "mode": "clear"},
        ("IMU lost", "surfacing"),
        "IMU back",
        lambda m: m.onboard_control_sensors_health & S.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    )
    row(
        reliability,
        "IMU dropout (no accel/gyro/mag in HIL_SENSOR)",
        "SURFACE on heave-only control, EMERGENCY, gyro unhealthy; back: announced, SURFACE until operator",
        f"SURFACE, rose from {d0:.1f} m by > 0.7 m without IMU; IMU back announced; DEPTH_HOLD -> ACTIVE",
    )


def test_pressure_lost_surfaces_on_nav_depth(rig, reliability):
    d0 = surfacing_failsafe(
        rig,
        {"target": "pressure", "mode": "dropout"},
        {"target": "pressure", "mode": "clear"},
        ("pressure lost", "surfacing"),
        "pressure sensor back",
        lambda m: m.onboard_control_sensors_health & S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    )
    row(
        reliability,
        "pressure sensor dropout (FS_PRESS_ENABLE 3)",
        "SURFACE (depth from the nav fix), EMERGENCY, pressure unhealthy; back: announced",
        f"SURFACE, rose from {d0:.1f} m by > 0.7 m; pressure back announced; DEPTH_HOLD -> ACTIVE",
    )


def test_leak_surfaces_and_dry_is_announced(rig, reliability):
    gcs = rig.gcs
    surfacing_failsafe(
        rig,
        {"target": "leak", "mode": "on"},
        {"target": "leak", "mode": "off"},
        ("leak detected", "surfacing"),
        "leak sensor dry",
        lambda m: (
            m.onboard_control_sensors_present_extended & 2 and m.onboard_control_sensors_health_extended & 2
        ),
    )
    assert gcs.sys.onboard_control_sensors_present & M.MAV_SYS_STATUS_EXTENSION_USED
    row(
        reliability,
        "leak probe wet (NAMED_VALUE_INT LEAK 1, FS_LEAK_ENABLE 2)",
        "SURFACE, EMERGENCY, SYS_STATUS leak bit (extended) unhealthy; dry: announced, SURFACE kept",
        "SURFACE + ALERT text, rose 0.7 m; dry announced, leak bit healthy; DEPTH_HOLD -> ACTIVE",
    )


# --- thrusters ---------------------------------------------------------------------------------------------
def test_esc_error_reallocates_until_healthy(rig, reliability):
    gcs = rig.gcs
    rig.fault({"target": "esc", "mode": "error", "index": 1})
    gcs.wait_text("ESC 1 lost (reporting errors)")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS), 5, "motor outputs unhealthy")
    assert gcs.mode() is Mode.MISSION and gcs.state() == M.MAV_STATE_CRITICAL
    rig.fault({"target": "esc", "mode": "clear", "index": 1})
    gcs.wait_text("ESC 1 back, full allocation")
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "ACTIVE")
    assert gcs.mode() is Mode.MISSION
    row(
        reliability,
        "ESC 1 error (error_count rising, NodeStatus ERROR)",
        "re-allocate over 7, warn, CRITICAL, motor outputs unhealthy; healthy again: full matrix",
        "ESC 1 lost (reporting errors), re-allocated, MISSION kept; cleared -> back, ACTIVE",
    )


def test_can_bus_off_surfaces_then_escs_return(rig, reliability):
    gcs = rig.gcs
    rig.fault({"target": "can", "mode": "bus_off", "duration_s": 3.0})
    gcs.wait_text("cannot control every axis", "surfacing")
    gcs.until(lambda: gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY, 10, "SURFACE")
    gcs.wait_text("thrust authority back", timeout=30)
    gcs.wait_text("ESC 7 back")
    assert gcs.mode() is Mode.SURFACE
    gcs.set_mode(Mode.DEPTH_HOLD)
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "state ACTIVE")
    row(
        reliability,
        "CAN bus-off for 3 s (no frames either way)",
        "all ESCs lost -> SURFACE, EMERGENCY; bus back: ESCs and thrust authority announced",
        "8 ESCs lost, SURFACE; after the bus-off every ESC back; DEPTH_HOLD on request -> ACTIVE",
    )


# --- envelope ----------------------------------------------------------------------------------------------
def test_depth_limit_surfaces_until_operator_mode(rig, reliability):
    gcs = rig.gcs
    # SYS_STATUS at 20 Hz: at its default 1 Hz the vehicle can rise the 0.5 m back above the limit between
    # two of them (seen in CI), and the bit would never show
    sys_id = M.MAVLINK_MSG_ID_SYS_STATUS
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, sys_id, 50_000) == M.MAV_RESULT_ACCEPTED
    gcs.unhealthy_seen = 0
    gcs.param_set("FS_DEPTH_MAX", 1.0)  # the vehicle is at 1.5 m
    gcs.wait_text("beyond FS_DEPTH_MAX", "surfacing")
    gcs.until(lambda: gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY, 10, "SURFACE")
    gcs.wait_text("back above FS_DEPTH_MAX", timeout=40)
    # in lockstep the vehicle can rise above the limit between two SYS_STATUS: judge every one since the
    # limit was set, not only the newest
    assert gcs.unhealthy_seen & S.MAV_SYS_STATUS_GEOFENCE, "GEOFENCE never reported unhealthy"
    assert gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY  # until the operator acts
    gcs.set_mode(Mode.DEPTH_HOLD)
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "state ACTIVE")
    row(
        reliability,
        "depth limit (FS_DEPTH_MAX set to 1 m at 1.5 m)",
        "SURFACE, state EMERGENCY, GEOFENCE unhealthy; above 0.5 m: cleared, SURFACE until operator",
        "SURFACE, EMERGENCY; cleared on the way up; DEPTH_HOLD on request -> ACTIVE",
    )


def test_dead_thruster_detected_by_rpm_and_back(rig, reliability):
    gcs = rig.gcs
    gcs.param_set("WPNAV_SPEED", 0.5)
    upload(gcs, [wp(15.0, 0.0, DIVE_M, hold_s=600.0)])
    gcs.command(M.MAV_CMD_MISSION_START, 0, 0)
    gcs.until(lambda: gcs.wait("VFR_HUD").groundspeed > 0.3, 40, "cruise")
    rig.fault({"target": "thruster", "mode": "dead", "index": 0})
    gcs.wait_text("thruster 0 not turning")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS), 5, "motor outputs unhealthy")
    rig.fault({"target": "thruster", "mode": "clear", "index": 0})
    gcs.wait_text("thruster 0 turning again", timeout=30)
    gcs.until(lambda: gcs.health(S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS), 5, "motor outputs healthy")
    row(
        reliability,
        "thruster 0 dead (no thrust, its ESC still reports: rpm 0)",
        "rpm ~0 at a real command for 1 s: re-allocate, warn; retried every 5 s, back when it turns",
        "thruster 0 not turning -> re-allocated; repaired -> 'turning again' at its next trial",
    )


def test_stuck_thruster_detected_when_its_command_moves_and_back(rig, reliability):
    gcs = rig.gcs
    gcs.param_set("WPNAV_SPEED", 0.5)
    upload(gcs, [wp(15.0, 0.0, DIVE_M, hold_s=600.0)])
    gcs.command(M.MAV_CMD_MISSION_START, 0, 0)
    gcs.until(lambda: gcs.wait("VFR_HUD").groundspeed > 0.3, 40, "cruise")
    rig.fault({"target": "thruster", "mode": "stuck", "index": 0})  # holds its cruise thrust
    gcs.set_mode(Mode.HOLD)  # braking moves every horizontal thruster's command
    gcs.wait_text("thruster 0 stuck")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS), 5, "motor outputs unhealthy")
    rig.fault({"target": "thruster", "mode": "clear", "index": 0})
    gcs.wait_text("thruster 0 follows its command again", timeout=30)
    gcs.until(lambda: gcs.health(S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS), 5, "motor outputs healthy")
    row(
        reliability,
        "thruster 0 stuck at its cruise thrust (its ESC reports the held rpm), then HOLD",
        "command moves >= 0.2 in 1 s, rpm does not: mask, re-allocate, warn; back when it follows 0",
        "'thruster 0 stuck' on braking -> re-allocated; repaired -> 'follows its command again'",
    )


def test_geofence_surfaces_and_a_wider_fence_clears(shared_rig, reliability):
    rig = shared_rig
    rig.reset(home=False)  # wherever the last test left it (the fence is drawn 1 m beyond)
    gcs = rig.gcs
    m = gcs.wait("LOCAL_POSITION_NED")
    gcs.param_set("FENCE_RADIUS", round(math.hypot(m.x, m.y) + 1.0, 1))
    gcs.param_set("FENCE_ENABLE", 1)
    upload(gcs, [wp(m.x + 4.0, m.y, DIVE_M, hold_s=600.0)])
    gcs.command(M.MAV_CMD_MISSION_START, 0, 0)
    gcs.wait_text("geofence breached", timeout=60)
    gcs.until(lambda: gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY, 10, "SURFACE")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_GEOFENCE), 5, "GEOFENCE unhealthy")
    gcs.param_set("FENCE_RADIUS", 50.0)  # the operator widens the fence
    gcs.wait_text("back inside the geofence")
    gcs.until(lambda: gcs.health(S.MAV_SYS_STATUS_GEOFENCE), 10, "GEOFENCE healthy")
    row(
        reliability,
        "geofence (FENCE_ENABLE 1, FENCE_RADIUS 1 m beyond the vehicle, mission 4 m north)",
        "SURFACE, EMERGENCY, GEOFENCE unhealthy; inside again (fence widened to 50 m): announced",
        "SURFACE at the fence; FENCE_RADIUS 50 -> 'back inside the geofence', GEOFENCE healthy",
    )


# --- own stacks: truth log, real time ----------------------------------------------------------------------
def test_esc_silent_reallocates_and_holds_depth(own_rig, reliability):
    r = own_rig()
    r.dive()
    gcs = r.gcs
    gcs.until(lambda: abs(gcs.depth() - DIVE_M) < 0.1, 20, "settled at depth")
    t_fault = r.fault({"target": "esc", "mode": "silent", "index": 4})["t_s"]  # vertical (ArduSub motor 5)
    gcs.wait_text("ESC 4 lost (silent)")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS), 5, "motor outputs unhealthy")
    assert gcs.mode() is Mode.MISSION and gcs.state() == M.MAV_STATE_CRITICAL
    t_hold = time.monotonic() + 4.0
    gcs.until(lambda: time.monotonic() > t_hold, 10, "4 s on 7 thrusters")
    t_clear = r.fault({"target": "esc", "mode": "clear", "index": 4})["t_s"]
    gcs.wait_text("ESC 4 back, full allocation")
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "ACTIVE")
    r.stack.stop()
    data = np.load(r.cfg.truth_log)
    sel = (data["t"] >= t_fault) & (data["t"] <= t_clear)
    depth = data["eta"][sel, 2]
    err = float(np.max(np.abs(depth - DIVE_M)))
    assert sel.sum() > 50 and err < 0.25, f"depth off by {err:.2f} m on 7 thrusters"
    row(
        reliability,
        "ESC 4 silent (vertical thruster: no NodeStatus, no esc.Status, no thrust)",
        "re-allocate over 7, warn, CRITICAL, motor outputs unhealthy; depth within 0.25 m; back: full matrix",
        f"re-allocated; truth depth within {err * 100:.0f} cm of {DIVE_M} m over "
        f"{t_clear - t_fault:.1f} s; ESC back -> full allocation, ACTIVE",
    )


def test_overruns_warn_and_clear(own_rig, reliability):
    import signal

    r = own_rig(lockstep=False)
    gcs = r.gcs
    pid = r.stack.autopilot.pid

    def calm() -> bool:  # start-up overruns (imports, first GC) may have raised the warning already
        lines = [ln for ln in r.stack.autopilot.output().splitlines() if "autopilot: t=" in ln]
        return bool(lines) and "overruns" not in lines[-1].rpartition("failsafe=")[2]

    gcs.until(calm, 30, "a calm control loop")
    gcs.texts.clear()
    t_end = time.monotonic() + 4.0
    while time.monotonic() < t_end:  # starve the control loop: 60 ms stopped out of every 100 ms
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.06)
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.04)
        while gcs.pump(0.005) is not None:  # keep the socket drained (a STATUSTEXT must not be dropped)
            pass
    try:
        text = gcs.wait_text("Control loop overruns:")
    except AssertionError as exc:
        lines = [ln for ln in r.stack.autopilot.output().splitlines() if "autopilot: t=" in ln]
        raise AssertionError(f"{exc}\n" + "\n".join(lines[-30:])) from None
    gcs.wait_text("overruns back to normal", timeout=30)
    row(
        reliability,
        "control loop starved (SIGSTOP 60 ms every 100 ms for 4 s, real time 50 Hz)",
        "STATUSTEXT warning above FS_OVR_RATE; back to normal announced",
        f"'{text}'; then 'back to normal'",
    )
