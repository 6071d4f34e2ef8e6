"""The lockstep loop's CAN read (AutopilotApp._on_frame): the bus is read at the first frame after each
answer, and only when its transport has something to read; a frame whose transport holds nothing takes the
"none" poll, which sees what the read would have: the same ESC telemetry, frame for frame."""

from __future__ import annotations

import random

import pytest

from autopilot.app import AppConfig, AutopilotApp
from autopilot.assemble import assemble
from autopilot.io.samples import SensorFrame
from bridge.can.virtual import VirtualBus
from bridge.dronecan.port import ESC_STATUS, DroneCanPort

from .io.test_sensor_source import RecordingSink

TICK_US = 4000  # 250 Hz frames, every one answered (lockstep_every 1)


def _app(bus: str, udp_port: int, tmp_path, name: str) -> AutopilotApp:
    config = AppConfig(
        bus=bus,
        lockstep=True,
        gcs=[f"udpin:127.0.0.1:{udp_port}"],
        param_file=str(tmp_path / f"{name}.json"),
    )
    parts = assemble(config)
    parts.answer = RecordingSink()
    return AutopilotApp(config, parts)


@pytest.fixture
def apps(free_udp_ports, tmp_path):
    """(gated, reference, the ESCs' ports): two autopilots, each on a virtual bus of its own with the ESCs;
    the reference reads the wire at every first frame after an answer, as it did before the gate."""
    ports = free_udp_ports(2)
    names = [f"apcan-{random.randrange(1 << 30)}-{i}" for i in range(2)]
    gated = _app(f"virtual:{names[0]}", ports[0], tmp_path, "a")
    ref = _app(f"virtual:{names[1]}", ports[1], tmp_path, "b")
    ref._can_wire_waiting = lambda: True
    escs = [DroneCanPort(VirtualBus(n), node_id=20, name="esc", node_status_period_s=None) for n in names]
    yield gated, ref, escs
    for app in (gated, ref):
        app.gcs.close()
        app.can_port.close()
    for port in escs:
        port.driver.bus.close()


def test_the_wire_is_read_only_when_it_holds_frames_and_what_is_seen_is_the_same(apps):
    gated, ref, escs = apps
    wires: list[str] = []
    poll = gated.can_port.poll

    def recording(now, deadline=None, max_frames=None, wire="drain"):
        wires.append(wire)
        return poll(now, deadline, max_frames, wire)

    gated.can_port.poll = recording
    rng = random.Random(3)
    sent = 0
    for k in range(400):
        if rng.random() < 0.15:  # the simulator's esc.Status between our answer and its next HIL_SENSOR
            for i in range(rng.randint(1, 8)):
                status = ESC_STATUS(
                    error_count=0, voltage=16.0, current=1.0, temperature=300.0, rpm=100 * k + i, esc_index=i
                )
                for port in escs:
                    port.broadcast(status)
            sent += 1
            expect_read = True
        else:
            expect_read = False
        frame = SensorFrame(k * TICK_US * 1e-6, k * TICK_US)
        ref._on_frame(frame)
        gated._on_frame(frame)
        assert wires[-1] == ("once" if expect_read else "none"), k
        for i in range(8):
            a, b = gated.esc.listener.get(i), ref.esc.listener.get(i)
            assert a == b, (k, i)
    assert sent > 30 and wires.count("none") > 250
    assert gated.esc.listener.count == ref.esc.listener.count > 0
    assert gated.answer.sent == ref.answer.sent and len(gated.answer.sent) == 400


def test_without_a_descriptor_the_wire_is_read_as_before(apps):
    gated, _ref, _escs = apps

    class NoDescriptor:
        pass

    real = gated.can_port
    try:
        gated.can_port = NoDescriptor()
        assert gated._can_wire_waiting()
    finally:
        gated.can_port = real
    assert not gated._can_wire_waiting()  # the virtual bus, nothing sent: nothing to read
