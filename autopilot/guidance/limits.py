"""The motion limits a mission reference respects, derived from the vehicle file and the controller.

MotionLimits (SI): accel (m/s^2, peak acceleration of the reference, along a leg and across a corner),
min_ramp_s (s, shortest speed change or corner blend), yaw_rate (rad/s, peak heading rate), yaw_accel
(rad/s^2, peak heading acceleration). Every ramp, blend and turn of autopilot.guidance.planner honours them.

Derivation for an underwater vehicle (`vehicle_limits`; docs/guidance.md has the numbers of each vehicle):

- accel = THRUST_SHARE * min_i (F_i / M_ii) over the translational DOFs a thruster acts on, F_i the largest
  force the thrusters give alone on DOF i (autopilot.control.pid.actuator_authority: sum_j |B_ij| min(f_fwd,
  f_rev)) and M_ii the rigid-body plus added mass (autopilot.control.pid.vehicle_mass_matrix). THRUST_SHARE =
  0.1: the reference's own acceleration takes a tenth of the thrust; the rest is left to the feedback (an
  error of E_NOMINAL 0.5 m at the PID's Kp = M wn^2 asks for 10 N on bluerov2-heavy), to the drag at cruise
  (17 N at 0.3 m/s on bluerov2-heavy, a fifth of its 87 N in X) and to the vertical thrusters' trim (W - B).
  bluerov2-heavy: min(86.6 / 19.9, 86.6 / 20.6, 122.4 / 32.2) * 0.1 = 0.38 m/s^2.
- yaw_accel = THRUST_SHARE * N_max / (I_zz + N_rdot) (same reasoning; bluerov2-heavy 0.1 * 23.1 / 0.59 = 3.9
  rad/s^2), and yaw_rate the rate whose yaw drag D_l r + D_q r^2 takes THRUST_SHARE of N_max
  (bluerov2-heavy 0.66 rad/s).
- min_ramp_s = 2 / w_c, w_c the controller's closed-loop position bandwidth (rad/s, the registry's
  `bandwidth_rad_s`, autopilot.control.registry): a smoothstep ramp's acceleration rises over half its
  duration, and asking for it faster than the loop's time constant 1 / w_c leaves a lag error instead of a
  tracked acceleration. PID (w_n = 1 rad/s): 2 s.

A DOF no thruster acts on (ac-rov's X, Y, N) sets no limit; a vehicle with no thruster at all falls back to
DEFAULT (the old fixed profile). Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.control.pid import actuator_authority, vehicle_mass_matrix
from autopilot.control.registry import controller_bandwidth

THRUST_SHARE = 0.1  # share of the thrust authority the reference's acceleration may use (module docstring)
RAMP_BANDWIDTHS = 2.0  # min_ramp_s = this / bandwidth (the acceleration rises over half the ramp)


@dataclass(frozen=True)
class MotionLimits:
    """Peak acceleration (m/s^2), shortest ramp (s), peak yaw rate (rad/s) and yaw acceleration (rad/s^2)."""

    accel: float
    min_ramp_s: float = 0.0
    yaw_rate: float = 0.2
    yaw_accel: float = math.inf

    def __post_init__(self) -> None:
        for name in ("accel", "yaw_rate", "yaw_accel"):
            v = getattr(self, name)
            if not (v > 0 and not math.isnan(v)):
                raise ValueError(f"motion limit {name} must be > 0, got {v}")
        if not (math.isfinite(self.min_ramp_s) and self.min_ramp_s >= 0):
            raise ValueError(f"motion limit min_ramp_s must be >= 0 s, got {self.min_ramp_s}")


# The profile of a guidance built without a vehicle: 0.05 m/s^2 and 0.2 rad/s (seed 000's gentle legs), no
# ramp floor, no yaw acceleration limit.
DEFAULT = MotionLimits(accel=0.05, min_ramp_s=0.0, yaw_rate=0.2, yaw_accel=math.inf)


def _drag_rate(d_lin: float, d_quad: float, force: float) -> float:
    """The speed at which d_lin v + d_quad v^2 = force (inf when there is no drag)."""
    if d_quad > 1e-12:
        return (-d_lin + math.sqrt(d_lin * d_lin + 4.0 * d_quad * force)) / (2.0 * d_quad)
    return force / d_lin if d_lin > 1e-12 else math.inf


def vehicle_limits(vehicle, bandwidth_rad_s: float) -> MotionLimits:
    """MotionLimits of an underwater vehicle (vehicles.model.VehicleModel) flown by a controller of
    closed-loop bandwidth `bandwidth_rad_s` (module docstring)."""
    if not (bandwidth_rad_s > 0 and math.isfinite(bandwidth_rad_s)):
        raise ValueError(f"controller bandwidth must be > 0 rad/s, got {bandwidth_rad_s}")
    auth = actuator_authority(vehicle)
    if not np.any(auth > 0):
        return DEFAULT
    m = np.diag(vehicle_mass_matrix(vehicle))
    acc = [auth[i] / m[i] for i in range(3) if auth[i] > 0 and m[i] > 0]
    accel = float(THRUST_SHARE * min(acc)) if acc else DEFAULT.accel
    yaw_rate, yaw_accel = DEFAULT.yaw_rate, DEFAULT.yaw_accel
    if auth[5] > 0 and m[5] > 0:
        n = THRUST_SHARE * float(auth[5])
        yaw_accel = n / float(m[5])
        dl = abs(float(np.diag(np.asarray(vehicle.damping_linear, dtype=float))[5]))
        dq = abs(float(np.diag(np.asarray(vehicle.damping_quadratic, dtype=float))[5]))
        yaw_rate = min(_drag_rate(dl, dq, n), math.pi)  # at most half a turn per second
    return MotionLimits(accel, RAMP_BANDWIDTHS / float(bandwidth_rad_s), yaw_rate, yaw_accel)


def controller_limits(vehicle, controller: str) -> MotionLimits:
    """vehicle_limits for `vehicle` flown by the registered controller `controller` (its bandwidth)."""
    return vehicle_limits(vehicle, controller_bandwidth(controller))
