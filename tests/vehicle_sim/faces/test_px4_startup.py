"""vehicle_sim's start-up against a scripted PX4-like client (tests/vehicle_sim/faces/_px4_like.py) over a
real TCP socket, the real HilServer, SimulatorLoop and BlueROV2 plant: the first HIL_SENSOR at one period,
free-run until the client's first LOCKSTEP answer and strict lockstep after it, the truth at the rate PX4
asks for, and a client that answers its first HIL_SENSOR (our autopilot) in strict lockstep from step one
whatever its wall timing (vehicle_sim.simulator, module doc "Start-up")."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bridge.mavlink import hil_contract as hc
from bridge.mavlink.endpoint import parse_endpoint
from tests.vehicle_sim.faces._px4_like import Px4LikeClient
from vehicle_sim.faces.px4_hil import HilServer
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop
from vehicles.model import load_vehicle

WATCHDOG_S = 60.0  # a deadlocked loop is stopped (and the test fails on its counts), never hangs the suite


def _sim(**loop_kw):
    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(eta0=[0, 0, 2.0, 0, 0, 0])
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    core = SimulatorCore(plant, SensorSuite(cfg, seed=3), len(veh.thrusters))
    hil = HilServer(parse_endpoint("tcp:127.0.0.1:0"), core.n, cfg.pressure)
    lines: list[str] = []
    loop = SimulatorLoop(core, hil=hil, actuators="mavlink", out=lines.append, **loop_kw)
    return loop, core, hil, lines


def _run(loop, hil, client_kw: dict, duration_s: float):
    client = Px4LikeClient(hil.address, **client_kw).start()
    dog = threading.Timer(WATCHDOG_S, loop.stop)
    dog.start()
    try:
        loop.run(duration_s)
    finally:
        dog.cancel()
        client.stop()
        hil.close()
    assert client.error is None, client.error
    return client


def test_px4_like_client_is_free_run_until_its_first_answer_then_held_in_strict_lockstep():
    loop, core, hil, lines = _sim(lockstep=True, speed=20.0)
    client = _run(loop, hil, {"answer_after": 250}, 2.0)
    c = loop.counters
    # the first HIL_SENSOR at one period, then one per period, none twice, none left out
    assert client.sensor_times[0] == 4000
    assert np.all(np.diff(client.sensor_times) == 4000)
    # free-run until the first answer (after the client's 250th HIL_SENSOR), then every step waited
    assert 250 <= c.free_run_steps < 300
    assert c.lockstep_misses == 0
    assert c.lockstep_answers + c.free_run_steps + 1 == 500  # + the lead-in tick: 2 s at 4 ms
    assert c.lockstep_answers > 150
    assert any("free-run until its first answer" in s for s in lines)
    assert any("first answer at" in s for s in lines)
    # the answers moved the thrusters (the client's controls reached the plant)
    np.testing.assert_allclose(core.commands[:2], [0.5, 0.25])
    # HEARTBEAT and SET_MESSAGE_INTERVAL taken: HIL_STATE_QUATERNION at 200 Hz (4 of 5 IMU ticks), not 50
    h = hil.counters
    assert (h.heartbeats, h.truth_requests, h.other_messages) == (1, 1, 0)
    ratio = client.by_type["HIL_STATE_QUATERNION"] / client.by_type["HIL_SENSOR"]
    assert 0.75 <= ratio <= 0.85


def test_a_client_that_answers_its_first_sensor_gets_strict_lockstep_whatever_its_timing():
    """Our autopilot's case: it answers from the first HIL_SENSOR on. However long its first answer takes
    (within the 10 s bound), the run is strict lockstep from step one and bit-identical to 'off', the
    start-up before free-run existed."""
    states, sent = [], []
    for mode, delay in (("auto", 0.0), ("auto", 0.6), ("off", 0.3)):
        loop, core, hil, _ = _sim(lockstep=True, free_run=mode)
        client = _run(loop, hil, {"announce": False, "first_delay_s": delay}, 0.5)
        assert loop.counters.free_run_steps == 0 and loop.counters.lockstep_misses == 0
        assert loop.counters.lockstep_answers == 124  # 0.5 s at 4 ms, less the lead-in tick
        states.append(core.plant.x.copy())
        sent.append(client.sensor_times)
    assert sent[0][0] == 4000 and sent[0] == sent[1] == sent[2]
    np.testing.assert_array_equal(states[0], states[1])
    np.testing.assert_array_equal(states[0], states[2])


def test_a_silent_client_is_free_run_after_the_bounded_first_wait():
    """A client that neither answers nor asks for the truth (a PX4-like client that does not announce
    itself) is free-run once the first wait runs out; its first answer starts strict lockstep."""
    loop, _core, hil, _lines = _sim(lockstep=True, speed=20.0, first_answer_wait_s=0.3)
    client = _run(loop, hil, {"answer_after": 100, "announce": False}, 1.0)
    c = loop.counters
    assert client.sensor_times[0] == 4000
    assert 100 <= c.free_run_steps < 150 and c.lockstep_misses == 0
    assert c.lockstep_answers + c.free_run_steps + 1 == 250


def test_free_run_on_starts_without_waiting_for_a_first_answer():
    loop, _core, hil, _lines = _sim(lockstep=True, speed=20.0, free_run="on", first_answer_wait_s=1e6)
    client = _run(loop, hil, {"answer_after": 50, "announce": False}, 1.0)
    assert 50 <= loop.counters.free_run_steps < 100 and loop.counters.lockstep_misses == 0
    assert client.sensor_times[0] == 4000


@pytest.mark.parametrize("flags", [hc.LOCKSTEP, 0])
def test_real_time_applies_answers_with_and_without_the_lockstep_flag(flags):
    """PX4 SITL built with lockstep sets LOCKSTEP even when we run in real time; PX4 HITL sends 0."""
    loop, core, hil, _ = _sim(lockstep=False)
    client = _run(loop, hil, {"flags": flags, "controls": (0.4, -0.3)}, 0.4)
    assert client.sensor_times[0] >= 4000 and client.sensor_times[0] % 4000 == 0  # never 0
    assert len(client.answered) > 20
    np.testing.assert_allclose(core.commands[:2], [0.4, -0.3])
    assert loop.mux.source == "mavlink"
    assert 20 < hil.counters.accepted_controls <= len(client.answered)  # the last may be on the way


def test_free_run_mode_is_checked():
    _loop, core, hil, _ = _sim(lockstep=True)
    hil.close()
    with pytest.raises(ValueError, match="free_run must be one of"):
        SimulatorLoop(core, lockstep=True, free_run="sometimes")
