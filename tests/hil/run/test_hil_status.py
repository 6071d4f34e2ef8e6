"""`hil up` status board (parsing the children's status lines) and the demo's track metrics."""

from __future__ import annotations

import numpy as np
import pytest

from hil.analysis.track import distance_to_polyline, track_metrics
from hil.run.supervisor import StatusBoard, parse_kv

SIM = (
    "status t=2.004s rtf=1.00 connected=yes src=can sent=483 controls_ok=64 can_raw_commands=64 "
    "can_timeouts=0 overruns=0"
)
AP = "autopilot: t=    3.66s mode=MISSION armed=1 depth=  1.08m steps=143 overruns=3 mission=2/5"


def test_parse_kv_handles_padded_values():
    kv = parse_kv(AP)
    assert kv["t"] == "3.66s" and kv["depth"] == "1.08m" and kv["mission"] == "2/5"


def test_board_combines_both_children():
    b = StatusBoard()
    assert "?" in b.line()
    b.feed(SIM, now=10.0)
    b.feed(SIM.replace("can_raw_commands=64", "can_raw_commands=114"), now=11.0)
    b.feed(AP)
    b.feed("some other line = with equals")
    assert b.sim_t_s == pytest.approx(2.004) and b.rtf == pytest.approx(1.0)
    assert b.esc_rate_hz == pytest.approx(50.0)
    assert b.mode == "MISSION" and b.armed is True and b.depth_m == pytest.approx(1.08)
    line = b.line()
    assert "mode=MISSION" in line and "ARMED" in line and "depth=1.08m" in line and "CAN 50 cmd/s" in line


def test_board_shows_the_can_state_and_the_fault_counters_that_are_not_zero():
    b = StatusBoard()
    b.feed(AP + " failsafe=- can=ok can_txerr=0 can_errfr=0 can_busoff=0")
    assert b.line().endswith("can=ok")
    b.feed(AP + " failsafe=can,esc0 can=down can_txerr=37 can_errfr=0 can_busoff=1")
    assert "can=down txerr=37 busoff=1" in b.line() and "errfr" not in b.line()


def test_board_shows_the_sensor_board_of_a_hardware_autopilot():
    b = StatusBoard()
    b.feed(AP + " can=ok can_txerr=0")
    assert "board" not in b.line()  # the simulator's HIL link: no board
    b.feed(AP + " can=ok board=degraded board_hb=0.4s board_link=serial:/dev/ttyACM0:115200 "
           "board_rates=imu:22,pressure:20")  # fmt: skip
    assert b.line().endswith(
        "can=ok board=degraded hb=0.4s link=serial:/dev/ttyACM0:115200 rates=imu:22,pressure:20"
    )


def test_board_survives_garbage_values():
    b = StatusBoard()
    b.feed("status t=abc rtf=nan? src=mavlink can_raw_commands=x")
    b.feed("autopilot: t=zz mode= armed=maybe depth=deep")
    assert b.sim_t_s is None and b.depth_m is None and b.armed is False
    assert "mavlink" in b.line()


def test_polyline_distance_and_metrics():
    wps = np.array([[0.0, 0, 0], [4, 0, 0], [4, 4, 0]])
    d = distance_to_polyline(np.array([[2.0, 1, 0], [5, 2, 0], [4, 6, 0]]), wps)
    assert d == pytest.approx([1.0, 1.0, 2.0])
    s = np.linspace(0, 1, 50)[:, None]
    pos = np.vstack([s * [4, 0, 0] + [0, 0.1, 0], [4, 0, 0] + s * [0, 4, 0] + [0.1, 0, 0]])
    m = track_metrics(np.arange(len(pos)) * 0.1, pos, wps, accept_m=0.5)
    assert m.reached == 3 and m.rms_m == pytest.approx(0.1, abs=0.01)
    m2 = track_metrics(np.arange(50) * 0.1, pos[:50], wps, accept_m=0.5)  # never got to the last two
    assert m2.reached == 2 and m2.closest_m[2] > 3.8
    with pytest.raises(ValueError):
        track_metrics(np.zeros(0), np.zeros((0, 3)), wps)
