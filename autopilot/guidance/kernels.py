"""Compiled evaluation of a mission plan (autopilot.guidance.planner.Plan) at time t, one call per control
step, and of the OFFBOARD set-point trajectories (autopilot.guidance.offboard: setpoint_apply per set-point,
setpoint_reference per control step).

A plan is two tables of rows:

- pieces (N_PIECE floats each): a time window [t0, t0 + T) in which the velocity is v = A + B S(x), x = (t -
  t0) / T, S(x) = 3 x^2 - 2 x^3 (smoothstep). So p = p0 + T (A x + B (x^3 - x^4 / 2)), a = B 6 x (1 - x) / T:
  acceleration zero at both ends, velocity and position continuous when the rows chain (the planner makes
  them). One form covers a speed ramp (A = v0 u, B = (v1 - v0) u), a cruise (B = 0) and a corner blend (A = v
  u1, B = v (u2 - u1)).
- turns (N_TURN floats each): heading psi0 + d Q(x) over [t0, t0 + T), Q(x) = 10 x^3 - 15 x^4 + 6 x^5 (rest to
  rest, peak rate 1.875 d / T, peak acceleration 5.77 d / T^2); turns follow each other, each starting from
  where the last ended.

Before the first row the start state holds (zero acceleration), after the last the end state (heading wrapped
to [-pi, pi)). Roll and pitch are zero. The plain numpy reference of the same formulas is
tests/autopilot/guidance/test_kernels.py's oracle.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# a piece: window, start position (NED m), A and B (NED m/s)
P_T0, P_T, P_P0, P_A, P_B = 0, 1, 2, 5, 8
N_PIECE = 11
# a turn: window, start heading and change (rad)
Y_T0, Y_T, Y_PSI0, Y_D = 0, 1, 2, 3
N_TURN = 4


@njit(cache=True, fastmath=False)
def _find(rows, n, t) -> int:
    """Index of the last row with t0 <= t among the first n (-1 when t is before them all)."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if rows[mid, 0] <= t:
            lo = mid + 1
        else:
            hi = mid
    return lo - 1


@njit(cache=True, fastmath=False)
def plan_reference(pieces, n_pieces, turns, n_turns, psi_start, t, out) -> None:
    """out (3 x 6, written) = [eta_r, eta_r_dot, eta_r_ddot] of the plan at time t (s): the first n_pieces
    rows of pieces, the first n_turns of turns, psi_start the heading before the first turn (rad)."""
    k = _find(pieces, n_pieces, t)
    if k < 0:
        k, x = 0, 0.0
    else:
        x = (t - pieces[k, P_T0]) / pieces[k, P_T] if pieces[k, P_T] > 0 else 1.0
        if x > 1.0:
            x = 1.0
    tt = pieces[k, P_T]
    x2 = x * x
    x3 = x2 * x
    s = 3.0 * x2 - 2.0 * x3
    ii = x3 - 0.5 * x3 * x
    ds = 6.0 * x * (1.0 - x) / tt if tt > 0 else 0.0
    for i in range(3):
        a, b = pieces[k, P_A + i], pieces[k, P_B + i]
        out[0, i] = pieces[k, P_P0 + i] + tt * (a * x + b * ii)
        out[1, i] = a + b * s
        out[2, i] = b * ds
    j = _find(turns, n_turns, t)
    if j < 0:
        psi, r, ra = psi_start, 0.0, 0.0
    else:
        ty, d = turns[j, Y_T], turns[j, Y_D]
        y = (t - turns[j, Y_T0]) / ty if ty > 0 else 1.0
        if y >= 1.0:
            psi, r, ra = turns[j, Y_PSI0] + d, 0.0, 0.0
        else:
            y2 = y * y
            y3 = y2 * y
            psi = turns[j, Y_PSI0] + d * (10.0 * y3 - 15.0 * y3 * y + 6.0 * y3 * y2)
            r = d / ty * (30.0 * y2 - 60.0 * y3 + 30.0 * y2 * y2)
            ra = d / (ty * ty) * (60.0 * y - 180.0 * y2 + 120.0 * y3)
    out[0, 3] = out[0, 4] = out[1, 3] = out[1, 4] = out[2, 3] = out[2, 4] = 0.0
    out[0, 5] = (psi + math.pi) % (2.0 * math.pi) - math.pi
    out[1, 5], out[2, 5] = r, ra


# OFFBOARD set-point state (autopilot.guidance.offboard.OffboardSetpoints._st), one column per DOF
S_P, S_V, S_A, S_T0 = 0, 1, 2, 3  # rows: position, rate, acceleration, the time (s) they apply from


@njit(cache=True, fastmath=False)
def setpoint_apply(st, dofs, pos, rate, acc, stamp) -> None:
    """Apply one set-point stamped ``stamp`` (s) to the DOFs ``dofs`` of st (4 x 6, in place): its position
    where finite, else where the DOF's trajectory is at the stamp (p + v dt + a dt^2 / 2); its rate and
    acceleration where finite, else 0; the stamp as the DOF's new start time."""
    for k in range(dofs.shape[0]):
        i = dofs[k]
        dt = stamp - st[S_T0, i]
        p_now = st[S_P, i] + st[S_V, i] * dt + 0.5 * st[S_A, i] * dt * dt
        st[S_P, i] = pos[i] if math.isfinite(pos[i]) else p_now
        st[S_V, i] = rate[i] if math.isfinite(rate[i]) else 0.0
        st[S_A, i] = acc[i] if math.isfinite(acc[i]) else 0.0
        st[S_T0, i] = stamp


@njit(cache=True, fastmath=False)
def setpoint_reference(st, t, out) -> None:
    """out (3 x 6, written) = [eta_r, eta_r_dot, eta_r_ddot] at time t (s) of the set-point trajectories in
    st (setpoint_apply): per DOF p + v dt + a dt^2 / 2, v + a dt and a, dt = t - its start time."""
    for i in range(6):
        dt = t - st[S_T0, i]
        a = st[S_A, i]
        out[0, i] = st[S_P, i] + st[S_V, i] * dt + 0.5 * a * dt * dt
        out[1, i] = st[S_V, i] + a * dt
        out[2, i] = a


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process, not at the first step of a mission or of OFFBOARD.
    Idempotent."""
    global _warm
    if _warm:
        return
    pieces = np.zeros((1, N_PIECE))
    pieces[0, P_T] = 1.0
    turns = np.zeros((1, N_TURN))
    turns[0, Y_T] = 1.0
    plan_reference(pieces, 1, turns, 1, 0.0, 0.5, np.empty((3, 6)))
    st = np.zeros((4, 6))
    z = np.zeros(6)
    setpoint_apply(st, np.arange(6), z, z, z, 0.0)
    setpoint_reference(st, 0.0, np.empty((3, 6)))
    _warm = True
