"""`--sensors fc:LINK[,...]` and `--thrusters pwm`: what assemble builds, and a one-line error for each bad
form (autopilot.io.board.source.parse_sensors, autopilot.assemble.board_parts); the simulator's
--board-option parser (vehicle_sim.faces.board.options)."""

from __future__ import annotations

import pytest

from autopilot.app import AppConfig
from autopilot.assemble import NoAnswer, assemble
from autopilot.io.board.source import BoardSource, parse_sensors
from autopilot.io.pwm_sink import ArduSubOverrideSink, Px4ActuatorSink
from vehicle_sim.faces.board.options import parse_board_options


def test_parse_sensors():
    assert parse_sensors("fc:serial:/dev/ttyACM0:115200,profile=px4,attitude=board") == (
        "serial:/dev/ttyACM0:115200",
        {"profile": "px4", "attitude": "board"},
    )
    assert parse_sensors("fc:tcp:127.0.0.1:5760") == ("tcp:127.0.0.1:5760", {})
    for bad in ("serial:/dev/ttyACM0:115200", "fc:", "fc:tcp:1:2,colour=red", "fc:tcp:1:2,profile",
                "fc:tcp:1:2,attitude=gps", "fc:tcp:1:2,baro=two"):  # fmt: skip
        with pytest.raises(ValueError) as e:
            parse_sensors(bad)
        assert "\n" not in str(e.value) and "--sensors" in str(e.value)


def _config(tmp_path, port, **kw) -> AppConfig:
    return AppConfig(bus="none", gcs=[f"udpin:127.0.0.1:{port}"], param_file=str(tmp_path / "p.json"), **kw)


@pytest.mark.parametrize("prof,sink_cls", [("ardusub", ArduSubOverrideSink), ("px4", Px4ActuatorSink)])
def test_assemble_builds_the_board_source_and_its_pwm_sink(tmp_path, free_udp_port, prof, sink_cls):
    cfg = _config(tmp_path, free_udp_port, sensors=f"fc:tcp:127.0.0.1:1,profile={prof}", output="pwm")
    parts = assemble(cfg)
    try:
        assert isinstance(parts.source, BoardSource) and parts.source.profile.name == prof
        assert isinstance(parts.answer, NoAnswer) and cfg.phase_lock is False
        assert [type(s) for s in parts.sinks] == [sink_cls]
        assert "board" in [name for name, _ in parts.commander.pre_arm_checks]
    finally:
        parts.gcs.close()


@pytest.mark.parametrize(
    "kw,words",
    [
        ({"output": "pwm"}, "--sensors fc:"),
        ({"sensors": "fc:tcp:127.0.0.1:1", "lockstep": True}, "real time"),
        ({"sensors": "fc:tcp:127.0.0.1:1", "output": "mavlink"}, "can or pwm"),
        ({"sensors": "fc:tcp:127.0.0.1:1,profile=inav"}, "known profiles"),
        ({"sensors": "fc:bogus:1"}, "unknown scheme"),
    ],
)
def test_bad_combinations_are_one_line_errors(tmp_path, free_udp_port, kw, words):
    with pytest.raises((ValueError, RuntimeError)) as e:
        assemble(_config(tmp_path, free_udp_port, **kw))
    assert words in str(e.value) and "\n" not in str(e.value)


def test_board_options():
    assert parse_board_options(["legacy=1", "max_rate=5", "dvl=off"]) == {
        "message_interval": False,
        "max_rate_hz": 5.0,
        "dvl": False,
    }
    for bad in (["legacy=yes"], ["speed=3"], ["max_rate"]):
        with pytest.raises(ValueError):
            parse_board_options(bad)
