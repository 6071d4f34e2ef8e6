"""Issue 9 failsafes on the whole stack: vehicle_sim + the real autopilot (hil.stack.Stack, lockstep, free
loopback ports, a private mcast CAN bus), a raw pymavlink GCS, faults from the simulator's live control port
(vehicle_sim --control-port, hil.fault_cli.send_fault). One test per fault: the expected failsafe (STATUSTEXT,
HEARTBEAT mode and system_status, SYS_STATUS bits) and the recovery afterwards.

The vehicle dives on a one-waypoint mission (2 m, long hold) before each fault. Times are wall seconds; the
vehicle's behaviour is judged on the simulator's truth log where it matters (depth bound with a lost ESC).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import Mode, get_personality
from bridge.geo import DEFAULT_ORIGIN
from hil.fault_cli import send_fault
from hil.stack import Stack, StackConfig
from tests.integration.clients import PymavlinkGcs

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.reliability]

PX4 = get_personality("px4")
NAN = math.nan
DIVE_M = 2.0
S = M  # MAV_SYS_STATUS_* bits


@pytest.fixture
def reliability(request):
    """Fallback of the fuzz helper's tests/integration/conftest.py fixture (same record() signature, same
    user_properties row), so these tests run without it; the lead drops this one when merging."""

    class _Recorder:
        def record(self, category: str, fault: str, expected: str, observed: str) -> None:
            row = {"category": category, "fault": fault, "expected": expected, "observed": observed}
            row["test"] = request.node.nodeid
            request.node.user_properties.append(("reliability", row))

    return _Recorder()


class Gcs(PymavlinkGcs):
    """A pymavlink GCS that keeps what it heard: STATUSTEXTs (chunks joined), the newest vehicle HEARTBEAT
    and SYS_STATUS. `beat` False stops its heartbeats (a GCS link loss) while it still listens."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.texts: list[str] = []
        self._chunks: dict[int, str] = {}
        self.hb = None
        self.sys = None
        self.beat = True
        self._last_beat = 0.0

    def pump(self, timeout: float = 0.1):
        if self.beat and time.monotonic() - self._last_beat > 0.5:
            self.send_heartbeat()
            self._last_beat = time.monotonic()
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return None
        t = m.get_type()
        if t == "STATUSTEXT":
            if m.id == 0:
                self.texts.append(m.text)
            else:
                self._chunks[m.id] = self._chunks.get(m.id, "") + m.text
                if len(m.text) < 50:
                    self.texts.append(self._chunks.pop(m.id))
        elif t == "HEARTBEAT" and m.get_srcSystem() == 1 and m.type == M.MAV_TYPE_SUBMARINE:
            self.hb = m
        elif t == "SYS_STATUS":
            self.sys = m
        return m

    def wait(self, mtype, timeout: float = 10.0, cond=None):
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.pump()
            if m is not None and m.get_type() in types and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} in {timeout} s; texts {self.texts[-6:]}")

    def until(self, pred, timeout: float, what: str) -> None:
        """Pump until pred() holds; AssertionError naming `what` after `timeout` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return
            self.pump()
        raise AssertionError(f"{what} not seen in {timeout} s; mode {self.mode()}, texts {self.texts[-6:]}")

    def text(self, *parts: str) -> str | None:
        return next((t for t in self.texts if all(p in t for p in parts)), None)

    def wait_text(self, *parts: str, timeout: float = 20.0) -> str:
        self.until(lambda: self.text(*parts) is not None, timeout, f"STATUSTEXT {parts}")
        return self.text(*parts)

    def mode(self) -> Mode | None:
        return None if self.hb is None else PX4.decode(self.hb.custom_mode)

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


@pytest.fixture
def stack(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    """stack(params={...}, lockstep=True, **cfg) -> (Stack, Gcs, fault) with the vehicle armed at DIVE_M m
    in MISSION (a waypoint held for 10 min); fault(spec) sends a live fault and returns the ack."""
    made: list[tuple[Stack, Gcs]] = []

    def make(
        params: dict[str, float] | None = None, mission: list[tuple] | None = None, dive: bool = True, **kw
    ):
        out_port, gcs_port, ctl_port = free_udp_ports(3)
        pf = tmp_path / "params.json"
        pf.write_text(json.dumps(params or {}))
        cfg = StackConfig(
            hil_port=free_tcp_port,
            gcs_ports=[out_port],
            bus=mcast_bus,
            lockstep=kw.pop("lockstep", True),
            param_file=str(pf),
            truth_log=str(tmp_path / "truth.npz"),
            status_every=0.5,
            control_port=ctl_port,
            autopilot_args=["--gcs", f"udpin:127.0.0.1:{gcs_port}", *kw.pop("autopilot_args", [])],
            **kw,
        )
        s = Stack(cfg)
        s.start()
        gcs = Gcs(gcs_port)
        made.append((s, gcs))
        gcs.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        if dive:
            upload(gcs, mission or [wp(0.0, 0.0, DIVE_M, hold_s=600.0)])
            bit = M.MAV_SYS_STATUS_PREARM_CHECK
            gcs.wait("SYS_STATUS", 20, cond=lambda m: m.onboard_control_sensors_health & bit)
            assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
            if mission is None:
                gcs.until(lambda: gcs.depth() > DIVE_M - 0.3, 40, f"dive to {DIVE_M} m")

        def fault(spec: dict) -> dict:
            ack = send_fault(ctl_port, spec)
            assert ack.get("ok"), ack
            return ack

        return s, gcs, fault

    yield make
    for s, gcs in made:
        gcs.close()
        s.stop()


def row(reliability, fault: str, expected: str, observed: str) -> None:
    reliability.record("failsafe", fault, expected, observed)


# --- GCS link --------------------------------------------------------------------------------------------
def test_gcs_heartbeat_lost_holds_then_operator_resumes(stack, reliability):
    s, gcs, _ = stack(params={"FS_GCS_ENABLE": 2, "FS_GCS_TIMEOUT": 2.0})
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
        f"HOLD after {lost_after:.1f} s, CRITICAL; heartbeat back -> ACTIVE, MISSION on request",
    )


# --- envelope ----------------------------------------------------------------------------------------------
def test_depth_limit_surfaces_until_operator_mode(stack, reliability):
    s, gcs, _ = stack(params={"FS_DEPTH_MAX": 1.0}, mission=[wp(0.0, 0.0, 2.5, hold_s=600.0)])
    gcs.wait_text("beyond FS_DEPTH_MAX", "surfacing", timeout=60)
    gcs.until(lambda: gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY, 10, "SURFACE")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_GEOFENCE), 5, "GEOFENCE unhealthy")
    gcs.wait_text("back above FS_DEPTH_MAX", timeout=40)
    gcs.until(lambda: gcs.depth() < 0.3, 40, "at the surface")
    assert gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY  # until the operator acts
    gcs.set_mode(Mode.DEPTH_HOLD)
    gcs.until(lambda: gcs.state() == M.MAV_STATE_ACTIVE, 10, "state ACTIVE")
    row(
        reliability,
        "depth limit (FS_DEPTH_MAX 1 m, mission to 2.5 m)",
        "SURFACE, state EMERGENCY, GEOFENCE unhealthy; surfaced: cleared, SURFACE until operator",
        "SURFACE at 1 m, EMERGENCY; surfaced, cleared; DEPTH_HOLD on request -> ACTIVE",
    )


def test_geofence_surfaces_and_rtl_brings_it_back(stack, reliability):
    s, gcs, _ = stack(
        params={"FENCE_ENABLE": 1, "FENCE_RADIUS": 1.0, "WPNAV_SPEED": 1.0},
        mission=[wp(4.0, 0.0, 0.5, hold_s=600.0)],
    )
    gcs.wait_text("geofence breached", timeout=60)
    gcs.until(lambda: gcs.mode() is Mode.SURFACE and gcs.state() == M.MAV_STATE_EMERGENCY, 10, "SURFACE")
    gcs.until(lambda: not gcs.health(S.MAV_SYS_STATUS_GEOFENCE), 5, "GEOFENCE unhealthy")
    gcs.set_mode(Mode.RTL)  # the operator brings it home
    gcs.wait_text("back inside the geofence", timeout=60)
    gcs.until(lambda: gcs.sys is not None and gcs.health(S.MAV_SYS_STATUS_GEOFENCE), 10, "GEOFENCE healthy")
    row(
        reliability,
        "geofence (FENCE_ENABLE 1, FENCE_RADIUS 1 m, mission 4 m north)",
        "SURFACE, EMERGENCY, GEOFENCE unhealthy; RTL by the operator: back inside, announced",
        "SURFACE at the fence; RTL -> 'back inside the geofence', GEOFENCE healthy",
    )
