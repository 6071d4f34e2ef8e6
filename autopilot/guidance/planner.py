"""The mission reference between two stops: straight legs blended through the corners, with a speed profile
inside the vehicle's limits (autopilot.guidance.limits.MotionLimits), as rows for the compiled evaluation
(autopilot.guidance.kernels).

A chain starts at a point (at rest, or moving along its first leg at speed s0 when the plan is remade for a
new cruise speed) and runs through the corners P_1 .. P_n-1 to the stop P_n, reached at rest. Every motion
piece has the velocity v = A + B S(x), S the smoothstep (kernels docstring), so acceleration is zero where
pieces meet and position, velocity and acceleration are continuous.

Corner blend (corner P_i between legs of unit directions u1, u2, passed at speed v): the velocity turns from
v u1 to v u2 over T with the smoothstep, centred on the time the straight legs would meet at P_i. The path
leaves leg 1 v T / 2 before the corner and joins leg 2 v T / 2 after it, exactly on the line (the integral of
S over the blend is 1/2). Its peak acceleration is 1.5 v |u2 - u1| / T and its largest distance from the
corner (at the middle) e = 0.09375 v T |u2 - u1| (the integral of S over [0, 1/2] is 3/32), with |u2 - u1| =
2 sin(turn / 2). The corner speed is the largest v <= the cruise speeds of both legs with
  T = max(1.5 v |du| / a_max, min_ramp_s)   (acceleration and bandwidth limits),
  e <= BLEND_SHARE * acceptance radius       (the blend stays well inside the radius),
  v T / 2 <= L / 2 for both legs             (a blend takes at most half of each leg),
which for 90 deg at 0.3 m/s on bluerov2-heavy (2.1 m/s^2, 2 s) is the cruise speed: T = 2 s, e = 8 cm.

Speed on a leg: from the entry speed to the cruise speed and down to the exit speed with smoothstep ramps of
T = max(1.5 |dv| / a_max, min_ramp_s) (peak acceleration a_max), covering (v0 + v1) / 2 T; corner speeds are
lowered (a backward then a forward pass) until every leg's ramps fit in what the blends leave of it, and a
short leg lowers its peak speed. Pure: no I/O, time passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.guidance.kernels import N_PIECE, N_TURN, P_A, P_B, P_P0, P_T, P_T0, Y_D, Y_PSI0, Y_T, Y_T0
from autopilot.guidance.limits import MotionLimits

BLEND_SHARE = 0.5  # a blend's distance from its corner stays within this share of the acceptance radius; the
# other half is the tracking error's (ours: < 4 cm on bluerov2-square, docs/ardusub-results.md)
MIN_DU = 1e-6  # |u2 - u1| below this: collinear legs, no blend
DU_E, DU_A = 3.0 / 32.0, 1.5  # blend: e = DU_E v T |du|, peak acceleration = DU_A v |du| / T
QUINTIC_RATE, QUINTIC_ACC = 1.875, 10.0 / math.sqrt(3.0)  # Q's peak rate and acceleration per d / T^k


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ramp_time(v0: float, v1: float, a: float, t_min: float) -> float:
    """Duration (s) of a smoothstep speed change v0 -> v1 (m/s) with peak acceleration <= a (m/s^2) and at
    least t_min s (0 when equal)."""
    dv = abs(v1 - v0)
    if dv <= 1e-12:
        return 0.0
    return max(1.5 * dv / a, t_min)


def ramp_distance(v0: float, v1: float, a: float, t_min: float) -> float:
    return 0.5 * (v0 + v1) * ramp_time(v0, v1, a, t_min)


def blend_time(v: float, du: float, a: float, t_min: float) -> float:
    if du < MIN_DU or v <= 0:
        return 0.0
    return max(DU_A * v * du / a, t_min)


def corner_speed(
    v_max: float, du: float, radius: float, l_in: float, l_out: float, a: float, t_min: float
) -> float:
    """The largest speed (m/s) <= v_max at which a corner of |u2 - u1| = du is blended with peak acceleration
    <= a and a blend of >= t_min s, within the radius share and half of each leg (module docstring)."""
    if du < MIN_DU:
        return v_max
    d = BLEND_SHARE * radius
    half = 0.5 * min(l_in, l_out)  # v T / 2 <= half  ->  v T <= 2 half
    cands = [
        v_max,
        math.sqrt(d * a / (DU_E * DU_A * du * du)),
        math.sqrt(2 * half * a / (DU_A * du)),
    ]
    if t_min > 0:
        cands += [d / (DU_E * du * t_min), 2 * half / t_min]
    return max(min(cands), 0.0)


def turn_time(d: float, lim: MotionLimits) -> float:
    """Duration (s) of a quintic heading change d (rad) within the yaw limits and the ramp floor."""
    a = abs(d)
    if a <= 1e-12:
        return 0.0
    t = max(QUINTIC_RATE * a / lim.yaw_rate, lim.min_ramp_s)
    if math.isfinite(lim.yaw_accel):
        t = max(t, math.sqrt(QUINTIC_ACC * a / lim.yaw_accel))
    return t


@dataclass
class Plan:
    """Rows for the kernel, and what the guidance needs to follow them: per leg (index into the chain) the
    time at which the reference passes its end corner (`leg_end`), the end of the motion (`t_move`), the end
    of everything (`t_end`, turns included), and per piece the leg it belongs to."""

    pieces: np.ndarray
    turns: np.ndarray
    n_pieces: int
    n_turns: int
    psi_start: float
    leg_end: list[float]
    t_move: float
    t_end: float
    piece_leg: list[int] = field(default_factory=list)

    def piece_at(self, t: float) -> int:
        k = int(np.searchsorted(self.pieces[: self.n_pieces, P_T0], t, side="right")) - 1
        return max(k, 0)

    def piece_end(self, k: int) -> float:
        return float(self.pieces[k, P_T0] + self.pieces[k, P_T])

    def state_at_piece_end(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (NED) at the end of piece k (acceleration is zero there)."""
        row = self.pieces[k]
        tt = row[P_T]
        a, b = row[P_A : P_A + 3], row[P_B : P_B + 3]
        return row[P_P0 : P_P0 + 3] + tt * (a + 0.5 * b), a + b


class _Rows:
    """Growing piece rows, chained end to start."""

    def __init__(self, t0: float, p0: np.ndarray) -> None:
        self.rows: list[list[float]] = []
        self.legs: list[int] = []
        self.t, self.p = float(t0), np.asarray(p0, dtype=float).copy()

    def add(self, dur: float, a: np.ndarray, b: np.ndarray, leg: int) -> None:
        if dur <= 0:
            return
        self.rows.append([self.t, dur, *self.p.tolist(), *a.tolist(), *b.tolist()])
        self.legs.append(leg)
        self.t += dur
        self.p = self.p + dur * (a + 0.5 * b)

    def straight(self, u: np.ndarray, v0: float, v1: float, dur: float, leg: int) -> None:
        self.add(dur, v0 * u, (v1 - v0) * u, leg)


def _fit(lo: float, hi: float, ok) -> float:
    """The largest x in [lo, hi] with ok(x) (ok(lo) assumed), by bisection."""
    if ok(hi):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def plan_chain(
    t0: float,
    start: np.ndarray,
    s0: float,
    points: list[np.ndarray],
    speeds: list[float],
    radii: list[float],
    lim: MotionLimits,
) -> tuple[_Rows, list[float]]:
    """Motion rows from `start` (NED m, moving at s0 m/s along the first leg) through points[:-1] to the
    stop points[-1] (at rest); speeds[i] the cruise speed of leg i (to points[i]), radii[i] the acceptance
    radius at points[i]. Legs must be longer than 1e-9 m. Returns the rows and each leg's corner time."""
    # long: one pass over the chain's geometry, the two speed passes and the emission of the rows share the
    # leg tables; split, they would pass six lists around
    pts = [np.asarray(start, dtype=float)] + [np.asarray(p, dtype=float) for p in points]
    n = len(points)
    u = [(pts[i + 1] - pts[i]) / np.linalg.norm(pts[i + 1] - pts[i]) for i in range(n)]
    length = [float(np.linalg.norm(pts[i + 1] - pts[i])) for i in range(n)]
    du = [float(np.linalg.norm(u[i + 1] - u[i])) for i in range(n - 1)]
    tm = lim.min_ramp_s
    a_leg = [lim.accel_along(u[i]) for i in range(n)]  # along each leg, and across each corner
    a_c = [lim.accel_along(u[i + 1] - u[i]) for i in range(n - 1)]
    # node speeds: c[0] start, c[i] at corner i (end of leg i-1), c[n] = 0 at the stop
    c = [float(s0)] + [
        corner_speed(min(speeds[i], speeds[i + 1]), du[i], radii[i], length[i], length[i + 1], a_c[i], tm)
        for i in range(n - 1)
    ] + [0.0]  # fmt: skip

    def half(i: int, v: float) -> float:  # blend half-length at node i (1..n-1) at speed v
        return 0.0 if i <= 0 or i >= n else 0.5 * v * blend_time(v, du[i - 1], a_c[i - 1], tm)

    def straight_len(i: int, v_in: float, v_out: float) -> float:  # what the blends leave of leg i
        return length[i] - half(i, v_in) - half(i + 1, v_out)

    for i in range(n - 1, 0, -1):  # backward: leg i must slow from c[i] to c[i + 1]
        if c[i] > c[i + 1]:
            c[i] = _fit(
                c[i + 1],
                c[i],
                lambda v, i=i: ramp_distance(v, c[i + 1], a_leg[i], tm) <= straight_len(i, v, c[i + 1]),
            )
    for i in range(n - 1):  # forward: leg i must speed up from c[i] to c[i + 1]
        if c[i + 1] > c[i]:
            c[i + 1] = _fit(
                c[i],
                c[i + 1],
                lambda v, i=i: ramp_distance(c[i], v, a_leg[i], tm) <= straight_len(i, c[i], v),
            )
    rows = _Rows(t0, pts[0])
    leg_end = []
    for i in range(n):
        v0, v1, vc, a = c[i], c[i + 1], max(speeds[i], c[i + 1]), a_leg[i]
        s = max(straight_len(i, v0, v1), 0.0)
        if v0 <= vc and ramp_distance(v0, vc, a, tm) + ramp_distance(vc, v1, a, tm) > s:  # short: lower peak

            def fits(w, v0=v0, v1=v1, s=s, a=a):
                return ramp_distance(v0, w, a, tm) + ramp_distance(w, v1, a, tm) <= s

            vc = _fit(max(v0, v1), vc, fits)
        d_up, d_down = ramp_distance(v0, vc, a, tm), ramp_distance(vc, v1, a, tm)
        if d_up + d_down > s + 1e-12:  # only when the start speed cannot be shed in time: steeper ramp
            rows.straight(u[i], v0, v1, 2.0 * s / max(v0 + v1, 1e-9), i)
        else:
            rows.straight(u[i], v0, vc, ramp_time(v0, vc, a, tm), i)
            if vc > 1e-9:
                rows.straight(u[i], vc, vc, (s - d_up - d_down) / vc, i)
            rows.straight(u[i], vc, v1, ramp_time(vc, v1, a, tm), i)
        if i < n - 1:
            tb = blend_time(v1, du[i], a_c[i], tm)
            if tb > 0:  # one piece from v1 u[i] to v1 u[i + 1], centred on the corner
                leg_end.append(rows.t + 0.5 * tb)
                rows.add(tb, v1 * u[i], v1 * (u[i + 1] - u[i]), i)
            else:
                leg_end.append(rows.t)
        else:
            rows.p = pts[n].copy()  # the stop itself, not its chained rounding
            leg_end.append(rows.t)
    return rows, leg_end


def plan_turns(
    t0: float,
    psi0: float,
    kept: list[list[float]],
    wishes: list[tuple[float, float, bool]],
    lim: MotionLimits,
) -> list[list[float]]:
    """Turn rows: the `kept` ones (already under way), then one per wish (t, heading rad, centred): a quintic
    to that heading starting at t (or centred on t), never before the previous turn has ended or before t0."""
    rows = [list(r) for r in kept]
    psi = psi0 if not rows else rows[-1][Y_PSI0] + rows[-1][Y_D]
    free = t0 if not rows else max(t0, rows[-1][Y_T0] + rows[-1][Y_T])
    for t, heading, centred in wishes:
        d = _wrap(heading - psi)
        dur = turn_time(d, lim)
        if dur <= 0:
            continue
        start = max(t - 0.5 * dur if centred else t, free)
        row = [0.0] * N_TURN
        row[Y_T0], row[Y_T], row[Y_PSI0], row[Y_D] = start, dur, psi, d
        rows.append(row)
        psi += d
        free = start + dur
    return rows


def as_plan(rows: _Rows, leg_end: list[float], turns: list[list[float]], psi_start: float) -> Plan:
    pieces = np.array(rows.rows, dtype=float).reshape(-1, N_PIECE)
    if len(pieces) == 0:  # nothing moves: one resting piece at the start
        pieces = np.zeros((1, N_PIECE))
        pieces[0, P_T0], pieces[0, P_T] = rows.t, 1e-9
        pieces[0, P_P0 : P_P0 + 3] = rows.p
        rows.legs = [0]
    else:  # the last piece ends exactly at the stop: rest there
        last = np.zeros(N_PIECE)
        last[P_T0], last[P_T] = rows.t, 1e-9
        last[P_P0 : P_P0 + 3] = rows.p
        pieces = np.vstack([pieces, last])
        rows.legs.append(rows.legs[-1])
    tr = np.array(turns, dtype=float).reshape(-1, N_TURN)
    n_t = len(tr)
    if n_t == 0:
        tr = np.zeros((1, N_TURN))
    t_move = rows.t
    t_end = max(t_move, float(tr[n_t - 1, Y_T0] + tr[n_t - 1, Y_T]) if n_t else t_move)
    return Plan(pieces, tr, len(pieces), n_t, float(psi_start), leg_end, t_move, t_end, list(rows.legs))
