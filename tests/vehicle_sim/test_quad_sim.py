"""Unit tests of the quadrotor's simulator-process parts: air barometer (ISA), motor dynamics as the ESCs
report them, ground contact (rest, landing), gripper release logic, wind tables, truth log mass column."""

from __future__ import annotations

import math
import uuid

import dronecan
import numpy as np
import pytest

from bridge.dronecan.port import DroneCanPort
from vehicle_sim import multicopter_sim as ms
from vehicle_sim.faces.gripper_node import (
    ACTUATOR_STATUS,
    ARRAY_COMMAND,
    COMMAND_TYPE_UNITLESS,
    GripperNode,
    ReleaseLatch,
)
from vehicle_sim.faces.px4_hil import hil_sensor_msg
from vehicle_sim.physics.multicopter import MulticopterPlant
from vehicle_sim.physics.wind import PaperWind, parse_wind_option, wind_from_table
from vehicle_sim.records.truth_log import TruthLog, load_truth_log
from vehicle_sim.sensors.pressure import PressureSensor, PressureSpec, isa_altitude, isa_pressure
from vehicle_sim.sensors.suite import SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.multicopter import load_multicopter

QUAD = load_multicopter("quad-x")


# ------------------------------------------------------------------------------------------- barometer
def test_isa_pressure_matches_the_standard_table_and_inverts():
    assert isa_pressure(0.0) == pytest.approx(101325.0)
    assert isa_pressure(1000.0) == pytest.approx(89874.6, abs=1.0)  # ICAO table
    assert isa_pressure(5000.0) == pytest.approx(54019.9, abs=5.0)
    for h in (-100.0, 0.0, 5.0, 123.4, 3000.0):
        assert isa_altitude(isa_pressure(h)) == pytest.approx(h, abs=1e-6)


def test_air_barometer_follows_altitude_and_hil_sensor_carries_pressure_alt():
    cfg, _ = ms.air_sensor_config(QUAD, home_alt_m=100.0)
    assert cfg.pressure.medium == "air" and math.isinf(cfg.gps.max_depth_m)
    quiet = PressureSpec(medium="air", home_alt_m=100.0, noise_std_pa=0.0, resolution_m=0.0)
    plant = MulticopterPlant(QUAD)
    plant.reset(eta0=[0, 0, -5.0, 0, 0, 0])
    core = SimulatorCore(plant, SensorSuite(cfg), 4)
    truth = core.truth()
    s = PressureSensor(quiet, np.random.default_rng(0)).sample(truth)
    assert s.abs_pressure_pa == pytest.approx(isa_pressure(105.0))
    assert isa_pressure(100.0) - s.abs_pressure_pa == pytest.approx(1.2 * 9.81 * 5.0, rel=0.03)  # rho g h
    frame, _, _ = core.sense()
    msg = hil_sensor_msg(frame.t_us, frame.imu, frame.pressure, True, cfg.pressure)
    assert msg.pressure_alt == pytest.approx(105.0, abs=0.5)  # 1.5 Pa noise ~ 0.12 m
    assert msg.abs_pressure == pytest.approx(isa_pressure(105.0) / 100.0, abs=0.05)
    assert frame.gps is not None  # GPS in the air (the underwater one is surface-only)


def test_water_pressure_unchanged_and_bad_medium_refused():
    w = PressureSpec()
    assert w.pressure_at(2.0) == pytest.approx(101325.0 + 997.0 * 9.80665 * 2.0)
    assert w.altitude_from(w.pressure_at(2.0)) == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="medium"):
        PressureSpec(medium="vacuum")


# ------------------------------------------------------------------------------------------- motors
def test_rotor_rpm_reports_the_lagged_rotor_speed():
    p = MulticopterPlant(QUAD)
    p.reset(eta0=[0, 0, -10, 0, 0, 0])
    p.set_thruster_commands([0.6, 0.6, 0.2, 0.0])
    p.advance(QUAD.motor_time_constant_s)
    to_rpm = 60.0 / (2.0 * math.pi)
    want = np.array([0.6, 0.6, 0.2, 0.0]) * QUAD.omega_max * (1.0 - math.exp(-1.0)) * to_rpm
    assert p.rotor_rpm() == pytest.approx(want, rel=3e-3, abs=1e-9)
    p.advance(10 * QUAD.motor_time_constant_s)
    assert p.rotor_rpm() == pytest.approx(np.array([0.6, 0.6, 0.2, 0.0]) * QUAD.omega_max * to_rpm, rel=1e-4)
    p.set_thruster_commands([-1.0] * 4)  # no reversing: a negative command stops the rotor
    p.advance(0.3)
    assert np.all(p.rotor_rpm() >= 0.0) and np.all(p.rotor_rpm() < 1.0)


# ------------------------------------------------------------------------------------------- ground
def test_rests_on_the_ground_without_sinking_or_creeping():
    p = ms.build_plant(QUAD, 1000.0, None)
    z0 = p.eta()[2]
    assert z0 == pytest.approx(QUAD.total_mass_kg * QUAD.g / QUAD.ground_stiffness)  # 4.6 mm spring
    p.set_thruster_commands([0.5] * 4)  # 50 N of thrust on 92.8 N of weight: still on the ground
    p.advance(5.0)
    rest = (
        QUAD.total_mass_kg * QUAD.g - 4 * QUAD.thrust_coeff * (0.5 * QUAD.omega_max) ** 2
    ) / QUAD.ground_stiffness
    assert p.eta()[2] == pytest.approx(rest, rel=1e-3)  # the spring carries the rest of the weight
    assert abs(p.eta()[0]) < 1e-6 and abs(p.eta()[1]) < 1e-6 and abs(p.velocity_ned()[2]) < 1e-4


def test_take_off_then_a_1_m_s_touchdown_neither_bounces_nor_sinks_through():
    p = ms.build_plant(QUAD, 1000.0, None)
    hover = p.hover_command()
    p.set_thruster_commands([hover * 1.05] * 4)  # take off from rest on the ground
    p.advance(1.0)
    assert p.eta()[2] < -0.2 and not p.on_ground()
    p.reset(eta0=[0, 0, -0.05, 0, 0, 0], nu0=[0, 0, 1.0, 0, 0, 0], hover=True)  # 1 m/s down, 5 cm up
    p.set_thruster_commands([hover * 0.95] * 4)
    zs = []
    for _ in range(3000):
        p.advance(0.001)
        zs.append(p.eta()[2])
    zs = np.array(zs)
    after = zs[int(np.argmax(zs >= 0.0)) :]
    assert 0.003 < after.max() < 0.01  # the legs' spring compresses 6 mm, never through the ground
    assert after.min() > -0.001  # no hop (restitution 0.07 at damping ratio 1.5: < 1 mm)
    rest = (1 - 0.95**2) * QUAD.total_mass_kg * QUAD.g / QUAD.ground_stiffness  # thrust ~ c^2: 9.75 % left
    assert after[-1] == pytest.approx(rest, rel=0.02)


# ------------------------------------------------------------------------------------------- release logic
def test_release_latch_fires_once_per_rising_edge():
    latch = ReleaseLatch()
    seq = [0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.2, 0.9, 0.49, 0.51]
    assert [latch.update(v) for v in seq] == [
        False,
        True,
        False,
        False,
        False,
        False,
        True,
        False,
        True,
        False,
        True,
    ]


def _cmd(value: float, actuator_id: int = 0, ctype: int = COMMAND_TYPE_UNITLESS):
    c = dronecan.uavcan.equipment.actuator.Command(
        actuator_id=actuator_id, command_type=ctype, command_value=value
    )
    return ARRAY_COMMAND(commands=[c])


def test_gripper_node_releases_on_edges_refuses_when_empty_and_reports_position():
    bus = f"virtual:grip-{uuid.uuid4().hex[:8]}"
    plant = MulticopterPlant(QUAD)
    warnings: list[str] = []

    def release() -> str:
        return plant.release_payload().name

    grip = GripperNode(bus, release, warn=warnings.append)
    ap = DroneCanPort(bus, node_id=100)
    seen: list[float] = []
    ap.subscribe(ACTUATOR_STATUS, lambda tr, now: seen.append(float(tr.payload.position)))
    t = [0.0]

    def send(msg) -> None:
        ap.broadcast(msg)
        t[0] += 0.01
        grip.poll(t[0])
        ap.poll(t[0])

    try:
        for v in (0.0, 1.0, 1.0, 0.0, 1.0):
            send(_cmd(v))
        assert plant.mass_kg == pytest.approx(2.45 + 2.05) and grip.released == 2
        send(_cmd(0.0, actuator_id=3))
        send(_cmd(1.0, actuator_id=3))  # another actuator: not ours
        send(_cmd(0.0, ctype=1))  # COMMAND_TYPE_POSITION: wrong type, counted
        send(_cmd(float("nan")))
        assert grip.released == 2 and grip.counters["bad_commands"] == 2
        for v in (0.0, 1.0, 0.0, 1.0, 0.0, 1.0):  # third release, then two refused
            send(_cmd(v))
        assert plant.mass_kg == pytest.approx(2.45) and grip.released == 3
        assert grip.counters["refused"] == 2 and len(warnings) == 2 and "no payload left" in warnings[0]
        assert grip.port.health != 0  # NodeStatus health WARNING after a refusal
        assert [name for _, name in grip.log] == ["m1", "m2", "m3"]
        send(_cmd(0.0))
        assert seen and seen[-1] == 3.0 and 1.0 in seen and 2.0 in seen
    finally:
        ap.close()
        grip.close()


# ------------------------------------------------------------------------------------------- wind, log
def test_wind_tables_and_option():
    assert wind_from_table(None) is None and wind_from_table({"model": "none"}) is None
    w = wind_from_table({"model": "paper", "t0_s": 10.0})
    assert isinstance(w, PaperWind) and np.allclose(w(17.0), PaperWind()(7.0))
    c = wind_from_table({"model": "constant", "ned_m_s": [1, 2, 3]})
    assert np.allclose(c(5.0), [1, 2, 3, 0, 0, 0])
    d1, d2 = (wind_from_table({"model": "dryden", "seed": 4}) for _ in range(2))
    assert np.allclose(d1(3.0), d2(3.0))
    with pytest.raises(ValueError, match="model 'gale' unknown"):
        wind_from_table({"model": "gale"})
    with pytest.raises(ValueError, match="do not apply"):
        wind_from_table({"model": "paper", "ned_m_s": [1, 2, 3]})
    with pytest.raises(ValueError, match="3 finite numbers"):
        wind_from_table({"model": "constant", "ned_m_s": [1, 2]})
    assert parse_wind_option("paper@2.5") == {"model": "paper", "t0_s": 2.5}
    assert parse_wind_option("file") is None
    with pytest.raises(ValueError, match="--wind"):
        parse_wind_option("hurricane")


def test_truth_log_mass_column(tmp_path):
    for name in ("t.npz", "t.csv"):
        log = TruthLog(tmp_path / name, extra_columns=("mass_kg",))
        log.append(0.0, np.zeros(6), np.zeros(6), np.ones(4), [9.46])
        log.append(0.1, np.zeros(6), np.zeros(6), np.ones(4), [7.96])
        log.close()
    z = load_truth_log(tmp_path / "t.npz")
    assert z["mass_kg"].tolist() == [9.46, 7.96] and z["thruster_forces"].shape == (2, 4)
    assert (tmp_path / "t.csv").read_text().splitlines()[0].endswith("f3,mass_kg,faults")
    assert load_truth_log(tmp_path / "t.csv")["mass_kg"].tolist() == [9.46, 7.96]
