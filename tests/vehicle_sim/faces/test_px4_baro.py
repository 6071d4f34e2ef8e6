"""The barometer choice (HilServer baro, vehicle-sim --baro water|air): PX4's EKF2 turns HIL_SENSOR's
abs_pressure into an ISA altitude. Water pressure at 1.17 m depth then reads as hundreds of metres below
sea level (the -933 m of issue 16, which failed PX4's height checks); ``air`` reports the air pressure of
the same height, so the altitude PX4 computes is -depth. Checked on the builder and over the wire, read by a
scripted PX4-like client."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bridge.mavlink.endpoint import parse_endpoint
from tests.vehicle_sim.faces._px4_like import Px4LikeClient
from vehicle_sim.faces.px4_hil import HilServer, pressure_fields
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.pressure import (
    PressureSample,
    PressureSpec,
    equivalent_air_pressure,
    isa_altitude,
    pressure_from_depth,
)
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop
from vehicles.model import load_vehicle


def test_air_reports_the_air_pressure_of_the_depth_and_water_the_water_pressure():
    spec = PressureSpec(rho_kg_m3=1000.0, g=9.82)
    p = pressure_from_depth(1.17, spec.rho_kg_m3, spec.g)
    sample = PressureSample(1.0, p, 15.0)
    hpa_w, alt_w, _ = pressure_fields(sample, spec, "water")
    hpa_a, alt_a, temp = pressure_fields(sample, spec, "air")
    assert hpa_w == pytest.approx(p / 100.0) and alt_w == pytest.approx(-1.17)
    # what PX4 computes from abs_pressure (ISA): water is ~-900 m, air is the depth
    assert isa_altitude(hpa_w * 100.0) < -800.0
    assert isa_altitude(hpa_a * 100.0) == pytest.approx(-1.17, abs=1e-6)
    assert alt_a == pytest.approx(-1.17, abs=1e-6) and temp == 15.0
    # the atmosphere (above the surface) is sea level; a deeper vehicle is lower
    assert equivalent_air_pressure(spec.atmosphere_pa, spec) == pytest.approx(101325.0)
    assert equivalent_air_pressure(pressure_from_depth(3.0, 1000.0, 9.82), spec) > hpa_a * 100.0
    # an air sensor (multicopter) is reported as it is
    air = PressureSpec(medium="air")
    assert pressure_fields(PressureSample(0.0, 95000.0, 5.0), air, "air")[0] == pytest.approx(950.0)


def test_bad_baro_is_refused():
    with pytest.raises(ValueError, match="baro must be one of"):
        HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec(), baro="oil")


@pytest.mark.parametrize("baro", ["air", "water"])
def test_over_the_wire_px4_reads_the_depth_as_its_baro_height_with_air(baro):
    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(eta0=[0, 0, 2.0, 0, 0, 0])
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    core = SimulatorCore(plant, SensorSuite(cfg, seed=1), len(veh.thrusters))
    hil = HilServer(parse_endpoint("tcp:127.0.0.1:0"), core.n, cfg.pressure, baro=baro)
    loop = SimulatorLoop(core, hil=hil, lockstep=True, actuators="mavlink", out=lambda s: None)
    client = Px4LikeClient(hil.address, controls=()).start()
    dog = threading.Timer(30.0, loop.stop)
    dog.start()
    try:
        loop.run(0.5)
    finally:
        dog.cancel()
        client.stop()
        hil.close()
    assert client.error is None and len(client.pressures_hpa) >= 20  # 50 Hz for 0.5 s
    alt = np.array([isa_altitude(p * 100.0) for p in client.pressures_hpa])
    if baro == "air":  # the vehicle sits at ~2 m: PX4's baro height is -2 m (noise 20 Pa = 2 mm of water)
        assert np.all(np.abs(alt + 2.0) < 0.02)
    else:
        assert np.all(alt < -1000.0)
