"""Each sensor face provides vehicle_sim.faces.face.SensorFace: declared against it, every member its own
(none left to the protocol's empty defaults), and an instance on a real TCP port answering the loop's
calls before an autopilot connects (leak off, descriptors to wait on, no answers, nothing held)."""

from __future__ import annotations

import pytest

from bridge.mavlink.endpoint import parse_endpoint, parse_server_endpoint
from vehicle_sim.faces.board.face import BoardFace
from vehicle_sim.faces.face import SensorFace
from vehicle_sim.faces.px4_hil import HilServer
from vehicle_sim.sensors.pressure import PressureSpec
from vehicles.model import load_vehicle

MEMBERS = ["connected", "counters", "poll", "send_frame", "flush", "resend_sensor", "fds", "close"]


def _faces():
    veh = load_vehicle("bluerov2-heavy")
    yield HilServer(parse_endpoint("tcp:127.0.0.1:0"), len(veh.thrusters), PressureSpec())
    yield BoardFace(parse_server_endpoint("tcp:0"), "ardusub", [t.pwm for t in veh.thrusters])


def test_the_protocol_lists_what_the_loop_asks() -> None:
    declared = {n for n in vars(SensorFace) if not n.startswith("_")} | set(SensorFace.__annotations__)
    assert declared == set(MEMBERS) | {"leak"}


@pytest.mark.parametrize("cls", [HilServer, BoardFace])
def test_each_face_is_declared_against_it_and_defines_every_member(cls) -> None:
    assert SensorFace in cls.__mro__  # declared against it (explicit protocol base)
    for name in MEMBERS:
        assert name in vars(cls), f"{cls.__name__}.{name} is the protocol's empty default"


def test_each_face_instance_provides_it_and_answers_as_the_loop_expects() -> None:
    for face in _faces():
        try:
            assert face.leak is False
            assert not face.connected
            assert face.fds() and all(isinstance(fd, int) or hasattr(fd, "fileno") for fd in face.fds())
            assert face.poll(0.0) == ([], False)  # nothing connected, nothing arrived
            assert face.flush() is False  # nothing held
            assert isinstance(face.counters.accepted_controls, int)
        finally:
            face.close()
