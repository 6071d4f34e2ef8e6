"""Acceptance of the GCS face: MAVSDK (native and gRPC), MAVProxy and a raw pymavlink client against the
kinematic stand-in vehicle (autopilot.gcs.standin) running as a real process on free loopback ports."""

from __future__ import annotations

import asyncio
import math
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from tests.integration.clients import (
    MavProxy,
    PymavlinkGcs,
    first_helper,
    geo_mission_items,
    grpc_drone,
    grpc_mission_items,
    mavsdk_autopilot,
)

pytestmark = pytest.mark.integration

LAT0, LON0 = 63.4389, 10.3990


def start_standin(spawn, endpoints: list[str], personality: str = "px4", param_file: str | None = None):
    args = ["-m", "autopilot.gcs.standin", "--personality", personality, "--duration", "120"]
    for e in endpoints:
        args += ["--endpoint", e]
    if param_file:
        args += ["--param-file", param_file]
    p = spawn(*args, name=f"standin-{personality}")
    p.wait_for("GCS face ready", timeout=20)
    return p


class RawGcs(PymavlinkGcs):
    """A pymavlink GCS (sysid 255) talking to the stand-in through its udpin endpoint."""

    timeout_s = 3.0

    def wait(self, mtype: str | list[str], timeout: float = 3.0, cond=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send_heartbeat()
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=0.2)
            if m is not None and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} in {timeout} s")

    def upload(self, items: list[tuple[float, float, float]]) -> int:
        """Upload waypoints (lat, lon, alt); returns the MISSION_ACK type."""

        def send(seq: int) -> None:
            lat, lon, alt = items[seq]
            self.mav.mission_item_int_send(
                1,
                1,
                seq,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                M.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0,
                1.0,
                0,
                math.nan,
                int(lat * 1e7),
                int(lon * 1e7),
                alt,
            )

        return self.upload_with(len(items), send)

    def download(self) -> list:
        return self.download_items()

    def heartbeat(self):
        return self.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)


WAYPOINTS = [(LAT0 + i * 1e-5, LON0 + i * 2e-5, -2.0 - i) for i in range(4)]


# --- MAVSDK ---
_first = first_helper(8.0)


async def _mavsdk_native(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan
    from mavsdk.plugins.telemetry import FlightMode

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=10.0) as system:
        assert system is not None
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        out["position"] = await _first(tel.subscribe_position())
        out["attitude"] = await _first(tel.subscribe_attitude_euler())
        out["armed0"] = await _first(tel.subscribe_armed())
        out["mode0"] = await _first(tel.subscribe_flight_mode())
        items = geo_mission_items(WAYPOINTS, 0.5, 1.0, is_fly_through=True)
        await mis.upload_mission(MissionPlan(items))
        out["downloaded"] = (await mis.download_mission()).mission_items
        await act.arm()
        out["armed"] = await _first(tel.subscribe_armed(), lambda a: a)
        await act.hold()
        out["hold"] = await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD)
        await mis.start_mission()
        out["mission"] = await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.MISSION)
        await act.disarm()
        out["disarmed"] = await _first(tel.subscribe_armed(), lambda a: not a)
    return out


async def _mavsdk_grpc(port: int, grpc_port: int) -> dict:
    from mavsdk_grpc.mission import MissionPlan
    from mavsdk_grpc.telemetry import FlightMode

    out: dict = {}
    async with grpc_drone(port, grpc_port, connect_timeout_s=15) as drone:
        out["position"] = await _first(drone.telemetry.position())
        out["attitude"] = await _first(drone.telemetry.attitude_euler())
        out["mode0"] = await _first(drone.telemetry.flight_mode())
        items = grpc_mission_items(WAYPOINTS, 0.5, True, 1.0)
        await drone.mission.upload_mission(MissionPlan(items))
        out["downloaded"] = (await drone.mission.download_mission()).mission_items
        await drone.action.arm()
        out["armed"] = await _first(drone.telemetry.armed(), lambda a: a)
        await drone.action.hold()
        out["hold"] = await _first(drone.telemetry.flight_mode(), lambda f: f == FlightMode.HOLD)
        await drone.mission.start_mission()
        out["mission"] = await _first(drone.telemetry.flight_mode(), lambda f: f == FlightMode.MISSION)
    return out


def _check_mavsdk_result(out: dict) -> None:
    assert out["position"].latitude_deg == pytest.approx(LAT0, abs=1e-5)
    assert out["position"].longitude_deg == pytest.approx(LON0, abs=1e-5)
    assert math.isfinite(out["attitude"].yaw_deg)
    assert out["mode0"].name == "MANUAL"
    got = [(i.latitude_deg, i.longitude_deg, i.relative_altitude_m) for i in out["downloaded"]]
    assert len(got) == 4
    for (lat, lon, alt), (glat, glon, galt) in zip(WAYPOINTS, got):
        assert glat == pytest.approx(lat, abs=2e-7) and glon == pytest.approx(lon, abs=2e-7)
        assert galt == pytest.approx(alt, abs=1e-3)
    assert out["armed"] is True


def test_mavsdk_native(spawn, free_udp_ports):
    (port,) = free_udp_ports(1)
    start_standin(spawn, [f"udpout:127.0.0.1:{port}"])
    out = asyncio.run(asyncio.wait_for(_mavsdk_native(port), 28))
    _check_mavsdk_result(out)
    assert out["armed0"] is False and out["disarmed"] is False


def test_mavsdk_grpc(spawn, free_udp_ports, free_tcp_port):
    (port,) = free_udp_ports(1)
    start_standin(spawn, [f"udpout:127.0.0.1:{port}"])
    out = asyncio.run(asyncio.wait_for(_mavsdk_grpc(port, free_tcp_port), 28))
    _check_mavsdk_result(out)


# --- MAVProxy ---
MAVPROXY_MODULES = "param,wp,mode,cmdlong,ftp"  # MAVProxy --default-modules


@pytest.mark.parametrize(
    "personality, mode_cmd, mode_name",
    [("px4", None, "POSCTL"), ("ardusub", "mode ALT_HOLD", "ALT_HOLD")],
)
def test_mavproxy(spawn, free_udp_ports, tmp_path, personality, mode_cmd, mode_name):
    mp_port, in_port = free_udp_ports(2)
    start_standin(spawn, [f"udpout:127.0.0.1:{mp_port}", f"udpin:127.0.0.1:{in_port}"], personality)
    raw = RawGcs(in_port)
    try:
        assert raw.upload(WAYPOINTS) == M.MAV_MISSION_ACCEPTED
    finally:
        raw.close()
    mp = MavProxy(mp_port, str(tmp_path), MAVPROXY_MODULES)
    try:
        mp.wait_text("Detected vehicle 1:1", 10)
        mp.wait_text("Mode MANUAL", 5)
        # parameters arrive within 3 s of connecting (FTP NAK -> PARAM_REQUEST_LIST fallback at once)
        t_params = mp.wait_text("Received 6 parameters", 3)
        print(f"MAVProxy ({personality}): all parameters {t_params:.2f} s after the mode line")
        n = len(mp.lines)
        mp.send("param show CTRL_KP")
        mp.wait_text("CTRL_KP", 3, n)
        n = len(mp.lines)
        mp.send("wp list")
        mp.wait_text("Requesting 4 waypoints", 5, n)
        mp.wait_text("16 6 63.4389300000", 5, n)  # the 4th waypoint, 5 m deep
        n = len(mp.lines)
        if mode_cmd:
            mp.send(mode_cmd)
        else:
            # MAVProxy 1.8.75's `mode` command cannot set PX4 modes (it hands pymavlink a tuple): switch from
            # another GCS and check that MAVProxy shows the PX4 mode name
            raw = RawGcs(in_port)
            try:
                assert raw.command(M.MAV_CMD_DO_SET_MODE, 1, 3, 0) == M.MAV_RESULT_ACCEPTED
            finally:
                raw.close()
        mp.wait_text(f"{mode_name}>", 5, n)
    finally:
        mp.stop()


# --- persistence, bad input ---
def test_params_survive_restart(spawn, free_udp_ports, tmp_path):
    (port,) = free_udp_ports(1)
    pfile = str(tmp_path / "params.json")
    p = start_standin(spawn, [f"udpin:127.0.0.1:{port}"], param_file=pfile)
    raw = RawGcs(port)
    raw.heartbeat()
    raw.mav.param_set_send(1, 1, b"CTRL_KP", 7.5, M.MAV_PARAM_TYPE_REAL32)
    assert raw.wait("PARAM_VALUE", cond=lambda m: m.param_id == "CTRL_KP").param_value == pytest.approx(7.5)
    raw.mav.param_set_send(1, 1, b"CTRL_KP", 1e6, M.MAV_PARAM_TYPE_REAL32)  # out of range: refused
    assert raw.wait("PARAM_VALUE", cond=lambda m: m.param_id == "CTRL_KP").param_value == pytest.approx(7.5)
    assert "out of range" in raw.wait("STATUSTEXT").text
    raw.close()
    p.stop()
    start_standin(spawn, [f"udpin:127.0.0.1:{port}"], param_file=pfile)
    raw = RawGcs(port)
    raw.heartbeat()
    raw.mav.param_request_read_send(1, 1, b"CTRL_KP", -1)
    assert raw.wait("PARAM_VALUE", cond=lambda m: m.param_id == "CTRL_KP").param_value == pytest.approx(7.5)
    raw.close()


def test_bad_input_leaves_state(spawn, free_udp_ports):
    (port,) = free_udp_ports(1)
    start_standin(spawn, [f"udpin:127.0.0.1:{port}"])
    raw = RawGcs(port)
    try:
        raw.heartbeat()
        assert raw.upload(WAYPOINTS) == M.MAV_MISSION_ACCEPTED
        # garbage, a truncated frame and an unknown message id
        raw.conn.write(b"\x00\xff garbage \xfd\x09\x00")
        raw.conn.write(bytes([0xFD, 4, 0, 0, 7, 255, 190, 0x39, 0x30, 0x00, 1, 2, 3, 4, 0, 0]))
        assert raw.command(M.MAV_CMD_COMPONENT_ARM_DISARM, math.nan) == M.MAV_RESULT_DENIED
        assert raw.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 7.0) == M.MAV_RESULT_DENIED
        assert raw.command(M.MAV_CMD_DO_SET_MODE, 1, math.nan) == M.MAV_RESULT_DENIED
        assert raw.command(M.MAV_CMD_DO_SET_MODE, 1, 99, 0) == M.MAV_RESULT_DENIED
        assert raw.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, math.inf) == M.MAV_RESULT_DENIED
        assert raw.command(31999) == M.MAV_RESULT_UNSUPPORTED
        hb = raw.heartbeat()
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == 1 << 16  # still PX4 MANUAL
        # an invalid item in a new upload: right error, old mission kept
        raw.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
        raw.wait("MISSION_REQUEST_INT", cond=lambda m: m.seq == 0)
        raw.mav.mission_item_int_send(
            1,
            1,
            0,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            1,
            0,
            0,
            int(95e7),
            int(LON0 * 1e7),
            -3,
        )
        assert raw.wait("MISSION_ACK").type == M.MAV_MISSION_INVALID_PARAM5_X
        assert [m.z for m in raw.download()] == pytest.approx([w[2] for w in WAYPOINTS])
        # the vehicle still answers normally
        assert raw.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert raw.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        raw.close()


# --- in-process server over real loopback sockets ---
class InProcess:
    """GcsServer in this process, a pymavlink GCS on a udpin endpoint of it; `pump` drives both."""

    def __init__(self, port: int, **cfg) -> None:
        from autopilot.gcs.server import GcsConfig, GcsServer
        from autopilot.gcs.standin import vehicle_params

        self.server = GcsServer(GcsConfig(endpoints=[f"udpin:127.0.0.1:{port}"], **cfg))
        vehicle_params(self.server)
        self.gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )

    def pump(self, seconds: float, view=None) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            self.server.poll(time.monotonic(), view)
            while (m := self.gcs.recv_match(blocking=False)) is not None:
                out.append(m)
            time.sleep(0.002)
        return out

    def close(self) -> None:
        self.gcs.close()
        self.server.close()


def test_ftp_ping_timesync_params_intervals(free_udp_ports):
    from autopilot.gcs.view import VehicleView

    (port,) = free_udp_ports(1)
    ip = InProcess(port)
    mav = ip.gcs.mav
    try:
        mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        ip.pump(0.1)
        # MAVLink FTP OpenFileRO "@PARAM/param.pck" -> NAK FileNotFound with seq + 1, req_opcode echoed
        name = b"@PARAM/param.pck"
        hdr = struct.pack("<HBBBBBBI", 41, 0, 4, len(name), 0, 0, 0, 0) + name
        mav.file_transfer_protocol_send(0, 1, 1, list(hdr.ljust(251, b"\0")))
        mav.ping_send(123456, 7, 0, 0)
        mav.timesync_send(0, 987654321)
        mav.param_request_read_send(1, 1, b"", 2)
        mav.command_long_send(
            1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0
        )
        mav.command_long_send(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        )
        view = VehicleView(status_texts=[(M.MAV_SEVERITY_INFO, "hello from the loop")])
        got = ip.pump(0.3, view)
        ftp = next(m for m in got if m.get_type() == "FILE_TRANSFER_PROTOCOL")
        seq, _sess, opcode, size, req = struct.unpack("<HBBBB", bytes(ftp.payload[:6]))
        assert (seq, opcode, size, req, ftp.payload[12]) == (42, 129, 1, 4, 10)
        assert ftp.target_system == 255 and ftp.target_component == 190
        ping = next(m for m in got if m.get_type() == "PING")
        assert (ping.time_usec, ping.seq, ping.target_system) == (123456, 7, 255)
        ts = next(m for m in got if m.get_type() == "TIMESYNC")
        assert ts.ts1 == 987654321 and ts.tc1 > 0
        pv = next(m for m in got if m.get_type() == "PARAM_VALUE")
        assert pv.param_index == 2 and pv.param_id == ip.server.params.name_at(2)
        av = next(m for m in got if m.get_type() == "AUTOPILOT_VERSION")
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert any(m.get_type() == "STATUSTEXT" and m.text == "hello from the loop" for m in got)
        later = ip.pump(0.3, view)
        assert not any(m.get_type() == "ATTITUDE" for m in later)  # interval -1 stopped the stream
        assert any(m.get_type() == "ATTITUDE_QUATERNION" for m in later)
        # ack latency, printed (no timing assert): COMMAND_LONG -> COMMAND_ACK through the real sockets
        lat = []
        for _ in range(20):
            t0 = time.perf_counter()
            mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            while True:
                ip.server.poll(time.monotonic())
                m = ip.gcs.recv_match(type="COMMAND_ACK", blocking=False)
                if m is not None:
                    break
            lat.append(time.perf_counter() - t0)
        med, top = sorted(lat)[10] * 1e3, max(lat) * 1e3
        print(f"COMMAND_ACK round trip (busy poll): median {med:.2f} ms, max {top:.2f} ms")
        assert ip.server.stats.handler_errors == 0
    finally:
        ip.close()
