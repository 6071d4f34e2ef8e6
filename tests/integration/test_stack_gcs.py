"""Issue 3 acceptance of the GCS face on the WHOLE stack: vehicle_sim + the real autopilot
(hil.run.stack.Stack on
free ports and a private mcast bus), driven by MAVProxy (subprocess, stdin) and a raw pymavlink GCS.

What is judged on the physics (the simulator's truth log): depth hold after `mode ALT_HOLD`, missions flown
over either thruster path (DroneCAN RawCommand, or HIL_ACTUATOR_CONTROLS with --bus none).
"""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.esc_messages import decode_esc_status
from common.geo import DEFAULT_ORIGIN
from hil.run.stack import Stack, StackConfig
from tests.integration.clients import MavProxy, PymavlinkGcs, StatusTexts, bare_app

pytestmark = [pytest.mark.integration, pytest.mark.can]

NAN = math.nan
REL_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


# --- clients ---------------------------------------------------------------------------------------------
class Gcs(PymavlinkGcs):
    """A raw pymavlink GCS (sysid 255) talking to the autopilot's udpin endpoint."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.texts = StatusTexts()

    def recv(self, timeout: float = 0.2):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_type() == "STATUSTEXT":  # reassemble MAVLink 2 chunks (id != 0)
            self.texts.add(m)
        return m

    def wait_text(self, *parts: str, timeout: float = 5.0) -> str:
        """The first (reassembled) STATUSTEXT containing every one of `parts`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t in self.texts:
                if all(p in t for p in parts):
                    return t
            self.recv(0.1)
        raise AssertionError(f"no STATUSTEXT with {parts}; got {self.texts[-5:]}")

    def wait(self, mtype, timeout: float = 5.0, cond=None):
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + timeout
        last_hb = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - last_hb > 0.5:
                self.send_heartbeat()
                last_hb = time.monotonic()
            m = self.recv(0.1)
            if m is not None and m.get_type() in types and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} in {timeout} s")

    def heartbeat(self):
        return self.wait(
            "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.type == M.MAV_TYPE_SUBMARINE
        )

    def wait_armable(self, timeout: float = 15.0):
        """The SYS_STATUS saying every pre-arm check passes (MAV_SYS_STATUS_PREARM_CHECK healthy)."""
        bit = M.MAV_SYS_STATUS_PREARM_CHECK
        return self.wait("SYS_STATUS", timeout, cond=lambda m: m.onboard_control_sensors_health & bit)

    def upload(self, items: list[tuple]) -> int:
        """Upload (frame, command, p1, p2, p3, p4, x, y, z) tuples; returns the MISSION_ACK type."""

        def send(seq: int) -> None:
            frame, cmd, p1, p2, p3, p4, x, y, z = items[seq]
            self.mav.mission_item_int_send(
                1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, M.MAV_MISSION_TYPE_MISSION
            )

        return self.upload_with(len(items), send)

    def download(self) -> list:
        """(frame, command, param1, param2, x, y, z) of every mission item."""
        return [(m.frame, m.command, m.param1, m.param2, m.x, m.y, m.z) for m in self.download_items()]

    def param(self, name: str) -> float:
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.wait("PARAM_VALUE", cond=lambda m: m.param_id == name).param_value

    def param_set(self, name: str, value: float) -> float:
        self.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        return self.wait("PARAM_VALUE", cond=lambda m: m.param_id == name).param_value


MAVPROXY_MODULES = "param,wp,mode,cmdlong,arm,ftp"  # MAVProxy --default-modules


# --- stack -----------------------------------------------------------------------------------------------
@pytest.fixture
def make_stack(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    """make_stack(personality=..., lockstep=..., bus=..., sim_args=..., autopilot_args=...) -> (Stack, ports).

    ports: 'mp' (udpout of the autopilot, where MAVProxy listens) and 'gcs' (udpin of the autopilot)."""
    stacks: list[Stack] = []

    def make(**kw) -> tuple[Stack, dict]:
        mp_port, gcs_port = free_udp_ports(2)
        extra = list(kw.pop("autopilot_args", []))
        cfg = StackConfig(
            hil_port=free_tcp_port,
            gcs_ports=[mp_port],
            bus=kw.pop("bus", mcast_bus),
            lockstep=kw.pop("lockstep", True),
            param_file=str(tmp_path / "params.json"),
            truth_log=str(tmp_path / "truth.npz"),
            status_every=0.25,
            autopilot_args=["--gcs", f"udpin:127.0.0.1:{gcs_port}", *extra],
            **kw,
        )
        s = Stack(cfg)
        stacks.append(s)
        s.start()
        return s, {"mp": mp_port, "gcs": gcs_port, "truth": tmp_path / "truth.npz", "tmp": tmp_path}

    yield make
    for s in stacks:
        s.stop()


def geo(north: float, east: float) -> tuple[int, int]:
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(north, east, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def wp(north: float, east: float, depth: float, hold_s: float = 0.0, radius: float = 0.5) -> tuple:
    """A NAV_WAYPOINT item with NaN in the unused params (yaw), as MAVSDK sends it."""
    x, y = geo(north, east)
    return (REL_INT, M.MAV_CMD_NAV_WAYPOINT, hold_s, radius, 0.0, NAN, x, y, -depth)


def change_speed(speed: float) -> tuple:
    """DO_CHANGE_SPEED between waypoints (MAVSDK sends one when speed_m_s is set)."""
    return (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, speed, -1.0, 0.0, 0, 0, NAN)


def mode_lines(stack: Stack) -> list[tuple[float, str, int]]:
    """(loop time s, mode, armed) from the autopilot's status lines."""
    rx = re.compile(r"t=\s*([-\d.]+)s mode=(\w+) armed=(\d)")
    out = []
    for ln in stack.autopilot.output().splitlines():
        m = rx.search(ln)
        if m:
            out.append((float(m.group(1)), m.group(2), int(m.group(3))))
    return out


def first_time(stack: Stack, mode: str, armed: int = 1) -> float:
    for t, m, a in mode_lines(stack):
        if m == mode and a == armed:
            return t
    raise AssertionError(f"autopilot never reported mode={mode} armed={armed}:\n{stack.autopilot.output()}")


def truth(path) -> tuple[np.ndarray, np.ndarray]:
    data = np.load(path)
    return data["t"], data["eta"]


# --- MAVProxy, ardusub -----------------------------------------------------------------------------------
def test_mavproxy_ardusub_whole_stack(make_stack):
    """MAVProxy detects the vehicle, shows ArduSub modes, lists the mission and all parameters within 3 s of
    its first heartbeat; `arm throttle` + `mode ALT_HOLD` holds the depth (judged on the truth log)."""
    s, ports = make_stack(personality="ardusub")
    gcs = Gcs(ports["gcs"])
    mission = [wp(0, 0, 0), wp(3.0, 0.0, 1.0), change_speed(0.4), wp(3.0, 2.0, 1.5)]  # item 0 = home
    try:
        assert gcs.upload(mission) == M.MAV_MISSION_ACCEPTED
        gcs.wait_armable()
        gcs.mav.param_request_read_send(1, 1, b"CTRL_TYPE", -1)
        n_params = gcs.wait("PARAM_VALUE").param_count
    finally:
        gcs.close()
    mp = MavProxy(ports["mp"], str(ports["tmp"]), MAVPROXY_MODULES)
    try:
        t_hb, _ = mp.wait_for(r"Detected vehicle 1:1", 15)
        mp.wait_for(r"Mode MANUAL", 5)
        t_par, m = mp.wait_for(r"Received (\d+) parameters", 5)
        dt = t_par - t_hb
        print(f"MAVProxy on the whole stack: {m.group(1)} parameters {dt:.2f} s after the first heartbeat")
        assert int(m.group(1)) == n_params
        assert dt < 3.0, f"parameters took {dt:.2f} s after the first heartbeat (issue 3: within 3 s)"
        n = mp.send("param show PID_KP_Z")
        mp.wait_for(r"PID_KP_Z\s+[\d.]+", 3, n)
        n = mp.send("wp list")
        mp.wait_for(rf"Requesting {len(mission)} waypoints", 5, n)
        lat, lon = geo(3.0, 2.0)
        # MAVProxy prints "command frame lat lon alt p1.. cur auto": the last waypoint, as uploaded
        mp.wait_for(rf"^16 6 {lat * 1e-7:.7f}0* {lon * 1e-7:.7f}0* -1\.5", 5, n)
        mp.wait_for(r"^178 2 .* p2=0\.4", 5, n)  # DO_CHANGE_SPEED (frame MISSION) kept in place
        n = mp.send("arm throttle")
        mp.wait_for(r"\bARMED\b", 5, n)
        n = mp.send("mode ALT_HOLD")
        mp.wait_for(r"ALT_HOLD>", 5, n)
        deadline = time.monotonic() + 30.0  # hold for 9 s of vehicle time (lockstep: faster than wall time)
        while time.monotonic() < deadline:
            held = [t for t, mo, a in mode_lines(s) if mo == "DEPTH_HOLD" and a == 1]
            if held and held[-1] - held[0] >= 9.0:
                break
            time.sleep(0.2)
        n = mp.send("mode MANUAL")
        mp.wait_for(r"MANUAL>", 5, n)
    finally:
        mp.stop()
    t_hold = first_time(s, "DEPTH_HOLD")
    t_end = [t for t, mo, a in mode_lines(s) if mo == "DEPTH_HOLD"][-1]
    s.stop()
    t, eta = truth(ports["truth"])
    sel = (t >= t_hold + 2.0) & (t <= t_end)
    assert t_end - t_hold > 6.0 and sel.sum() > 100, (t_hold, t_end)
    depth = eta[sel, 2]
    spread = float(depth.max() - depth.min())
    print(
        f"ALT_HOLD: depth {depth.mean():.3f} m held within {spread * 100:.1f} cm "
        f"over {t_end - t_hold - 2:.1f} s"
    )
    assert spread < 0.05, f"depth wandered {spread:.3f} m in ALT_HOLD"


# --- parameters: persistence, CTRL_TYPE / --controller ------------------------------------------------
def test_params_survive_autopilot_restart(make_stack):
    """A PID gain set by PARAM_SET is still there after only the autopilot process restarted."""
    s, ports = make_stack()
    gcs = Gcs(ports["gcs"])
    try:
        gcs.heartbeat()
        default = gcs.param("PID_KP_Z")
        new = round(default * 1.5 + 1.0, 3)
        assert gcs.param_set("PID_KP_Z", new) == pytest.approx(new, rel=1e-6)
    finally:
        gcs.close()
    sim_pid = s.sim.pid
    s.autopilot.stop()
    s.start_autopilot()
    assert s.sim.alive() and s.sim.pid == sim_pid
    gcs = Gcs(ports["gcs"])
    try:
        gcs.heartbeat()
        assert gcs.param("PID_KP_Z") == pytest.approx(new, rel=1e-6)
        assert gcs.param("PID_KP_X") != pytest.approx(new, rel=1e-6)
    finally:
        gcs.close()


def test_ctrl_type_param_and_controller_flag(make_stack, tmp_path):
    """CTRL_TYPE names the controllers; an unknown index is refused (value unchanged, STATUSTEXT says why);
    --controller with an unknown name exits 2 listing the known ones."""
    from autopilot.control.registry import available_controllers

    names = available_controllers()
    s, ports = make_stack()
    gcs = Gcs(ports["gcs"])
    try:
        gcs.heartbeat()
        assert gcs.param("CTRL_TYPE") == float(names.index("pid"))
        for bad in (len(names), len(names) + 3.0, -1.0, NAN):
            assert gcs.param_set("CTRL_TYPE", bad) == float(names.index("pid"))
        gcs.wait("STATUSTEXT", cond=lambda m: "CTRL_TYPE" in m.text)
        assert gcs.param_set("CTRL_TYPE", float(names.index("pid"))) == float(names.index("pid"))
        assert gcs.heartbeat() is not None and s.autopilot.alive()
    finally:
        gcs.close()
    out = subprocess.run(
        [sys.executable, "-m", "autopilot", "--controller", "no-such-ctrl", "--bus", "none"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "no-such-ctrl" in out.stderr and all(n in out.stderr for n in names)


def test_ctrl_type_doc_lists_controllers(free_udp_port, free_tcp_port, tmp_path):
    """The CTRL_TYPE spec's doc lists 'index=name' of every registered controller (param metadata)."""
    from autopilot.control.registry import available_controllers

    app = bare_app(free_tcp_port, free_udp_port, tmp_path)
    try:
        doc = app.gcs.params.spec("CTRL_TYPE").doc
        for i, n in enumerate(available_controllers()):
            assert f"{i}={n}" in doc
    finally:
        app.close()


# --- bad input on the real autopilot --------------------------------------------------------------------
def _state(gcs: Gcs) -> tuple[int, int]:
    hb = gcs.heartbeat()
    return hb.custom_mode, hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_bad_input_leaves_state_and_mission(make_stack):
    """Malformed and unknown MAVLink, bad commands and bad mission items: the right error ACK each, no crash,
    armed state, mode and the stored mission unchanged (downloaded back)."""
    s, ports = make_stack()
    gcs = Gcs(ports["gcs"])
    try:
        gcs.wait_armable()
        mission = [wp(2.0, 0.0, 1.0), change_speed(0.3), wp(2.0, 2.0, 1.0)]
        assert gcs.upload(mission) == M.MAV_MISSION_ACCEPTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 2, 0) == M.MAV_RESULT_ACCEPTED  # PX4 ALTCTL
        before_state, before_mission = _state(gcs), gcs.download()
        assert before_state[1]

        # malformed bytes, a bad CRC, an unknown message id, a truncated frame
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        frame = bytearray(good.pack(M.MAVLink(None, srcSystem=255, srcComponent=190)))
        bad_crc = bytes(frame[:-2]) + bytes([frame[-2] ^ 0xFF, frame[-1]])  # a disarm with a wrong CRC
        unknown = bytes([0xFD, 4, 0, 0, 7, 255, 190, 0x50, 0xC3, 0x00, 1, 2, 3, 4, 0x12, 0x34])  # id 50000
        for junk in (b"\x00" * 40, b"\xfd\xff" + bytes(range(200)), bad_crc, unknown, bytes(frame[:9])):
            raw.sendto(junk, ("127.0.0.1", ports["gcs"]))
        raw.close()

        cmds = [  # (command, params, expected result)
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (0.5,), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_MODE, (1, NAN, 0), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_MODE, (1, 99, 0), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_MODE, (1, 4, 77), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_MODE, (0, 4, 4), M.MAV_RESULT_DENIED),  # custom-mode flag missing
            (M.MAV_CMD_MISSION_START, (-3, 0), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_MISSION_START, (17, 0), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_MISSION_CURRENT, (1e9,), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_CHANGE_SPEED, (1, NAN, -1), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_CHANGE_SPEED, (1, -5, -1), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1000), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, NAN, 10.0, 0.0), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, 95.0, 10.0, 0.0), M.MAV_RESULT_DENIED),
            (M.MAV_CMD_REQUEST_MESSAGE, (-1,), M.MAV_RESULT_DENIED),
            (31999, (), M.MAV_RESULT_UNSUPPORTED),
        ]
        for cmd, params, expected in cmds:
            assert gcs.command(cmd, *params) == expected, (cmd, params)
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, NAN, 0) == M.MAV_RESULT_DENIED  # still answering

        x, y = geo(1.0, 1.0)
        bad_items = [  # (item, expected MISSION_ACK)
            ((M.MAV_FRAME_BODY_FRD, M.MAV_CMD_NAV_WAYPOINT, 0, 0.5, 0, NAN, x, y, -1.0), "UNSUPPORTED_FRAME"),
            ((REL_INT, 31000, 0, 0, 0, 0, x, y, -1.0), "UNSUPPORTED"),
            ((REL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 0.5, 0, NAN, 950_000_000, y, -1.0), "INVALID_PARAM5_X"),
            ((REL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 0.5, 0, NAN, x, 1_900_000_000, -1.0), "INVALID_PARAM6_Y"),
            ((REL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 0.5, 0, NAN, x, y, NAN), "INVALID_PARAM7"),
            ((REL_INT, M.MAV_CMD_NAV_WAYPOINT, -4, 0.5, 0, NAN, x, y, -1.0), "INVALID_PARAM1"),
            ((M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, NAN, -1, 0, 0, 0, 0), "INVALID_PARAM2"),
        ]
        for item, code in bad_items:
            got = gcs.upload([wp(1.0, 0.0, 1.0), item])
            assert got == getattr(M, f"MAV_MISSION_{code}"), (item, got)
        assert any("Mission rejected" in t for t in gcs.texts)

        assert _state(gcs) == before_state
        assert _same_items(gcs.download(), before_mission)
        assert s.autopilot.alive() and s.sim.alive()
    finally:
        gcs.close()


def _same_items(a: list, b: list) -> bool:
    """Equal item lists, NaN == NaN."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            if not (u == v or (isinstance(u, float) and math.isnan(u) and math.isnan(v))):
                return False
    return True


# --- COMMAND_ACK latency -------------------------------------------------------------------------------
@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_command_ack_latency(make_stack, lockstep):
    """COMMAND_ACK latency of the real autopilot (issue 3: commands answered within 100 ms); printed p50/p99,
    asserted only for sanity (every command answered, p99 well under a second)."""
    _s, ports = make_stack(lockstep=lockstep)
    gcs = Gcs(ports["gcs"])
    lat = []
    try:
        gcs.heartbeat()
        for i in range(150):
            cmd = M.MAV_CMD_GET_MESSAGE_INTERVAL if i % 2 else M.MAV_CMD_REQUEST_MESSAGE
            p1 = M.MAVLINK_MSG_ID_ATTITUDE if i % 2 else M.MAVLINK_MSG_ID_HEARTBEAT
            t0 = time.perf_counter()
            gcs.mav.command_long_send(1, 1, cmd, i % 256, p1, NAN, NAN, NAN, NAN, NAN, NAN)
            ack = gcs.wait("COMMAND_ACK", 5.0, cond=lambda m, cmd=cmd: m.command == cmd)
            lat.append(time.perf_counter() - t0)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            time.sleep(0.005)
    finally:
        gcs.close()
    ms = np.array(lat) * 1e3
    p50, p99 = np.percentile(ms, [50, 99])
    mode = "lockstep" if lockstep else "real time"
    print(
        f"COMMAND_ACK latency ({mode}, n={len(ms)}): p50 {p50:.1f} ms, p99 {p99:.1f} ms, "
        f"max {ms.max():.1f} ms"
    )
    assert p99 < 1000.0


# --- missions over both thruster paths, ESC telemetry -----------------------------------------------------
WP_A, WP_B = (1.5, 0.0, 0.8), (1.5, 1.2, 1.2)  # NED (north, east, depth) m
HOME_DECOY = (0.0, 8.0)  # ardusub item 0 (home) placed away from the vehicle: it must not be flown to


def _fly(gcs: Gcs, items: list[tuple], last_seq: int, timeout: float = 40.0) -> list:
    """Arm, start the mission, collect every message until MISSION_ITEM_REACHED(last_seq)."""
    assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
    gcs.wait_armable()
    got = []
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # a second of disarmed telemetry first
        m = gcs.recv(0.05)
        if m is not None:
            got.append((time.monotonic(), False, m))
    # NaN in the unused params of the commands, as real clients send them
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == 0
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0, NAN, NAN, NAN, NAN, NAN) == 0
    deadline = time.monotonic() + timeout
    last_hb = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() - last_hb > 0.5:
            gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_hb = time.monotonic()
        m = gcs.recv(0.05)
        if m is None:
            continue
        got.append((time.monotonic(), True, m))
        if m.get_type() == "MISSION_ITEM_REACHED" and m.seq == last_seq:
            gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            return got
    raise AssertionError(f"mission item {last_seq} not reached in {timeout} s; texts {gcs.texts[-5:]}")


def _closest(truth_file, ned) -> float:
    _, eta = truth(truth_file)
    return float(np.min(np.linalg.norm(eta[:, : len(ned)] - np.array(ned), axis=1)))


def _esc_pairs(got: list, personality: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(armed flag, command c_i, rpm) per ESC sample, the command from the newest SERVO_OUTPUT_RAW."""
    cmds = None
    armed_l, c_l, rpm_l = [], [], []
    for _, armed, m in got:
        t = m.get_type()
        if t == "SERVO_OUTPUT_RAW":
            cmds = [(getattr(m, f"servo{i}_raw") - 1500) / 400.0 for i in range(1, 9)]
            continue
        if cmds is None:
            continue
        if t.startswith("ESC_TELEMETRY_"):
            first = int(t.split("_")[2]) - 1
            rpms = list(m.rpm)
        elif t == "UNKNOWN_291":
            data = bytes(m.data)
            st = decode_esc_status(data[10 : 10 + data[1]])
            first, rpms = st.index, list(st.rpm)
        else:
            continue
        for k, r in enumerate(rpms):
            if first + k < 8:
                armed_l.append(armed)
                c_l.append(cmds[first + k])
                rpm_l.append(r)
    return np.array(armed_l), np.array(c_l), np.array(rpm_l, dtype=float)


@pytest.mark.parametrize("personality", ["ardusub", "px4"])
def test_mission_over_can_with_esc_telemetry(make_stack, personality):
    """A short mission over DroneCAN; esc.Status comes back as ESC telemetry (ArduSub ESC_TELEMETRY_1_TO_4,
    PX4 ESC_STATUS hand-encoded) whose rpm follows the commanded thrust. ArduSub convention: item 0 is home
    (a decoy away from the vehicle, never flown to); PX4: item 0 is the first waypoint."""
    s, ports = make_stack(personality=personality)
    gcs = Gcs(ports["gcs"])
    items = [wp(*WP_A), change_speed(0.5), wp(*WP_B)]
    if personality == "ardusub":
        items = [wp(*HOME_DECOY, 0.0), *items]
    try:
        gcs.heartbeat()
        got = _fly(gcs, items, len(items) - 1)
    finally:
        gcs.close()
    s.stop()
    assert _closest(ports["truth"], WP_A) < 0.5 and _closest(ports["truth"], WP_B) < 0.5
    if personality == "ardusub":
        assert _closest(ports["truth"], (*HOME_DECOY,)) > 5.0, "flew to the home item"
    armed, c, rpm = _esc_pairs(got, personality)
    assert len(rpm) > 40, f"too few ESC telemetry samples ({len(rpm)})"
    assert np.all(rpm[~armed] == 0), "rpm while disarmed"
    a_c, a_rpm = c[armed], rpm[armed]
    assert np.any(np.abs(a_rpm) > 100)
    if personality == "px4":  # signed rpm: the direction follows the command too
        r = float(np.corrcoef(a_c, a_rpm)[0, 1])
    else:  # ESC_TELEMETRY rpm is unsigned
        r = float(np.corrcoef(np.abs(a_c), a_rpm)[0, 1])
    print(f"{personality}: {len(a_rpm)} ESC samples armed, corr(command, rpm) = {r:.3f}")
    assert r > 0.8


def test_mission_over_hil_actuator_controls(make_stack):
    """--bus none, autopilot --output mavlink, sim --actuators mavlink: the thrusters are driven by
    HIL_ACTUATOR_CONTROLS alone and the mission is flown (truth log)."""
    s, ports = make_stack(
        bus="none", sim_args=["--actuators", "mavlink"], autopilot_args=["--output", "mavlink"]
    )
    gcs = Gcs(ports["gcs"])
    items = [wp(*WP_A), change_speed(0.5), wp(*WP_B)]
    try:
        gcs.heartbeat()
        _fly(gcs, items, len(items) - 1)
    finally:
        gcs.close()
    s.stop()
    sim_out = s.sim.output()
    assert "src=mavlink" in sim_out and "src=can" not in sim_out, sim_out[-1500:]
    assert _closest(ports["truth"], WP_A) < 0.5 and _closest(ports["truth"], WP_B) < 0.5


def test_mission_set_current_and_item0_conventions(make_stack):
    """MISSION_SET_CURRENT and DO_SET_MISSION_CURRENT move the current item (MISSION_CURRENT answers); a bad
    seq is refused and changes nothing. A PX4 mission's item 0 is a waypoint and downloads as uploaded."""
    _s, ports = make_stack()
    gcs = Gcs(ports["gcs"])
    items = [wp(*WP_A), change_speed(0.5), wp(*WP_B)]
    try:
        gcs.heartbeat()
        assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
        gcs.mav.mission_set_current_send(1, 1, 2)
        assert gcs.wait("MISSION_CURRENT", cond=lambda m: m.seq == 2).total == 3
        gcs.mav.mission_set_current_send(1, 1, 99)
        gcs.wait("STATUSTEXT", cond=lambda m: "Set current denied" in m.text)
        assert gcs.wait("MISSION_CURRENT").seq == 2
        assert gcs.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 0, NAN, NAN, NAN, NAN, NAN, NAN) == 0
        assert gcs.wait("MISSION_CURRENT", cond=lambda m: m.seq == 0).seq == 0
        down = gcs.download()
        assert (
            len(down) == 3
            and down[0][1] == M.MAV_CMD_NAV_WAYPOINT
            and down[1][1] == M.MAV_CMD_DO_CHANGE_SPEED
        )
        assert (down[0][4], down[0][5]) == geo(*WP_A[:2])
    finally:
        gcs.close()


def test_prearm_state_on_the_wire(make_stack):
    """SYS_STATUS reports the pre-arm checks (MAV_SYS_STATUS_PREARM_CHECK) and the navfix (VISION_POSITION);
    once they are healthy arming is accepted."""
    _s, ports = make_stack()
    gcs = Gcs(ports["gcs"])
    try:
        m = gcs.wait("SYS_STATUS")
        present = m.onboard_control_sensors_present
        assert present & M.MAV_SYS_STATUS_PREARM_CHECK and present & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        m = gcs.wait_armable()
        assert m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        assert m.onboard_control_sensors_health & M.MAV_SYS_STATUS_AHRS
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        gcs.close()


def test_arming_refused_without_sensors(free_udp_port, free_tcp_port, tmp_path):
    """The real AutopilotApp with no simulator behind it (GCS face serviced by hand): PREARM_CHECK unhealthy,
    ARM denied with the reasons in a STATUSTEXT, state unchanged."""
    app = bare_app(free_tcp_port, free_udp_port, tmp_path)
    gcs = Gcs(free_udp_port)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            app._service(time.monotonic())
            time.sleep(0.002)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        m = gcs.wait("SYS_STATUS")
        assert not m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
        text = gcs.wait_text("Arming denied", "IMU", "pressure", "navigation fix")
        assert len(text) > 50  # sent in STATUSTEXT chunks, reassembled whole
        assert not gcs.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        stop.set()
        th.join(2)
        gcs.close()
        app.close()


def test_controller_flag_and_ctrl_type_switch(make_stack):
    """--controller picks the controller (CTRL_TYPE reads its index); PARAM_SET CTRL_TYPE switches to another
    one at run time, whose gains then appear as parameters."""
    from autopilot.control.registry import available_controllers

    names = available_controllers()
    others = [n for n in names if n != "pid"]
    if not others:
        pytest.skip("only the pid controller is registered")
    other = others[0]
    s, ports = make_stack(controller=other)
    assert f"controller {other}" in s.autopilot.output()
    gcs = Gcs(ports["gcs"])
    try:
        gcs.heartbeat()
        gcs.mav.param_request_read_send(1, 1, b"CTRL_TYPE", -1)
        before = gcs.wait("PARAM_VALUE", cond=lambda m: m.param_id == "CTRL_TYPE")
        assert before.param_value == float(names.index(other))
        assert gcs.param_set("CTRL_TYPE", float(names.index("pid"))) == float(names.index("pid"))
        gcs.mav.param_request_read_send(1, 1, b"PID_KP_Z", -1)
        after = gcs.wait("PARAM_VALUE", cond=lambda m: m.param_id == "PID_KP_Z")
        assert after.param_value > 0 and after.param_count > before.param_count  # the pid gains were added
        assert gcs.heartbeat() is not None and s.autopilot.alive()
    finally:
        gcs.close()
