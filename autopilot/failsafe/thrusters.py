"""The thrusters' side of the failsafe monitor: what it observes of the ESCs, and its per-thruster state.

- `EscObservation`: one ESC as plain values (the tests' and any object-based caller's form).
- `EscBank`: n ESCs as two arrays (values with NaN where missing, and which are present), the form the
  loop fills each control step (autopilot.io.esc_feedback.EscFeedback.bank) without per-ESC objects.
- `ThrusterChecks`: the ESC-lost, dead and stuck rules' state in preallocated arrays and the one compiled
  call per step over them (autopilot.failsafe.kernels.thruster_step); the monitor turns its events into
  triggers and texts.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.failsafe.kernels import (
    BAD,
    EVENTS_PER_THRUSTER,
    F_ERR_SINCE,
    GROW,
    M_ON,
    MASK_CHANGED,
    N_EV_COLS,
    N_FLOAT,
    N_INT,
    N_OBS,
    N_PAR,
    OBS_CMD,
    OBS_ERRORS,
    OBS_HEALTH,
    OBS_RPM,
    OBS_RPM_T,
    OBS_SEEN,
    R_CMD_COUNT,
    R_CMD_HEAD,
    R_RPM_COUNT,
    R_RPM_HEAD,
    W_CMD,
    W_CMD_T,
    W_RPM,
    W_RPM_T,
    thruster_step,
)
from autopilot.failsafe.kernels import warm_up as _warm_kernels


@dataclass(slots=True)
class EscObservation:
    """One ESC as the autopilot sees it on the CAN bus."""

    last_seen: float | None = None  # loop clock s of its newest esc.Status (None: never)
    error_count: int | None = None  # esc.Status error_count of the newest decoded Status
    node_health: int | None = None  # uavcan.protocol.NodeStatus health (0 OK .. 3 CRITICAL), None unknown
    command: float | None = None  # the normalised command last sent to it (-1..1)
    rpm: float | None = None  # esc.Status rpm of the newest decoded Status
    rpm_t: float | None = None  # its arrival time (any clock): a new value marks a fresh rpm sample


_FIELDS = (
    (OBS_SEEN, "last_seen"),
    (OBS_ERRORS, "error_count"),
    (OBS_HEALTH, "node_health"),
    (OBS_CMD, "command"),
    (OBS_RPM, "rpm"),
    (OBS_RPM_T, "rpm_t"),
)


class EscBank:
    """n ESCs at one control step, in allocation column order: `obs` (6 x n, float64, rows OBS_* of
    autopilot.failsafe.kernels: last seen (loop s), error count, node health, command (-1..1), rpm, rpm
    time) holds NaN where `present` (6 x n, bool) is false. Values are the EscObservation fields'."""

    __slots__ = ("obs", "present")

    def __init__(self, n: int) -> None:
        self.obs = np.full((N_OBS, n), math.nan)
        self.present = np.zeros((N_OBS, n), dtype=bool)

    @property
    def n(self) -> int:
        return int(self.obs.shape[1])

    def set(self, i: int, esc: EscObservation) -> None:
        """Column i from an EscObservation (None fields missing)."""
        for row, name in _FIELDS:
            v = getattr(esc, name)
            self.present[row, i] = v is not None
            self.obs[row, i] = math.nan if v is None else float(v)

    def load(self, escs: Sequence[EscObservation] | EscBank | None) -> EscBank:
        """This bank refilled from `escs` (a list, or a bank of another width): extra ESCs are dropped,
        missing ones are ESCs never heard from. Returns self."""
        self.obs.fill(math.nan)
        self.present.fill(False)
        if isinstance(escs, EscBank):
            m = min(self.n, escs.n)
            self.obs[:, :m], self.present[:, :m] = escs.obs[:, :m], escs.present[:, :m]
        else:
            for i, esc in enumerate(list(escs or [])[: self.n]):
                self.set(i, esc)
        return self


#: FailsafeParams fields of the per-thruster rules, in the kernel's P_* order
PARAM_FIELDS = (
    "esc_timeout_s",
    "esc_error_hold_s",
    "dead_command",
    "dead_rpm",
    "dead_after_s",
    "dead_cmd_tau_s",
    "dead_retry_s",
    "alive_after_s",
    "stuck_window_s",
    "stuck_cmd_span",
    "stuck_rpm_tol",
    "stuck_confirm_s",
)
assert len(PARAM_FIELDS) == N_PAR
_params_of = operator.attrgetter(*PARAM_FIELDS)

#: samples each stuck window holds before it grows: 2 s (stuck_window_s) of 50 Hz control steps is 101,
#: so 256 serves loops up to ~125 Hz without growing; a faster loop doubles it once or twice at start-up
WINDOW_CAPACITY = 256


class ThrusterChecks:
    """The per-thruster rules' state for n thrusters (kernels F_* and N_INT rows, W_* window planes) and
    their step."""

    def __init__(self, n: int, capacity: int = WINDOW_CAPACITY) -> None:
        if capacity < 1 or capacity & (capacity - 1):
            raise ValueError(f"window capacity must be a power of two, got {capacity}")
        _warm_kernels()
        self.n = n
        self.par = np.zeros(N_PAR)
        self._par_of: tuple = (None, -1)  # (the FailsafeParams object, its version) par was read from
        self.fs = np.full((N_FLOAT, n), math.nan)
        self.fs[F_ERR_SINCE] = -math.inf
        self.st = np.zeros((N_INT, n), dtype=np.int64)
        self.st[M_ON] = 1
        self.win = np.zeros((4, n, capacity))
        self.ev = np.zeros((EVENTS_PER_THRUSTER * n, N_EV_COLS))
        self.mask_changed = self.bad = False  # of the last step: st[M_ON] changed; a thruster masked/failed

    @property
    def mask(self) -> np.ndarray:
        """A new bool array of the allocation mask (thruster i may be used)."""
        return self.st[M_ON].astype(bool)

    def step(self, t: float, bank: EscBank, params, bus_fault: bool) -> list[list[float]]:
        """One control step at loop time t (s) over `bank` (n wide) with the FailsafeParams `params`;
        returns the events (kernels EV_* rows: kind, thruster, a, b, c), usually none."""
        if params is not self._par_of[0] or params.version != self._par_of[1]:  # another object, or written
            self.par[:] = _params_of(params)
            self._par_of = (params, params.version)
        code = thruster_step(
            t, bank.obs, bank.present, self.par, self.fs, self.st, self.win, bus_fault, self.ev
        )
        if code == GROW:  # a window is full: grow, then the same step (the kernel changed nothing)
            self._grow()
            code = thruster_step(
                t, bank.obs, bank.present, self.par, self.fs, self.st, self.win, bus_fault, self.ev
            )
        self.mask_changed, self.bad = bool(code & MASK_CHANGED), bool(code & BAD)
        k = code >> 2
        return self.ev[:k].tolist() if k else []

    def _grow(self) -> None:
        """Double the windows' capacity, each window's samples moved to the front, oldest first."""
        cap = self.win.shape[2]
        new = np.zeros((4, self.n, 2 * cap))
        for head_row, count_row, planes in (
            (R_CMD_HEAD, R_CMD_COUNT, (W_CMD_T, W_CMD)),
            (R_RPM_HEAD, R_RPM_COUNT, (W_RPM_T, W_RPM)),
        ):
            for i in range(self.n):
                idx = (self.st[head_row, i] + np.arange(self.st[count_row, i])) % cap  # oldest first
                for plane in planes:
                    new[plane, i, : idx.size] = self.win[plane, i, idx]
            self.st[head_row] = 0
        self.win = new
