"""A tiny kinematic stand-in vehicle behind a GcsServer, for tests and demos of the GCS face.

    python -m autopilot.gcs.standin --endpoint udpout:127.0.0.1:14550 --personality px4 --param-file p.json

Not the real loop: the vehicle moves at 0.5 m/s straight to the current mission waypoint while armed in
MISSION mode, and holds still otherwise. Prints 'GCS face ready' once its sockets are open.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.commander import Home
from autopilot.control.registry import ctrl_type_doc, ctrl_type_of, next_free_ctrl_type
from autopilot.gcs.server import GcsConfig, GcsServer
from autopilot.gcs.view import EscTelemetry, VehicleView
from autopilot.types import Mode, ParamSpec
from common.geo import DEFAULT_ORIGIN

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)


def vehicle_params(server: GcsServer) -> None:
    """A few settings like the loop's own, so param tests have something to read and write."""
    for spec in (
        ParamSpec("CTRL_TYPE", ctrl_type_of("pid"), 0, next_free_ctrl_type() - 1, "", ctrl_type_doc()),
        ParamSpec("CTRL_KP", 5.0, 0.0, 100.0, "1/s", "position gain Kp (seed 000 sec. 7)"),
        ParamSpec("CTRL_KV_SURGE", 300.0, 0.0, 5000.0, "N s/m", "Kv surge (seed 000 sec. 7)"),
        ParamSpec("CTRL_H", 0.2, 0.001, 1.0, "s", "controller sample time h"),
        ParamSpec("WPNAV_SPEED", 0.25, 0.01, 3.0, "m/s", "cruise speed"),
        ParamSpec("WPNAV_RADIUS", 1.0, 0.1, 50.0, "m", "acceptance radius"),
    ):
        server.params.add(spec)


def _fly_mission(server: GcsServer, eta: np.ndarray, dt: float, reached_sent: int) -> tuple[np.ndarray, int]:
    """One loop period of the stand-in's kinematic vehicle: towards the current mission item at up to
    0.5 m/s while armed in MISSION (eta changed in place, NED m / rad); returns (NED velocity m/s, the last
    item reported reached)."""
    c = server.commander
    speed = np.zeros(3)
    if c.armed and c.mode is Mode.MISSION and c.mission and c.mission_current < len(c.mission):
        item = c.mission[c.mission_current]
        n, e, d = DEFAULT_ORIGIN.to_ned(item.lat_deg, item.lon_deg, item.z) if item.frame != 2 else eta[:3]
        delta = np.array([n, e, d]) - eta[:3]
        dist = float(np.linalg.norm(delta))
        if dist < 0.5:
            if reached_sent != c.mission_current:
                server.mission_item_reached(c.mission_current)
                reached_sent = c.mission_current
            if c.mission_current + 1 < len(c.mission):
                c.mission_current += 1
            else:
                c.mission_complete = True
        else:
            speed = delta / dist * min(0.5, dist / dt)
            eta[5] = math.atan2(delta[1], delta[0])
    eta[:3] += speed * dt
    return speed, reached_sent


def _view(eta: np.ndarray, speed: np.ndarray, boot_s: float, armed: bool) -> VehicleView:
    """What the GCS face shows of the stand-in: its pose, body velocity and fixed plausible telemetry."""
    lat, lon, alt = DEFAULT_ORIGIN.to_geodetic(*eta[:3])
    c, s = math.cos(eta[5]), math.sin(eta[5])
    nu = np.array([speed[0] * c + speed[1] * s, -speed[0] * s + speed[1] * c, speed[2], 0, 0, 0])
    return VehicleView(
        time_boot_ms=int(boot_s * 1000),
        eta=eta.copy(),
        nu=nu,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        battery_voltage=16.2,
        battery_current=2.0,
        battery_remaining=90,
        esc=[EscTelemetry(1000, 16.0, 1.0, 25.0) for _ in range(8)],
        actuators=[0.0] * 8,
        sensors_present=SENSORS,
        sensors_enabled=SENSORS,
        sensors_health=SENSORS,
        pressure_hpa=1013.25 + 100.5 * max(eta[2], 0.0),
        gps_fix_type=3 if eta[2] < 0.2 else 0,
        satellites=10,
        controller_telemetry={"u8_norm": 0.1, "mass_hat": 60.0},
        landed_state=mavlink.MAV_LANDED_STATE_IN_AIR if armed else mavlink.MAV_LANDED_STATE_ON_GROUND,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--endpoint", action="append", default=None, help="udpout:HOST:PORT or udpin:HOST:PORT")
    ap.add_argument("--personality", default="px4", choices=["px4", "ardusub"])
    ap.add_argument("--param-file", default=None)
    ap.add_argument("--rate", type=float, default=50.0, help="loop rate, Hz")
    ap.add_argument("--duration", type=float, default=600.0, help="s, then exit")
    ap.add_argument("--signing-key-file", default=None, help="MAVLink 2 signing key (see gcs.signing)")
    args = ap.parse_args(argv)
    try:
        server = GcsServer(
            GcsConfig(
                endpoints=args.endpoint or GcsConfig().endpoints,
                personality=args.personality,
                param_file=args.param_file,
                signing_key_file=args.signing_key_file,
            )
        )
    except (ValueError, OSError) as exc:
        print(f"standin: {exc}", file=sys.stderr)
        return 2
    vehicle_params(server)
    origin = DEFAULT_ORIGIN
    server.commander.home = Home(origin.lat_deg, origin.lon_deg, origin.alt_m)
    server.commander.mode = Mode.MANUAL
    print(f"GCS face ready ports={server.link.local_ports()} personality={args.personality}", flush=True)
    eta = np.zeros(6)
    t0 = time.monotonic()
    dt = 1.0 / args.rate
    reached_sent = -1
    while time.monotonic() - t0 < args.duration:
        now = time.monotonic()
        speed, reached_sent = _fly_mission(server, eta, dt, reached_sent)
        server.poll(now, _view(eta, speed, now - t0, server.commander.armed))
        time.sleep(max(0.0, dt - (time.monotonic() - now)))
    server.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
