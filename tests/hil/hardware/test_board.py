"""hil.hardware.board against a board stream on a real pty (pymavlink writes it: tests/hil/hardware/
fake_board.py): the HEARTBEAT, the streams requested and their achieved rates, a board that refuses the
requests, a silent port, a port with the wrong baud rate's garbage, and a missing device."""

from __future__ import annotations

import os
import threading
import time
from collections import Counter

import pytest

from autopilot.io.board.profiles import IMU_HZ, PRESSURE_HZ
from autopilot.io.board.profiles import profile as board_profile
from hil.hardware.board import ACHIEVED, PROFILES, check_board, judge_streams, mavutil_address
from hil.hardware.check import FAIL, OK, WARN
from tests.hil.hardware.fake_board import PX4, FakeBoard

# The rates are counted over WINDOW_S of wall time while the pty thread writes on a loaded 2-core machine;
# the assertions use the module's own 80 % rule, not a tighter bound.
WINDOW_S = 2.0


@pytest.fixture
def board():
    boards = []

    def start(*args, **kw):
        b = FakeBoard(*args, **kw)
        b.start()
        boards.append(b)
        return b

    yield start
    for b in boards:
        b.stop()


def _by_name(lines):
    return {c.name: c for c in lines}


def test_endpoints_map_onto_mavutil():
    assert mavutil_address("serial:/dev/ttyACM0:921600") == ("/dev/ttyACM0", {"baud": 921600})
    assert mavutil_address("udpin:0.0.0.0:14550") == ("udpin:0.0.0.0:14550", {})
    assert mavutil_address("udp:192.168.2.2:14550") == ("udpout:192.168.2.2:14550", {})
    assert mavutil_address("tcp:127.0.0.1:5760") == ("tcp:127.0.0.1:5760", {})
    with pytest.raises(ValueError, match="known schemes"):
        mavutil_address("ttyACM0")


def test_judging_rates():
    counts = Counter({"SCALED_IMU2": 100, "SCALED_PRESSURE2": 10, "SYSTEM_TIME": 2, "VFR_HUD": 8})
    got = _by_name(judge_streams("ArduPilot", counts, 2.0, {"SCALED_IMU2": 0, "SCALED_PRESSURE2": 4}))
    assert got["stream SCALED_IMU2"].level == OK and got["stream SCALED_IMU2"].text.startswith("50.0 Hz")
    assert got["stream SCALED_PRESSURE2"].level == WARN  # 5 Hz of 20
    assert "request refused (4)" in got["stream SCALED_PRESSURE2"].text
    assert got["stream ATTITUDE"].level == WARN and "request unanswered" in got["stream ATTITUDE"].text
    assert got["stream SYSTEM_TIME"].level == OK
    assert got["streams (others)"].text == "Hz: VFR_HUD 4.0"
    no_imu = _by_name(judge_streams("ArduPilot", Counter(), 2.0, None))
    assert no_imu["stream SCALED_IMU2"].level == FAIL and "cannot arm" in no_imu["stream SCALED_IMU2"].text


def test_an_ardusub_board_obeys_the_requests(board):
    b = board({"SCALED_IMU2": 4.0, "SCALED_PRESSURE2": 1.0})
    lines = _by_name(check_board(b.link(), timeout_s=5.0, window_s=WINDOW_S))
    head = lines["board"]
    assert head.level == OK and "ArduPilot SUBMARINE, system 1 component 1, disarmed" in head.text
    assert [n for n, _ in b.requests] == [s.name for s in PROFILES["ArduPilot"]]
    assert dict(b.requests)["SCALED_IMU2"] == pytest.approx(20000.0)  # 50 Hz as an interval in us
    for s in PROFILES["ArduPilot"]:
        c = lines[f"stream {s.name}"]
        assert c.level == OK, c  # at >= 80 % of the wanted rate, after the board applied the request
        assert float(c.text.split()[0]) >= ACHIEVED * s.want_hz


def test_a_board_that_refuses_keeps_its_rates(board):
    b = board({"SCALED_IMU2": 20.0, "ATTITUDE": 10.0}, obey=False)
    lines = _by_name(check_board(b.link(), timeout_s=5.0, window_s=WINDOW_S))
    imu = lines["stream SCALED_IMU2"]
    assert imu.level == WARN and "request refused (3)" in imu.text  # MAV_RESULT_UNSUPPORTED
    assert 10.0 <= float(imu.text.split()[0]) < ACHIEVED * 50  # its own 20 Hz, not the 50 asked
    assert lines["stream SCALED_PRESSURE2"].level == FAIL


def test_listen_only_sends_no_request(board):
    b = board({"HIGHRES_IMU": 50.0, "SCALED_PRESSURE": 20.0}, identity=PX4)  # the rates the autopilot asks
    lines = _by_name(check_board(b.link(), timeout_s=5.0, window_s=WINDOW_S, request=False))
    assert b.requests == []
    assert "PX4 SUBMARINE" in lines["board"].text
    assert lines["stream HIGHRES_IMU"].level == OK and lines["stream SCALED_PRESSURE"].level == OK
    assert "request" not in lines["stream HIGHRES_IMU"].text


def test_a_silent_port_fails_with_the_reason(board):
    b = board({}, heartbeat=False)
    (c,) = check_board(b.link(), timeout_s=1.0, window_s=WINDOW_S)
    assert c.level == FAIL and "no HEARTBEAT in 1 s; nothing received" in c.text and c.name == "board", c


def test_garbage_at_the_wrong_baud_rate_is_told_apart():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    os.set_blocking(master, False)
    stop = threading.Event()

    def noise():
        while not stop.is_set():
            try:
                os.write(master, bytes(range(7, 250, 3)))  # no 0xFD / 0xFE start bytes: never a frame
            except OSError:
                pass
            time.sleep(0.01)

    t = threading.Thread(target=noise, daemon=True)
    t.start()
    try:
        (c,) = check_board(f"serial:{path}:57600", timeout_s=1.0)
    finally:
        stop.set()
        t.join()
        os.close(master)
    assert c.level == FAIL and "bytes but no valid MAVLink" in c.text and "wrong baud rate" in c.text, c


def test_a_missing_device_or_bad_link_is_one_line():
    (c,) = check_board("serial:/dev/ttyACM99:115200", timeout_s=1.0)
    assert c.level == FAIL and c.text.startswith("serial:/dev/ttyACM99:115200: cannot open"), c
    (c,) = check_board("ttyACM0", timeout_s=1.0)
    assert c.level == FAIL and "known schemes" in c.text


def test_doctor_wants_what_the_autopilot_asks_for():
    """One rule: doctor judges the streams the autopilot's board profile requests, at those rates, and calls
    essential exactly what its pre-arm check needs."""
    for autopilot, name in (("ArduPilot", "ardusub"), ("PX4", "px4")):
        asked = {s.name: s for s in board_profile(name).streams}
        for s in PROFILES[autopilot]:
            assert s.want_hz == asked[s.name].rate_hz > 0
            assert s.essential == (asked[s.name].min_hz > 0)
    ardusub = {s.name: s for s in PROFILES["ArduPilot"]}
    assert ardusub["SCALED_PRESSURE2"].want_hz == PRESSURE_HZ and ardusub["SCALED_PRESSURE2"].essential
    assert ardusub["SCALED_IMU2"].want_hz == IMU_HZ and not ardusub["ATTITUDE"].essential
