"""Compiled per-thruster failsafe checks of autopilot.failsafe.monitor (numba, one call per control step).

The rules are the monitor's (its module docstring: ESC lost, thruster dead, thruster stuck); this module
holds them over arrays so a control step of n thrusters is one call of a few microseconds instead of n
Python passes over per-thruster objects. State lives in preallocated arrays owned by
autopilot.failsafe.thrusters.ThrusterChecks (the row names below); what the Python side must announce or
record comes back as event rows, in the order the checks run (thruster by thruster: its ESC, then the dead
rule, then the stuck rule), so the monitor writes the same texts in the same order.

The observation arrays (EscBank): `obs` (6 x n) float64 rows OBS_* with NaN where a value is missing,
`present` (6 x n) bool. A missing value and NaN mean the same to every rule except three, which read
`present`: a missing error count leaves the last one standing (a NaN one replaces it, and no count is
above NaN), a missing rpm makes a thruster "not commanded" (a NaN one is commanded and not "not
turning"), and a missing rpm time is no rpm sample for the stuck window (a NaN one is a fresh sample each
time, NaN != NaN).

Python's semantics are kept where they show: min/max keep the first of equal values (the sign of a zero
command in a stuck text), NaN compares false, the command's low-pass uses the same libm exp.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# observation rows (EscBank.obs / .present)
OBS_SEEN, OBS_ERRORS, OBS_HEALTH, OBS_CMD, OBS_RPM, OBS_RPM_T = 0, 1, 2, 3, 4, 5
N_OBS = 6

# parameter vector (FailsafeParams fields, ThrusterChecks.PARAM_FIELDS order)
P_TIMEOUT, P_ERR_HOLD, P_DEAD_CMD, P_DEAD_RPM, P_DEAD_AFTER, P_CMD_TAU = 0, 1, 2, 3, 4, 5
P_RETRY, P_ALIVE, P_WINDOW, P_SPAN, P_RPM_TOL, P_CONFIRM = 6, 7, 8, 9, 10, 11
N_PAR = 12

# float state rows (NaN: none yet; the last error count and the two rules' last rpm times are NaN until
# one is seen, so "changed since" is a plain != and a missing value never compares)
F_ERR_SINCE, F_ERR_LAST, F_DEAD_AT, F_BAD_SINCE, F_OK_SINCE, F_QUIET_SINCE = 0, 1, 2, 3, 4, 5
F_STUCK_BAD_SINCE, F_DEAD_RPM_T, F_CMD_LP, F_CMD_LP_T, F_STUCK_RPM_T = 6, 7, 8, 9, 10
N_FLOAT = 11
# integer state rows: flags (0/1: the rules' flags, the three triggers' active / made), the head and count
# of each window ring, and the allocation mask
B_DEAD, B_STUCK, B_ESC_ON, B_THR_ON, B_STUCK_ON, B_ESC_MADE, B_THR_MADE, B_STUCK_MADE = 0, 1, 2, 3, 4, 5, 6, 7
R_CMD_HEAD, R_CMD_COUNT, R_RPM_HEAD, R_RPM_COUNT = 8, 9, 10, 11
M_ON = 12  # 1: the allocator may use thruster i
N_INT = 13
# window planes (W_* x n x capacity, a power of two: ring indices wrap with a mask): the command window's
# times and values, the rpm window's
W_CMD_T, W_CMD, W_RPM_T, W_RPM = 0, 1, 2, 3

# event rows (kind, thruster, a, b, c)
EV_MADE = 0  # a trigger evaluated for the first time: a = 0 esc, 1 thr, 2 stuck (the monitor's dict order)
EV_ESC_LOST, EV_ESC_BACK = 1, 2  # a = 1 silent, 0 reporting errors
EV_DEAD, EV_TURNING = 3, 4  # dead: a = rpm, b = the low-passed command
EV_STUCK, EV_FOLLOWS = 5, 6  # stuck: a = rpm, b, c = command min, max over the window
EV_STUCK_ON, EV_STUCK_OFF = 7, 8  # the stuck trigger's edges (no text)
EVENTS_PER_THRUSTER = 7  # at most: 3 made, the esc edge, the dead edge, the stuck text, the stuck edge
N_EV_COLS = 5

# thruster_step's return code: events << 2 | MASK_CHANGED | BAD; GROW (nothing done): a window is full
MASK_CHANGED, BAD, GROW = 2, 1, -1

NODE_HEALTH_ERROR = 2.0  # uavcan.protocol.NodeStatus health ERROR


@njit(cache=True, inline="always")
def _event(ev, k, kind, i, a, b, c):
    ev[k, 0], ev[k, 1], ev[k, 2], ev[k, 3], ev[k, 4] = kind, i, a, b, c
    return k + 1


@njit(cache=True, inline="always")
def _dead_rule(i, t, obs, present, par, fs, st, ev, k):
    """Thruster i's dead rule (the monitor's "thruster dead"); returns (dead, events written so far)."""
    cmd, rpm = obs[OBS_CMD, i], obs[OBS_RPM, i]
    if math.isfinite(cmd):
        # the command low-passed over the motor's lag: a command chattering about zero leaves it still
        lp_t = fs[F_CMD_LP_T, i]
        dt = t - lp_t if math.isfinite(lp_t) else 0.0
        a = 1.0 if dt <= 0 else 1.0 - math.exp(-dt / par[P_CMD_TAU])
        lp = fs[F_CMD_LP, i]
        lp = cmd if not math.isfinite(lp) else lp + a * (cmd - lp)
        fs[F_CMD_LP, i], fs[F_CMD_LP_T, i] = lp, t
        cmd = lp
    commanded = present[OBS_RPM, i] and math.isfinite(cmd) and abs(cmd) >= par[P_DEAD_CMD]
    # fresh rpm samples only: a Status decoded long ago says nothing about the command given since
    has_rt, rt = present[OBS_RPM_T, i], obs[OBS_RPM_T, i]
    fresh = (not has_rt) or rt != fs[F_DEAD_RPM_T, i]
    fs[F_DEAD_RPM_T, i] = rt
    if not fresh:
        pass
    elif commanded and abs(rpm) < par[P_DEAD_RPM]:
        if math.isnan(fs[F_BAD_SINCE, i]):
            fs[F_BAD_SINCE, i] = t
        fs[F_OK_SINCE, i] = math.nan
        if st[B_DEAD, i] == 0 and t - fs[F_BAD_SINCE, i] >= par[P_DEAD_AFTER]:
            st[B_DEAD, i], fs[F_DEAD_AT, i] = 1, t
    elif commanded:
        fs[F_BAD_SINCE, i] = math.nan
        if math.isnan(fs[F_OK_SINCE, i]):
            fs[F_OK_SINCE, i] = t
    else:
        fs[F_BAD_SINCE, i] = math.nan
    if st[B_DEAD, i] != 0 and t - fs[F_DEAD_AT, i] >= par[P_RETRY]:
        st[B_DEAD, i] = 0  # on trial: given back to the allocator, re-detected if still dead
        fs[F_BAD_SINCE, i] = fs[F_OK_SINCE, i] = math.nan
    ok_since = fs[F_OK_SINCE, i]
    turning = not math.isnan(ok_since) and t - ok_since >= par[P_ALIVE]
    dead = st[B_DEAD, i] != 0
    was = st[B_THR_ON, i] != 0
    cond = dead or (was and not turning)
    if st[B_THR_MADE, i] == 0:
        st[B_THR_MADE, i] = 1
        k = _event(ev, k, EV_MADE, i, 1.0, 0.0, 0.0)
    if cond and not was:
        st[B_THR_ON, i] = 1
        k = _event(ev, k, EV_DEAD, i, rpm, cmd, 0.0)
    elif was and not cond:
        st[B_THR_ON, i] = 0
        k = _event(ev, k, EV_TURNING, i, 0.0, 0.0, 0.0)
    return dead, k


@njit(cache=True, inline="always")
def _window_range(win, plane, i, head, count):
    """(min, max) of one window, oldest first, as Python's min/max (the first of equal values kept)."""
    wrap = win.shape[2] - 1
    lo = hi = win[plane, i, head]
    for j in range(1, count):
        v = win[plane, i, (head + j) & wrap]
        if v < lo:
            lo = v
        if v > hi:
            hi = v
    return lo, hi


@njit(cache=True, inline="always")
def _stuck_evidence(i, t, par, st, win):
    """(command moved but rpm did not, or turned the wrong way; command min, max) over thruster i's window
    (0, 0 when the evidence does not hold)."""
    wrap = win.shape[2] - 1
    rh, rc = st[R_RPM_HEAD, i], st[R_RPM_COUNT, i]
    half = 0.5 * par[P_WINDOW]
    if rc < 3:
        return False, 0.0, 0.0
    rt_first, rt_last = win[W_RPM_T, i, rh], win[W_RPM_T, i, (rh + rc - 1) & wrap]
    if rt_last - rt_first < half or t - rt_last > half:  # too short a window, or rpm not current
        return False, 0.0, 0.0
    for j in range(rc):
        if abs(win[W_RPM, i, (rh + j) & wrap]) < par[P_DEAD_RPM]:  # not turning: not still, not the wrong way
            return False, 0.0, 0.0
    r_min, r_max = _window_range(win, W_RPM, i, rh, rc)
    c_min, c_max = _window_range(win, W_CMD, i, st[R_CMD_HEAD, i], st[R_CMD_COUNT, i])
    bad = False
    if r_max - r_min < par[P_RPM_TOL]:  # still: stuck if the command moved
        bad = c_max - c_min >= par[P_SPAN]
    if not bad and r_max < 0:  # every command one way (and real), every rpm the other
        bad = c_min >= par[P_DEAD_CMD]
    if not bad and r_min > 0:
        bad = c_max <= -par[P_DEAD_CMD]
    if bad:
        return True, c_min, c_max
    return False, 0.0, 0.0


@njit(cache=True, inline="always")
def _push(win, plane, st, head_row, i, t, v):
    """Append (t, v) to the window of planes (plane, plane + 1) whose ring is st rows head_row, +1."""
    j = (st[head_row, i] + st[head_row + 1, i]) & (win.shape[2] - 1)
    win[plane, i, j], win[plane + 1, i, j] = t, v
    st[head_row + 1, i] += 1


@njit(cache=True, inline="always")
def _expire(win, plane, st, head_row, i, t, window):
    """Drop the samples older than `window` s from the front of a window."""
    wrap = win.shape[2] - 1
    while st[head_row + 1, i] > 0 and t - win[plane, i, st[head_row, i]] > window:
        st[head_row, i] = (st[head_row, i] + 1) & wrap
        st[head_row + 1, i] -= 1


@njit(cache=True, inline="always")
def _stuck_rule(i, t, obs, present, par, fs, st, win, ev, k):
    """Thruster i's stuck rule (the monitor's "thruster stuck"); returns (stuck, events written so far)."""
    cmd, rpm = obs[OBS_CMD, i], obs[OBS_RPM, i]
    if not (math.isfinite(cmd) and math.isfinite(rpm)):  # a missing one is NaN
        return st[B_STUCK, i] != 0, k
    _push(win, W_CMD_T, st, R_CMD_HEAD, i, t, cmd)
    rt = obs[OBS_RPM_T, i]
    if present[OBS_RPM_T, i] and rt != fs[F_STUCK_RPM_T, i]:
        fs[F_STUCK_RPM_T, i] = rt
        _push(win, W_RPM_T, st, R_RPM_HEAD, i, t, rpm)
    _expire(win, W_CMD_T, st, R_CMD_HEAD, i, t, par[P_WINDOW])
    _expire(win, W_RPM_T, st, R_RPM_HEAD, i, t, par[P_WINDOW])
    if st[B_STUCK, i] == 0:
        bad, lo, hi = _stuck_evidence(i, t, par, st, win)
        if not bad:
            fs[F_STUCK_BAD_SINCE, i] = math.nan
        elif math.isnan(fs[F_STUCK_BAD_SINCE, i]):
            fs[F_STUCK_BAD_SINCE, i] = t
        elif t - fs[F_STUCK_BAD_SINCE, i] >= par[P_CONFIRM]:
            st[B_STUCK, i], fs[F_QUIET_SINCE, i] = 1, math.nan
            k = _event(ev, k, EV_STUCK, i, rpm, lo, hi)
    elif abs(rpm) < par[P_DEAD_RPM]:  # masked: commanded 0, and now it follows
        if math.isnan(fs[F_QUIET_SINCE, i]):
            fs[F_QUIET_SINCE, i] = t
        if t - fs[F_QUIET_SINCE, i] >= par[P_ALIVE]:
            st[B_STUCK, i] = 0
            fs[F_STUCK_BAD_SINCE, i] = math.nan
            st[R_CMD_HEAD, i] = st[R_CMD_COUNT, i] = st[R_RPM_HEAD, i] = st[R_RPM_COUNT, i] = 0
            k = _event(ev, k, EV_FOLLOWS, i, 0.0, 0.0, 0.0)
    else:
        fs[F_QUIET_SINCE, i] = math.nan
    stuck = st[B_STUCK, i] != 0
    if st[B_STUCK_MADE, i] == 0:
        st[B_STUCK_MADE, i] = 1
        k = _event(ev, k, EV_MADE, i, 2.0, 0.0, 0.0)
    if stuck != (st[B_STUCK_ON, i] != 0):
        st[B_STUCK_ON, i] = stuck
        k = _event(ev, k, EV_STUCK_ON if stuck else EV_STUCK_OFF, i, 0.0, 0.0, 0.0)
    return stuck, k


@njit(cache=True)
def thruster_step(t, obs, present, par, fs, st, win, bus_fault, ev):
    """One control step at loop time t (s) of every thruster's ESC, dead and stuck checks.

    obs, present: the EscBank (6 x n); par: the P_* parameters; fs (F_* x n), st (N_INT x n) and win
    (W_* x n x capacity): the state, updated in place (st[M_ON]: the allocation mask). Writes the events
    into ev (EVENTS_PER_THRUSTER * n rows). Returns events << 2 | MASK_CHANGED (st[M_ON] changed) | BAD
    (some thruster masked, dead or stuck), or GROW with nothing changed when a window is full (the caller
    grows the windows and calls again)."""
    n = obs.shape[1]
    cap = win.shape[2]
    for i in range(n):
        if st[R_CMD_COUNT, i] >= cap or st[R_RPM_COUNT, i] >= cap:
            return GROW
    k = 0
    changed = False
    bad = False
    for i in range(n):
        silent = t - obs[OBS_SEEN, i] > par[P_TIMEOUT]
        if present[OBS_ERRORS, i]:
            errors = obs[OBS_ERRORS, i]
            if errors > fs[F_ERR_LAST, i]:
                fs[F_ERR_SINCE, i] = t
            fs[F_ERR_LAST, i] = errors
        lost = silent or t - fs[F_ERR_SINCE, i] < par[P_ERR_HOLD] or obs[OBS_HEALTH, i] >= NODE_HEALTH_ERROR
        if st[B_ESC_MADE, i] == 0:
            st[B_ESC_MADE, i] = 1
            k = _event(ev, k, EV_MADE, i, 0.0, 0.0, 0.0)
        if lost != (st[B_ESC_ON, i] != 0):
            st[B_ESC_ON, i] = lost
            k = _event(ev, k, EV_ESC_LOST if lost else EV_ESC_BACK, i, 1.0 if silent else 0.0, 0.0, 0.0)
        off = lost
        if not off:
            off, k = _dead_rule(i, t, obs, present, par, fs, st, ev, k)
            if not off:
                off, k = _stuck_rule(i, t, obs, present, par, fs, st, win, ev, k)
        on = not (off or bus_fault)
        if on != (st[M_ON, i] != 0):
            st[M_ON, i] = on
            changed = True
        bad = bad or not on or st[B_THR_ON, i] != 0 or st[B_STUCK_ON, i] != 0
    return (k << 2) | (MASK_CHANGED if changed else 0) | (BAD if bad else 0)


_warm = False


def warm_up() -> None:
    """Load (or compile) thruster_step once, at start-up rather than at the first control step (a cold
    load stalls that step by ~1 s on a busy machine even from numba's cache). Idempotent."""
    global _warm
    if _warm:
        return
    n = 1
    st = np.zeros((N_INT, n), dtype=np.int64)
    st[M_ON] = 1
    thruster_step(
        0.0, np.full((N_OBS, n), np.nan), np.zeros((N_OBS, n), dtype=np.bool_), np.ones(N_PAR),
        np.full((N_FLOAT, n), np.nan), st, np.zeros((4, n, 4)), False,
        np.zeros((EVENTS_PER_THRUSTER * n, N_EV_COLS)),
    )  # fmt: skip
    _warm = True
