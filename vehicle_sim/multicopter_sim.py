"""The multicopter in the simulator process: plant, air sensors, ESC list, power model and gripper.

`python -m vehicle_sim --vehicle quad-x` picks this path when the vehicle file says kind = "multicopter"
(vehicle_sim.cli); the underwater path is untouched. What differs from the underwater vehicle:

- plant: vehicle_sim.physics.multicopter.MulticopterPlant (quaternion quadrotor, seed 004 eqs. 5-8,
first-order motor
  lag, ground contact), wind from the file's [wind] table or --wind (vehicle_sim.physics.wind);
- sensors: barometer in air (ISA pressure at home altitude - z; HIL_SENSOR pressure_alt = ISA altitude),
  GPS everywhere (no surface limit), IMU and magnetometer as for the underwater vehicles, the ODOMETRY fix
  kept (an external-vision/RTK-class fix the house estimator fuses);
- ESC telemetry: rpm from the rotor speed state, power from momentum theory on a 6S pack;
- a gripper node (vehicle_sim.faces.gripper_node) on the ESC bank's bus releasing the file's payloads.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from vehicle_sim.physics.multicopter import MulticopterPlant
from vehicle_sim.physics.wind import wind_from_table
from vehicle_sim.sensors.suite import SensorConfig
from vehicle_sim.simulator import PowerModel
from vehicles.files import VEHICLE_DIR
from vehicles.multicopter import MulticopterModel, load_multicopter

# 6S LiPo (22.2 V), 18-inch props: ~1.1 kW per rotor at 50 N (momentum theory, figure of merit ~0.6)
QUAD_POWER = PowerModel(
    v_nominal=22.2, r_internal_ohm=0.01, p_max_w=1100.0, f_max_n=50.0, water_temp_k=293.15
)


def vehicle_file(name_or_path: str) -> Path:
    """The TOML file of a bundled name or a path (may not exist)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in name_or_path:
        return p
    return VEHICLE_DIR / f"{name_or_path}.toml"


def file_wind_table(name_or_path: str) -> dict | None:
    """The [wind] table of a vehicle file (None when it has none)."""
    with vehicle_file(name_or_path).open("rb") as fh:
        w = tomllib.load(fh).get("wind")
    return w if isinstance(w, dict) else None


def air_sensor_config(model: MulticopterModel, home_alt_m: float = 0.0) -> tuple[SensorConfig, list[str]]:
    """Sensor config of a multicopter file: its [sensors], barometer in air, GPS with no depth limit."""
    cfg, ignored = SensorConfig.from_dict(model.sensors, g=model.g)
    cfg = replace(
        cfg,
        pressure=replace(cfg.pressure, medium="air", home_alt_m=home_alt_m),
        gps=replace(cfg.gps, max_depth_m=float("inf")),
    )
    return cfg, ignored


def build_plant(model: MulticopterModel, physics_rate_hz: float, wind_table: dict | None) -> MulticopterPlant:
    """Plant resting on the ground at the origin (rotors stopped), wind from the table; warmed up (numba)."""
    plant = MulticopterPlant(model, physics_rate_hz=physics_rate_hz, wind=wind_from_table(wind_table))
    plant.advance(plant.dt)
    plant.specific_force_body()
    plant.reset()
    plant.settle_on_ground()
    return plant


def rotor_escs(model: MulticopterModel) -> list[tuple[int, int, str]]:
    return [(r.esc_index, r.node_id, r.name) for r in model.rotors]


def rotor_fmax(model: MulticopterModel) -> np.ndarray:
    return np.full(model.n_rotors, model.max_rotor_thrust_n)


def load(name_or_path: str) -> MulticopterModel:
    return load_multicopter(name_or_path)
