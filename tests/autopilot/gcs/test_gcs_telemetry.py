import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.commander import Commander, Home
from autopilot.gcs.personality import get_personality
from autopilot.gcs.telemetry import (
    StreamScheduler,
    TelemetryBuilder,
)
from autopilot.gcs.view import EscTelemetry, VehicleView
from autopilot.types import Mode
from common.frames import euler_to_quat, rot_nb


def test_scheduler_rates_and_interval_changes():
    s = StreamScheduler({"ATTITUDE": 10.0, "HEARTBEAT": 1.0})
    att, hb = M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HEARTBEAT
    counts = {att: 0, hb: 0}
    for k in range(1000):  # 10 s at 100 Hz
        for mid in s.due(k * 0.01):
            counts[mid] += 1
    assert counts[att] == pytest.approx(100, abs=2) and counts[hb] == pytest.approx(10, abs=1)
    assert s.set_interval_us(att, 50000) and s.interval_us(att) == 50000
    assert s.set_interval_us(att, -1) and att not in s.due(100.0)
    assert s.set_interval_us(att, 0) and s.interval_us(att) == 100000
    assert not s.set_interval_us(12345, 1000) and not s.set_interval_us(att, math.nan)


def test_kinematics_helpers():
    q = euler_to_quat(0.1, -0.2, 2.0)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    r = rot_nb(0.0, 0.0, math.pi / 2)
    assert r @ np.array([1.0, 0, 0]) == pytest.approx([0, 1.0, 0], abs=1e-12)  # surge heading east


def test_builders_units_and_flags():
    c = Commander(home=Home(63.0, 10.0, 0.0))
    b = TelemetryBuilder(get_personality("ardusub"), c)
    v = VehicleView(
        time_boot_ms=1234,
        eta=np.array([1, 2, 5.0, 0.1, 0.0, math.pi / 2]),
        nu=np.array([0.5, 0, 0.1, 0, 0, 0.2]),
        lat_deg=63.00001,
        lon_deg=10.00002,
        alt_m=-5.0,
        battery_voltage=15.5,
        esc=[EscTelemetry(1200, 15.9, 2.5, 30)] * 6,
        controller_telemetry={"u8_norm_long_name": 0.5, "bad": "x"},
    )
    (gp,) = b.build("GLOBAL_POSITION_INT", v)
    assert gp.lat == 630000100 and gp.relative_alt == -5000 and gp.hdg == 9000
    assert gp.vy == 50 and gp.vz == 10  # body surge 0.5 m/s heading east -> vy 50 cm/s
    (att,) = b.build("ATTITUDE", v)
    assert att.yaw == pytest.approx(math.pi / 2) and att.yawspeed == pytest.approx(0.2)
    esc = b.build("ESC_TELEMETRY_1_TO_4", v)
    assert [m.get_type() for m in esc] == ["ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8"]
    assert esc[1].rpm == [1200, 1200, 0, 0] and esc[0].voltage[0] == 1590
    (nvf,) = b.build("NAMED_VALUE_FLOAT", v)
    assert nvf.name == "u8_norm_lo" and nvf.value == 0.5
    hb = b.heartbeat()
    assert (
        hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    )
    c.armed, c.mode = True, Mode.DEPTH_HOLD
    hb = b.heartbeat()
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 2 and hb.autopilot == 3
    px4 = TelemetryBuilder(get_personality("px4"), c)
    assert px4.build("ESC_TELEMETRY_1_TO_4", v) == []  # ArduPilot-only message


def test_builders_survive_nan():
    b = TelemetryBuilder(get_personality("px4"), Commander())
    v = VehicleView(eta=np.full(6, np.nan), nu=np.full(6, np.nan), lat_deg=math.nan, alt_m=math.inf)
    for name in ["GLOBAL_POSITION_INT", "VFR_HUD", "GPS_RAW_INT", "LOCAL_POSITION_NED", "ATTITUDE"]:
        for m in b.build(name, v):
            m.pack(M.MAVLink(None))  # encodes without raising


# --- hand-encoded ESC_STATUS / ESC_INFO (common.xml 291 / 290) ------------------------------------------
def _crc_extra(name: str, fields: list[tuple[str, str, int]]) -> int:
    """MAVLink CRC_EXTRA of a definition (fields in wire order: type, name, array length or 0)."""
    from pymavlink.generator import mavcrc

    c = mavcrc.x25crc((name + " ").encode())
    for ftype, fname, alen in fields:
        c.accumulate_str(ftype + " ")
        c.accumulate_str(fname + " ")
        if alen:
            c.accumulate([alen])
    return (c.crc & 0xFF) ^ (c.crc >> 8)


def _check_frame(buf: bytes, msgid: int, crc_extra: int) -> bytes:
    """Validate a MAVLink 2 frame (id, CRC with crc_extra); return its payload."""
    from pymavlink.generator import mavcrc

    assert buf[0] == 0xFD
    n = buf[1]
    assert int.from_bytes(buf[7:10], "little") == msgid
    crc = mavcrc.x25crc(buf[1 : 10 + n])
    crc.accumulate([crc_extra])
    assert int.from_bytes(buf[10 + n : 12 + n], "little") == crc.crc
    return buf[10 : 10 + n]


def test_esc_message_crc_extras_match_common_xml():
    from autopilot.gcs import esc_messages as em

    status = [("uint64_t", "time_usec", 0), ("int32_t", "rpm", 4), ("float", "voltage", 4)]
    status += [("float", "current", 4), ("uint8_t", "index", 0)]
    info = [("uint64_t", "time_usec", 0), ("uint32_t", "error_count", 4), ("uint16_t", "counter", 0)]
    info += [("uint16_t", "failure_flags", 4), ("int16_t", "temperature", 4), ("uint8_t", "index", 0)]
    info += [("uint8_t", "count", 0), ("uint8_t", "connection_type", 0), ("uint8_t", "info", 0)]
    assert _crc_extra("ESC_STATUS", status) == em.ESC_STATUS_CRC_EXTRA
    assert _crc_extra("ESC_INFO", info) == em.ESC_INFO_CRC_EXTRA


def test_esc_status_and_info_from_view_roundtrip():
    from autopilot.gcs import esc_messages as em

    c = Commander()
    px4 = TelemetryBuilder(get_personality("px4"), c)
    sub = TelemetryBuilder(get_personality("ardusub"), c)
    escs = [
        EscTelemetry(rpm=100.0 * (i - 3), voltage=15.5, current=0.5 * i, temperature=25.0) for i in range(6)
    ]
    escs[5] = EscTelemetry(rpm=math.nan)  # never reported: offline, NaN must not reach the wire
    v = VehicleView(time_boot_ms=12345, esc=escs)
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.WIRE_PROTOCOL_VERSION = "2.0"
    status = px4.build("ESC_STATUS", v)
    assert [m.index for m in status] == [0, 4]
    s0 = em.decode_esc_status(_check_frame(status[0].pack(enc), 291, em.ESC_STATUS_CRC_EXTRA))
    assert s0.rpm == (-300, -200, -100, 0) and s0.time_usec == 12345000
    assert s0.voltage == pytest.approx([15.5] * 4) and s0.current == pytest.approx([0, 0.5, 1.0, 1.5])
    s1 = em.decode_esc_status(_check_frame(status[1].pack(enc), 291, em.ESC_STATUS_CRC_EXTRA))
    assert s1.index == 4 and s1.rpm == (100, 0, 0, 0)  # NaN rpm and the padding are 0
    info = px4.build("ESC_INFO", v)
    i1 = em.decode_esc_info(_check_frame(info[1].pack(enc), 290, em.ESC_INFO_CRC_EXTRA))
    assert i1["index"] == 4 and i1["count"] == 6 and i1["info"] == 0b01
    assert i1["temperature"][0] == 2500 and i1["connection_type"] == em.ESC_CONNECTION_TYPE_DRONECAN
    # each face sends its own ESC messages only
    assert sub.build("ESC_STATUS", v) == [] and sub.build("ESC_INFO", v) == []
    assert px4.build("ESC_TELEMETRY_1_TO_4", v) == [] and len(sub.build("ESC_TELEMETRY_1_TO_4", v)) == 2
    assert px4.build("ESC_STATUS", VehicleView()) == []  # no ESCs (HIL_ACTUATOR_CONTROLS path): nothing


def test_esc_status_streamed_and_requestable():
    from autopilot.gcs.telemetry import MSG_NAMES

    s = StreamScheduler()
    assert MSG_NAMES[291] == "ESC_STATUS" and MSG_NAMES[290] == "ESC_INFO"
    assert s.interval_us(291) == 200000 and s.set_interval_us(291, 100000) and s.interval_us(291) == 100000


def test_long_statustext_goes_out_in_chunks():
    from autopilot.gcs.server import MAX_STATUSTEXT, GcsConfig, GcsServer

    srv = GcsServer(GcsConfig(endpoints=[]))
    (one,) = srv._statustext_chunks(4, "short")
    assert one.id == 0 and one.text == "short"
    text = "Arming denied: no IMU data; no pressure sensor data; no navigation fix"
    parts = srv._statustext_chunks(4, text)
    assert len(parts) == 2 and {p.id for p in parts} == {parts[0].id} and parts[0].id != 0
    assert [p.chunk_seq for p in parts] == [0, 1] and "".join(p.text for p in parts) == text
    exact = srv._statustext_chunks(4, "x" * 100)  # a full last chunk is followed by an empty one
    assert [len(p.text) for p in exact] == [50, 50, 0] and exact[0].id != parts[0].id
    assert sum(len(p.text) for p in srv._statustext_chunks(4, "y" * 999)) == MAX_STATUSTEXT
    srv.close()
