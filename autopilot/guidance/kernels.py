"""Compiled reference of one mission leg (autopilot.guidance.mission._Leg.evaluate), one call per control
step.

The same profile as the guidance module docstring, written out on scalars: a quintic rest-to-rest yaw turn,
then the path coordinate s with smoothstep speed ramps and a cruise; eta_r = [p0 + s u, 0, 0, psi] (NED m,
ZYX rad) and its first two time derivatives. Every expression is the Python one, term for term (powers as
math.pow, the same libm pow that Python's ``x**n`` calls; min/max as Python's two-argument builtins), so the
numbers are the same bit for bit (tests/autopilot/guidance/test_guidance.py compares both).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# layout of a leg's packed constants (_Leg._par)
L_T0, L_YAW0, L_DYAW, L_TYAW, L_V, L_TACC, L_TCRUISE, L_TMOVE, L_LENGTH, L_DURATION = range(10)
L_P0, L_U = 10, 13  # 3 each: start point (NED m) and unit direction
# the exponents 2..5, read from the array: LLVM turns a literal pow(x, 2.0) into x * x, which differs from
# Python's x**2 (libm pow) in the last bit now and then; an exponent it cannot see keeps the libm call
L_E2 = 16
N_LEG = 20
EXPONENTS = (2.0, 3.0, 4.0, 5.0)


@njit(cache=True, fastmath=False)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, fastmath=False)
def _ramp(v, ta, tt, e2, e3, e4):
    """Ramp-up from rest at speed v over ta s: (s, v, a) at tt (_Leg._ramp); e2..e4: the exponents 2..4."""
    if ta <= 0:
        return 0.0, 0.0, 0.0
    x = tt / ta
    if 0.0 > x:  # max(x, 0.0)
        x = 0.0
    if 1.0 < x:  # min(x, 1.0)
        x = 1.0
    return (
        v * ta * (math.pow(x, e3) - 0.5 * math.pow(x, e4)),
        v * (3 * math.pow(x, e2) - 2 * math.pow(x, e3)),
        v / ta * (6 * x - 6 * math.pow(x, e2)),
    )


@njit(cache=True, fastmath=False)
def leg_reference(par, t, out) -> bool:
    """out (3 x 6, written) = [eta_r, eta_r_dot, eta_r_ddot] of the leg with constants par (L_* layout) at
    time t (s); True once the leg's duration has passed (_Leg.evaluate)."""
    tl = t - par[L_T0]
    e2, e3, e4, e5 = par[L_E2], par[L_E2 + 1], par[L_E2 + 2], par[L_E2 + 3]
    # yaw turn (_Leg.yaw)
    yaw0, d, tt = par[L_YAW0], par[L_DYAW], par[L_TYAW]
    if tt <= 0 or tl >= tt:
        yaw, yr, ya = _wrap(yaw0 + d), 0.0, 0.0
    else:
        x = tl
        if 0.0 > x:  # max(ty, 0.0)
            x = 0.0
        x = x / tt
        x2, x3, x4, x5 = math.pow(x, e2), math.pow(x, e3), math.pow(x, e4), math.pow(x, e5)
        yaw = _wrap(yaw0 + d * (10 * x3 - 15 * x4 + 6 * x5))
        yr = d / tt * (30 * x2 - 60 * x3 + 30 * x4)
        ya = d / math.pow(tt, e2) * (60 * x - 180 * x2 + 120 * x3)
    # translation (_Leg.path)
    tm = tl - tt
    v, t_acc, t_cruise, t_move, length = par[L_V], par[L_TACC], par[L_TCRUISE], par[L_TMOVE], par[L_LENGTH]
    if tm <= 0:
        s, sd, sdd = 0.0, 0.0, 0.0
    elif tm >= t_move:
        s, sd, sdd = length, 0.0, 0.0
    elif tm < t_acc:
        s, sd, sdd = _ramp(v, t_acc, tm, e2, e3, e4)
    elif tm < t_acc + t_cruise:
        s, sd, sdd = 0.5 * v * t_acc + v * (tm - t_acc), v, 0.0
    else:
        s, sd, sdd = _ramp(v, t_acc, t_move - tm, e2, e3, e4)
        s, sdd = length - s, -sdd
    for i in range(3):
        u = par[L_U + i]
        out[0, i] = par[L_P0 + i] + s * u
        out[1, i] = sd * u
        out[2, i] = sdd * u
    out[0, 3] = out[0, 4] = out[1, 3] = out[1, 4] = out[2, 3] = out[2, 4] = 0.0
    out[0, 5], out[1, 5], out[2, 5] = yaw, yr, ya
    return tl >= par[L_DURATION]


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernel once per process, not at the first step of a mission. Idempotent."""
    global _warm
    if _warm:
        return
    par = np.zeros(N_LEG)
    par[L_TYAW], par[L_V], par[L_TACC], par[L_TMOVE], par[L_LENGTH] = 1.0, 0.25, 7.5, 20.0, 4.0
    par[L_E2 : L_E2 + 4] = EXPONENTS
    leg_reference(par, 0.5, np.empty((3, 6)))
    _warm = True
