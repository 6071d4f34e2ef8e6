"""The motion limits a mission reference respects, derived from the vehicle file and the controller.

MotionLimits (SI): accel (m/s^2, peak acceleration of the reference, along a leg and across a corner),
min_ramp_s (s, shortest speed change or corner blend), yaw_rate (rad/s, peak heading rate), yaw_accel
(rad/s^2, peak heading acceleration). Every ramp, blend and turn of autopilot.guidance.planner honours them.

Derivation for an underwater vehicle (`vehicle_limits`; docs/guidance.md has the numbers of each vehicle):

- accel (horizontal) = THRUST_SHARE * min(F_X / M_XX, F_Y / M_YY) and accel_z = THRUST_SHARE * (F_Z - |W - B|)
  / M_ZZ, F_i the largest force the thrusters give alone on DOF i (autopilot.control.pid.actuator_authority:
  sum_j |B_ij| min(f_fwd, f_rev)), M_ii the rigid-body plus added mass (pid.vehicle_mass_matrix), W - B the
  trim the vertical thrusters hold. Horizontal uses the weaker of X and Y because the heading turns the body
  axes under a north/east leg. THRUST_SHARE = 0.5: half of the thrust for the reference's own acceleration,
  the other half for the drag at cruise (bluerov2-heavy: 17 N of its 87 N in X at 0.3 m/s) and the feedback
  (an error of E_NOMINAL 0.5 m at the PID's Kp = M w_n^2 asks 10 N). bluerov2-heavy: 0.5 * 86.6 / 20.6 = 2.1
  m/s^2 horizontal, 0.5 * (122.4 - 1.0) / 32.2 = 1.9 vertical; auv-6dof (7 N of X, 9.5 N of Y and Z, 7 N of
  it the buoyancy) 0.072 and 0.019.
- yaw_accel = YAW_SHARE * N_max / (I_zz + N_rdot) and yaw_rate the rate whose yaw drag D_l r + D_q r^2 takes
  YAW_SHARE of N_max (bluerov2-heavy 3.9 rad/s^2, 0.65 rad/s). YAW_SHARE = 0.1: the heading turns while the
  vehicle translates, and on vectored thrusters the yaw moment comes out of the same thrusters as surge and
  sway.
- min_ramp_s = 2 / w_c, w_c the controller's closed-loop position bandwidth (rad/s, the registry's
  `bandwidth_rad_s`, autopilot.control.registry): a smoothstep ramp's acceleration rises over half its
  duration, and asking for it faster than the loop's time constant 1 / w_c leaves a lag error instead of a
  tracked acceleration. PID (w_n = 1 rad/s): 2 s.

- thrust_offsets (rad, heading minus course): the headings off the track at which cruising needs the least
  summed thruster force, for WP_YAW_MODE 4 (autopilot.guidance.mission). Cost of a heading offset o at speed
  V: sum_j |f_j| with f = pinv(B) tau (the allocator's minimum-norm forces) and tau the drag D_l v + D_q |v| v
  of the body velocity v = V [cos(-o), sin(-o)] (moments zero: the vertical thrusters hold the pitch and roll
  moments of the horizontal ones). Kept: the local minima on a 1 deg grid within 1 % of the least, at V =
  CRUISE_REF_M_S. bluerov2-heavy: +-38, +-142 deg (17.6 N at 0.25 m/s against 26.0 N nose first: a vectored
  thruster pair pushes along its own axis); a vehicle whose cost is least nose first (auv-6dof) keeps 0 and
  180 deg; one that cannot translate horizontally (ac-rov) (0.0,).

A DOF no thruster acts on (ac-rov's X, Y, N) sets no limit; a vehicle with no thruster at all falls back to
DEFAULT (the old fixed profile). Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.control.pid import actuator_authority, vehicle_mass_matrix
from autopilot.control.registry import controller_bandwidth

THRUST_SHARE = 0.5  # share of the thrust authority the reference's acceleration may use (module docstring)
YAW_SHARE = 0.1  # share of the yaw moment a heading turn may use (module docstring)
RAMP_BANDWIDTHS = 2.0  # min_ramp_s = this / bandwidth (the acceleration rises over half the ramp)
CRUISE_REF_M_S = 0.25  # the speed thrust_offsets are found at: MissionGuidance's default cruise (seed 000)
OFFSET_TOLERANCE = 0.01  # thrust_offsets keeps minima within this share of the least cost (grid ties)


@dataclass(frozen=True)
class MotionLimits:
    """Peak horizontal acceleration (m/s^2), shortest ramp (s), peak yaw rate (rad/s), yaw acceleration
    (rad/s^2) and peak vertical acceleration (m/s^2; None: as the horizontal)."""

    accel: float
    min_ramp_s: float = 0.0
    yaw_rate: float = 0.2
    yaw_accel: float = math.inf
    accel_z: float | None = None
    thrust_offsets: tuple[float, ...] = (0.0,)  # rad, heading - course with the least cruise thrust

    def __post_init__(self) -> None:
        if self.accel_z is None:
            object.__setattr__(self, "accel_z", self.accel)
        for name in ("accel", "yaw_rate", "yaw_accel", "accel_z"):
            v = getattr(self, name)
            if not (v > 0 and not math.isnan(v)):
                raise ValueError(f"motion limit {name} must be > 0, got {v}")
        if not (math.isfinite(self.min_ramp_s) and self.min_ramp_s >= 0):
            raise ValueError(f"motion limit min_ramp_s must be >= 0 s, got {self.min_ramp_s}")
        offs = tuple(float(o) for o in self.thrust_offsets)
        if not offs or not all(math.isfinite(o) for o in offs):
            raise ValueError(f"motion limit thrust_offsets must be finite angles (rad), got {offs}")
        object.__setattr__(self, "thrust_offsets", offs)

    def accel_along(self, d) -> float:
        """The largest acceleration (m/s^2) along direction d (NED, any length): its horizontal part within
        accel, its vertical part within accel_z, its magnitude within the larger of the two."""
        h, z = math.hypot(float(d[0]), float(d[1])), abs(float(d[2]))
        n = math.hypot(h, z)
        if n <= 0:
            return self.accel
        box_h = self.accel * n / h if h > 0 else math.inf
        box_z = self.accel_z * n / z if z > 0 else math.inf
        return min(box_h, box_z, max(self.accel, self.accel_z))


# The profile of a guidance built without a vehicle: 0.05 m/s^2 and 0.2 rad/s (seed 000's gentle legs), no
# ramp floor, no yaw acceleration limit.
DEFAULT = MotionLimits(accel=0.05, min_ramp_s=0.0, yaw_rate=0.2, yaw_accel=math.inf)


def _drag_rate(d_lin: float, d_quad: float, force: float) -> float:
    """The speed at which d_lin v + d_quad v^2 = force (inf when there is no drag)."""
    if d_quad > 1e-12:
        return (-d_lin + math.sqrt(d_lin * d_lin + 4.0 * d_quad * force)) / (2.0 * d_quad)
    return force / d_lin if d_lin > 1e-12 else math.inf


def _diag6(a) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    return np.abs(np.diag(m) if m.ndim == 2 else m.reshape(-1))


def cruise_thrust(vehicle, offset_rad: float, speed_m_s: float) -> float:
    """Summed thruster force (N) to cruise at speed_m_s with the heading offset_rad off the course (module
    docstring: the allocator's pinv forces for the drag); inf when the thrusters cannot give that force."""
    return _cruise_costs(vehicle, np.array([float(offset_rad)]), speed_m_s)[0]


def _cruise_costs(vehicle, offsets: np.ndarray, speed_m_s: float) -> np.ndarray:
    """cruise_thrust for each offset (rad) of an array, one pseudo-inverse for all."""
    b = np.asarray(vehicle.b_matrix, dtype=float)
    dl, dq = _diag6(vehicle.damping_linear), _diag6(vehicle.damping_quadratic)
    v = speed_m_s * np.stack([np.cos(-offsets), np.sin(-offsets)])  # (2, n) body velocities
    tau = np.zeros((6, offsets.size))
    tau[:2] = dl[:2, None] * v + dq[:2, None] * np.abs(v) * v
    f = np.linalg.pinv(b, rcond=1e-9) @ tau
    ok = np.all(np.abs(b @ f - tau) <= 1e-6 * np.maximum(1.0, np.abs(tau).max(axis=0)), axis=0)
    return np.where(ok, np.abs(f).sum(axis=0), np.inf)


def thrust_offsets(vehicle, speed_m_s: float = CRUISE_REF_M_S) -> tuple[float, ...]:
    """The heading offsets (rad, in (-pi, pi], heading - course) with the least cruise thrust (module
    docstring); (0.0,) when no heading lets the vehicle translate."""
    deg = np.arange(-179, 181)
    cost = _cruise_costs(vehicle, np.radians(deg.astype(float)), speed_m_s)
    best = float(cost.min())
    if not math.isfinite(best) or best <= 0:
        return (0.0,)
    left, right = np.roll(cost, 1), np.roll(cost, -1)
    keep = (cost <= left) & (cost <= right) & (cost <= best * (1.0 + OFFSET_TOLERANCE))
    return tuple(math.radians(float(d)) for d in deg[keep])


def vehicle_limits(vehicle, bandwidth_rad_s: float) -> MotionLimits:
    """MotionLimits of an underwater vehicle (vehicles.model.VehicleModel) flown by a controller of
    closed-loop bandwidth `bandwidth_rad_s` (module docstring)."""
    if not (bandwidth_rad_s > 0 and math.isfinite(bandwidth_rad_s)):
        raise ValueError(f"controller bandwidth must be > 0 rad/s, got {bandwidth_rad_s}")
    auth = actuator_authority(vehicle)
    if not np.any(auth > 0):
        return DEFAULT
    m = np.diag(vehicle_mass_matrix(vehicle))
    trim = abs(float(vehicle.weight_n) - float(vehicle.buoyancy_n))
    spare = [auth[0], auth[1], max(auth[2] - trim, 0.0)]
    acc = [THRUST_SHARE * spare[i] / m[i] for i in range(3) if spare[i] > 0 and m[i] > 0]
    acc_h = [THRUST_SHARE * spare[i] / m[i] for i in range(2) if spare[i] > 0 and m[i] > 0]
    accel = float(min(acc_h)) if acc_h else (float(min(acc)) if acc else DEFAULT.accel)
    accel_z = float(THRUST_SHARE * spare[2] / m[2]) if spare[2] > 0 and m[2] > 0 else accel
    yaw_rate, yaw_accel = DEFAULT.yaw_rate, DEFAULT.yaw_accel
    if auth[5] > 0 and m[5] > 0:
        n = YAW_SHARE * float(auth[5])
        yaw_accel = n / float(m[5])
        dl = abs(float(np.diag(np.asarray(vehicle.damping_linear, dtype=float))[5]))
        dq = abs(float(np.diag(np.asarray(vehicle.damping_quadratic, dtype=float))[5]))
        yaw_rate = min(_drag_rate(dl, dq, n), math.pi)  # at most half a turn per second
    offsets = thrust_offsets(vehicle) if getattr(vehicle, "b_matrix", None) is not None else (0.0,)
    return MotionLimits(
        accel, RAMP_BANDWIDTHS / float(bandwidth_rad_s), yaw_rate, yaw_accel, accel_z, offsets
    )


def controller_limits(vehicle, controller: str) -> MotionLimits:
    """vehicle_limits for `vehicle` flown by the registered controller `controller` (its bandwidth)."""
    return vehicle_limits(vehicle, controller_bandwidth(controller))
