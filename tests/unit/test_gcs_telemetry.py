import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.commander import Commander, Home
from autopilot.gcs.personality import Mode, get_personality
from autopilot.gcs.telemetry import (
    StreamScheduler,
    TelemetryBuilder,
    quaternion_from_euler,
    rotation_ned_from_body,
)
from autopilot.gcs.view import EscTelemetry, VehicleView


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
    q = quaternion_from_euler(0.1, -0.2, 2.0)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    r = rotation_ned_from_body(0.0, 0.0, math.pi / 2)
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
