"""Compiled inner maths of autopilot.allocation.thrusters.ThrustAllocator (numba): the per-step pseudo-inverse
product with direction-preserving saturation, and the tabulated inverse thrust curves.

Same equations as the allocator's docstring, one call each instead of ~15 numpy calls. Forces in N, tau
body FRD (N / N m), commands normalised [-1, 1].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.checks import clip_unit


@njit(cache=True, fastmath=False)
def saturated_allocation(pinv, tau, f_max, f_min, f_out) -> float:
    """f_out = s pinv tau with the largest s in [0, 1] keeping f_min <= f_out <= f_max; returns s."""
    n = pinv.shape[0]
    s = 1.0
    for i in range(n):
        acc = 0.0
        for j in range(6):
            acc += pinv[i, j] * tau[j]
        f_out[i] = acc
        if acc > 0:
            r = f_max[i] / acc
        elif acc < 0:
            r = f_min[i] / acc
        else:
            r = np.inf
        if r < s:
            s = r
    if s < 0.0:
        s = 0.0
    for i in range(n):
        f_out[i] *= s
    return s


@njit(cache=True, fastmath=False)
def interp_increasing(x, xp, fp, n) -> float:
    """np.interp(x, xp[:n], fp[:n]) for a scalar x and strictly increasing xp[:n]: the same branches and
    arithmetic as numpy's (and numba's) interp, bit for bit, without its per-call arrays (a bisection finds
    the one j with xp[j] <= x < xp[j + 1], where numpy's guessed search finds the same j)."""
    if math.isnan(x):
        return x
    if n == 1:
        return fp[0]
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    lo, hi = 0, n
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if x >= xp[mid]:
            lo = mid + 1
        else:
            hi = mid
    j = lo - 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if math.isnan(r):  # numpy: if NaN one way, try the other
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if math.isnan(r) and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


@njit(cache=True, fastmath=False)
def inverse_curves(f, enabled, f_tab, c_tab, lengths, c_out) -> None:
    """c_out[i] = np.interp(f[i], f_tab[i, :len], c_tab[i, :len]) for enabled thrusters with f[i] != 0, else
    0; clipped to [-1, 1]. f_tab / c_tab: one padded row per thruster (strictly increasing f), lengths its
    valid entries."""
    for i in range(f.shape[0]):
        c = 0.0
        if enabled[i] and f[i] != 0.0:
            c = interp_increasing(f[i], f_tab[i], c_tab[i], lengths[i])
        c_out[i] = min(max(c, -1.0), 1.0)


@njit(cache=True, fastmath=False)
def allocate_commands(pinv, tau, f_max, f_min, enabled, f_tab, c_tab, lengths, f_out, c_out) -> float:
    """Both steps in one call: f_out = saturated_allocation(...), c_out = inverse_curves(f_out, ...) (the
    same two kernels, so the same numbers); returns the scale s."""
    s = saturated_allocation(pinv, tau, f_max, f_min, f_out)
    inverse_curves(f_out, enabled, f_tab, c_tab, lengths, c_out)
    return s


TAU_NOT_FINITE = -1.0  # masked_tau_commands' error returns (a scale is never negative)
F_NOT_FINITE = -2.0


@njit(cache=True, fastmath=False)
def masked_tau_commands(pinv, tau, axes, lim, enabled, tabs, lengths, f_out, c_out) -> float:
    """The control loop's allocation in one call: t = tau * axes (elementwise; axes 1 = keep), then f_out,
    c_out and the scale s as allocate_commands(pinv, t, lim[0], lim[1], enabled, tabs[0], tabs[1], lengths)
    (lim: f_max, f_min in N; tabs: the padded f and c tables). Returns s, or TAU_NOT_FINITE (nothing written)
    or F_NOT_FINITE (f_out not finite) for the caller to raise."""
    t = np.empty(6)
    for j in range(6):
        t[j] = tau[j] * axes[j]
        if not math.isfinite(t[j]):
            return TAU_NOT_FINITE
    s = allocate_commands(pinv, t, lim[0], lim[1], enabled, tabs[0], tabs[1], lengths, f_out, c_out)
    for i in range(f_out.shape[0]):
        if not math.isfinite(f_out[i]):
            return F_NOT_FINITE
    return s


_warm = False


def warm_up() -> None:
    """Load (or compile) both kernels once per process at construction, not at the first armed step."""
    global _warm
    if _warm:
        return
    saturated_allocation(np.zeros((2, 6)), np.zeros(6), np.ones(2), -np.ones(2), np.empty(2))
    tab = np.array([[-1.0, 1.0], [-1.0, 1.0]])
    inverse_curves(
        np.zeros(2), np.ones(2, dtype=bool), tab, tab, np.array([2, 2], dtype=np.int64), np.empty(2)
    )
    clip_unit(np.zeros(2))
    allocate_commands(
        np.zeros((2, 6)), np.zeros(6), np.ones(2), -np.ones(2), np.ones(2, dtype=bool), tab, tab,
        np.array([2, 2], dtype=np.int64), np.empty(2), np.empty(2),
    )  # fmt: skip
    masked_tau_commands(
        np.zeros((2, 6)), np.zeros(6), np.ones(6), np.array([[1.0, 1.0], [-1.0, -1.0]]),
        np.ones(2, dtype=bool), np.array([tab, tab]), np.array([2, 2], dtype=np.int64), np.empty(2),
        np.empty(2),
    )  # fmt: skip
    _warm = True
