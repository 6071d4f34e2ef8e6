"""The GCS side of a scenario run, shared by both runners (hil.run.inprocess, hil.run.hil_path): the mission
as the MAVLink items a GCS uploads, the reference paths and the set-points a GCS streams for them in OFFBOARD,
and the mission reference replayed on a trajectory (the reference both paths' metrics are judged against).
"""

from __future__ import annotations

import math
import struct

import numpy as np

from autopilot.core import CoreConfig
from autopilot.guidance.limits import controller_limits
from autopilot.guidance.mission import MissionGuidance
from autopilot.guidance.mission_items import MissionItem
from autopilot.guidance.offboard import MAV_FRAME_LOCAL_NED
from autopilot.types import Reference
from common.frames import euler_to_quat, t_theta_inv
from common.geo import DEFAULT_ORIGIN, GeoOrigin
from hil.scenarios.model import ReferenceSpec, Scenario
from vehicles.model import load_vehicle

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6


# --------------------------------------------------------------------------------------------- mission
def mission_items(sc: Scenario, origin: GeoOrigin = DEFAULT_ORIGIN) -> list[MissionItem]:
    """The scenario's mission as MAVLink items (what a GCS uploads): DO_CHANGE_SPEED, then one
    NAV_WAYPOINT per waypoint (GLOBAL_RELATIVE_ALT_INT: lat/lon degE7, alt = -depth m; param1 hold s,
    param2 acceptance radius m, param4 NaN = heading along the leg)."""
    m = sc.mission
    if m is None:
        raise ValueError(f"scenario {sc.name} has no mission")
    items = [MissionItem(0, 2, MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=m.speed_m_s, param3=-1.0)]
    for (n, e, d), hold_s in zip(m.waypoints_ned(origin), m.holds(), strict=True):
        lat, lon, _ = origin.to_geodetic(float(n), float(e), 0.0)
        items.append(
            MissionItem(
                len(items),
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                MAV_CMD_NAV_WAYPOINT,
                param1=hold_s,
                param2=m.acceptance_radius_m,
                param4=math.nan,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=-float(d),
            )
        )
    return items


# ----------------------------------------------------------------------------------------- reference paths
def sine_path_reference(p: dict[str, float], t: float) -> Reference:
    """Seed 003's path at time t (s): north x(t) ramps its speed up over ramp_s (constant acceleration), then
    cruises at speed_m_s; east y = A sin(k x), k = 2 pi periods / length_m; depth constant; heading tangent
    to the path, psi = atan2(y_dot, x_dot), with its exact first derivative (second left at zero)."""
    v, tr, a = p["speed_m_s"], p["ramp_s"], p["amplitude_m"]
    k = 2.0 * math.pi * p["periods"] / p["length_m"]
    if tr > 0 and t < tr:
        x, xd, xdd = v * t * t / (2.0 * tr), v * t / tr, v / tr
    else:
        x, xd, xdd = v * (t - tr / 2.0), v, 0.0
    y = a * math.sin(k * x)
    yd = a * k * math.cos(k * x) * xd
    ydd = -a * k * k * math.sin(k * x) * xd * xd + a * k * math.cos(k * x) * xdd
    psi = math.atan2(yd, xd) if xd > 1e-9 else math.atan(a * k)
    den = xd * xd + yd * yd
    psid = (xd * ydd - yd * xdd) / den if den > 1e-12 else 0.0
    return Reference(
        np.array([x, y, p["depth_m"], 0.0, 0.0, psi]),
        np.array([xd, yd, 0.0, 0.0, 0.0, psid]),
        np.array([xdd, ydd, 0.0, 0.0, 0.0, 0.0]),
    )


def reference_at(spec: ReferenceSpec, t: float) -> Reference:
    """eta_r, eta_r_dot, eta_r_ddot of a reference path at scenario time t (s). Ramps: linear from the
    previous set-point to the ramp's eta over [at_s, at_s + over_s], constant rate, zero acceleration."""
    if spec.type == "steps":
        eta = spec.eta0.copy() if spec.eta0 is not None else np.zeros(6)
        for at, e in spec.steps:
            if t + 1e-9 >= at:
                eta = e.copy()
        return Reference(eta)
    if spec.type == "sine_path":
        return sine_path_reference(spec.path, t)
    if spec.type == "ramps":
        eta = spec.eta0.copy() if spec.eta0 is not None else np.zeros(6)
        d1 = np.zeros(6)
        for at, over, e in spec.ramps:
            if t + 1e-9 < at:
                break
            if over <= 0.0 or t >= at + over:
                eta = e.copy()
                d1 = np.zeros(6)
            else:
                frac = (t - at) / over
                d1 = (e - eta) / over
                eta = eta + frac * (e - eta)
                break
        return Reference(eta, d1, np.zeros(6))
    w = 2.0 * math.pi / spec.period_s
    arg = w * t + spec.phase_rad
    eta = spec.offset + spec.rate * t + spec.amplitude * np.sin(arg)
    d1 = spec.rate + spec.amplitude * w * np.cos(arg)
    d2 = -spec.amplitude * w * w * np.sin(arg)
    if spec.yaw_along_path:
        vn, ve, an, ae = d1[0], d1[1], d2[0], d2[1]
        v2 = vn * vn + ve * ve
        if v2 > 1e-12:
            eta[5] = math.atan2(ve, vn)
            d1[5] = (vn * ae - ve * an) / v2
            d2[5] = 0.0  # second derivative of the heading left out (small on gentle paths)
    return Reference(eta, d1, d2)


def replay_mission_reference(
    sc: Scenario,
    t: np.ndarray,
    eta: np.ndarray,
    start_s: float,
    eta_start: np.ndarray | None = None,
    origin: GeoOrigin = DEFAULT_ORIGIN,
) -> tuple[np.ndarray, np.ndarray]:
    """The mission reference (eta_r, eta_r_dot per sample) of autopilot.guidance.mission.MissionGuidance,
    replayed on the given trajectory (scenario time t s, eta (n, 6) truth): the metric reference of both
    paths, so the in-process and the HIL runs are judged against the same definition. eta_start: the
    autopilot's estimate reported just before the start (held_estimate; the first leg starts from it, its
    heading sets the first turn); default eta[0]. It differs from what the autopilot flew by the last sensor
    update before its first armed step (sub-millimetre) and by the acceptance checks (truth instead of the
    estimate). arrays["eta_ref_autopilot"] of an in-process run holds the reference the autopilot actually
    used."""

    if sc.mission is None:
        n = len(t)
        refs = [reference_at(sc.reference, float(tk)) for tk in t]
        return (
            np.array([r.eta_r for r in refs]).reshape(n, 6),
            np.array([r.eta_r_dot for r in refs]).reshape(n, 6),
        )
    c = CoreConfig()
    lim = controller_limits(load_vehicle(sc.vehicle), sc.controller.name)  # the core's (AutopilotCore)
    g = MissionGuidance(
        origin, cruise_speed=c.cruise_speed, acceptance_radius=c.acceptance_radius, limits=lim
    )
    out_r, out_d = np.full((len(t), 6), np.nan), np.full((len(t), 6), np.nan)
    if len(t) == 0:
        return out_r, out_d
    e0 = np.asarray(eta[0] if eta_start is None else eta_start, dtype=float)
    g.load(mission_items(sc, origin), e0)
    for k in range(len(t)):
        r = g.reference(float(t[k]) + start_s, e0 if k == 0 else eta[k])
        out_r[k], out_d[k] = r.eta_r, r.eta_r_dot
    return out_r, out_d


# ------------------------------------------------------------------------------- reference set-points
def setpoint_messages(ref: Reference, time_boot_ms: int) -> list:
    """The MAVLink set-points a GCS streams for one sample of a reference (autopilot.guidance.offboard):
    SET_POSITION_TARGET_LOCAL_NED (x, y, z, velocity, acceleration, yaw, yaw rate; MAV_FRAME_LOCAL_NED,
    nothing ignored) and SET_ATTITUDE_TARGET (roll and pitch as a quaternion, the Euler rates as body rates
    through T_Theta^-1; thrust ignored). time_boot_ms: the autopilot's clock at which they apply (ms)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav  # lazy: a mission run never loads the dialect

    e, d, a = ref.eta_r, ref.eta_r_dot, ref.eta_r_ddot
    pos = mav.MAVLink_set_position_target_local_ned_message(
        int(time_boot_ms), 1, 1, MAV_FRAME_LOCAL_NED, 0, *e[:3], *d[:3], *a[:3], e[5], d[5]
    )
    q = euler_to_quat(e[3], e[4], e[5])
    w = t_theta_inv(e[3], e[4]) @ d[3:]
    att = mav.MAVLink_set_attitude_target_message(
        int(time_boot_ms), 1, 1, mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, list(q), *w, 0.0
    )
    return [pos, att]


class SetpointStream:
    """The set-points of a reference-path scenario, one pair per control step from the start, stamped with
    the autopilot's clock (= sim time in lockstep): step k applies at start_us + k period_us and carries
    reference_at(k period). `until(t_s)` yields the pairs stamped up to t_s (s), in order, each once."""

    def __init__(self, spec: ReferenceSpec, start_us: int, period_us: int, duration_s: float) -> None:
        self.spec, self.start_us, self.period_us = spec, int(start_us), int(period_us)
        self.n = math.floor(duration_s * 1e6 / self.period_us + 1e-9) + 2  # one past the end
        self.k = 0

    def stamp_s(self, k: int) -> float:
        return (self.start_us + k * self.period_us) * 1e-6

    def until(self, t_s: float):
        while self.k < self.n and self.stamp_s(self.k) <= t_s + 1e-9:
            k = self.k
            self.k += 1
            ref = reference_at(self.spec, k * self.period_us * 1e-6)
            yield self.stamp_s(k), setpoint_messages(ref, (self.start_us + k * self.period_us) // 1000)

    @property
    def done(self) -> bool:
        return self.k >= self.n


def wire_roundtrip(msgs: list) -> list:
    """The messages as the autopilot decodes them from their MAVLink 2 bytes: every float field (and float
    array, as a list) through float32, the struct conversion pymavlink's pack and parse make; the integer
    fields as they are (they fit their wire types). The messages are changed in place and returned (a
    stream makes fresh ones per step). tests/hil/run/test_gcs_side.py checks it field for field against the
    pymavlink pack + parse it stands for, which costs ~25 us per set-point pair instead of ~3."""
    for m in msgs:
        names, f32 = _float_fields(m)
        vals = []
        for name in names:
            v = getattr(m, name)
            vals.extend(v) if isinstance(v, list | tuple) else vals.append(v)
        it = iter(f32.unpack(f32.pack(*vals)))
        for name in names:
            v = getattr(m, name)
            setattr(m, name, [next(it) for _ in v] if isinstance(v, list | tuple) else next(it))
    return msgs


_FLOAT_FIELDS: dict[type, tuple[list[str], struct.Struct]] = {}


def _float_fields(m) -> tuple[list[str], struct.Struct]:
    """(the float fields of message m, a little-endian struct of all their float32 values, arrays at their
    MAVLink length): per message type, made once."""
    got = _FLOAT_FIELDS.get(type(m))
    if got is None:
        length = dict(zip(m.ordered_fieldnames, m.array_lengths))  # array_lengths is in wire order
        rows = [(n, length[n]) for n, t in zip(m.fieldnames, m.fieldtypes) if t == "float"]
        count = sum(max(k, 1) for _, k in rows)
        got = _FLOAT_FIELDS[type(m)] = ([n for n, _ in rows], struct.Struct(f"<{count}f"))
    return got


def water_density(sc: Scenario) -> float:
    """kg/m^3 the autopilot uses for depth from pressure (its WATER_RHO): the scenario's, else the vehicle
    file's (the operator sets WATER_RHO to the water the vehicle is in)."""

    return float(sc.water_density if sc.water_density is not None else load_vehicle(sc.vehicle).rho_kg_m3)
