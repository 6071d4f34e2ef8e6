"""OFFBOARD (PX4) / GUIDED (ArduSub) set-points from the GCS, turned into the controller's Reference.

Messages (MAVLink common), decoded by `OffboardSetpoints.on_message`:
- SET_POSITION_TARGET_LOCAL_NED, coordinate_frame MAV_FRAME_LOCAL_NED (1) only: x, y, z (m, NED from the
  home origin, the frame of LOCAL_POSITION_NED), vx, vy, vz (m/s), afx, afy, afz (m/s^2, earth frame), yaw
  (rad) and yaw_rate (rad/s), each group honoured or ignored by type_mask (POSITION_TARGET_TYPEMASK bits:
  0-2 position, 3-5 velocity, 6-8 acceleration, 10 yaw, 11 yaw rate). Force set-points (bit 9) are refused.
- SET_ATTITUDE_TARGET: the roll and pitch references (ZYX Euler from the scalar-first quaternion q) and
  their rates (the body rates of the message turned into Euler rates with T_Theta of the reference
  attitude, Fossen eq. 2.28). Its yaw, yaw rate and thrust fields are not used: yaw belongs to the position
  target, so one stream of each message gives a full 6-DOF reference (seed 002's pitch ramp needs this).
  type_mask: bit 0 / 1 roll / pitch rate ignored (rate 0), bit 7 attitude ignored (roll and pitch kept).

A set-point is a local trajectory: applied at its stamp t_k, each DOF follows
    eta_r(t) = p_k + v_k (t - t_k) + a_k (t - t_k)^2 / 2,  eta_r_dot = v_k + a_k (t - t_k),  eta_r_ddot = a_k
until the next one (a position-only set-point has v = a = 0: a fixed point). A DOF whose position is ignored
continues from where its reference is at t_k (velocity-only control integrates the velocity); a DOF with
everything ignored stays where it is. Entering the mode starts from the pose held at entry.

Timing (loop time, s: sim time in lockstep, the autopilot's time_boot_ms clock in real time):
- stamped = False (OFB_STAMPED 0, default; what MAVSDK and QGroundControl expect): a set-point applies at
  the first control step after its arrival (its time_boot_ms is the sender's clock and is not used).
- stamped = True (OFB_STAMPED 1; deterministic lockstep replays, hil.run.hil_path): time_boot_ms is the
  autopilot's own time_boot_ms (as its telemetry reports it) at which the set-point applies. A sender
  streams ahead; each control step applies every set-point due at or before it. One that arrives after its
  step was computed is still applied (at the next step, extrapolated from its stamp) and counted as late.
- Failsafe: once set-points have flowed, a control step more than `timeout_s` after the stamp of the last
  applied one marks the stream lost (`lost`); the core then switches to HOLD (PX4's offboard-loss action).

Malformed set-points (NaN or inf in a used field, another frame, a force set-point, an unknown message) are
dropped and counted in `stats`; nothing here raises on wire input. Pure: no I/O, no clock of its own.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from autopilot.guidance.kernels import S_A, S_P, S_T0, S_V, setpoint_apply, setpoint_reference
from autopilot.guidance.kernels import warm_up as _warm_kernels
from autopilot.types import Reference
from common.frames import quat_euler3, t_theta

MAV_FRAME_LOCAL_NED = 1
# POSITION_TARGET_TYPEMASK
POS_IGNORE = 0b000000111
VEL_IGNORE = 0b000111000
ACC_IGNORE = 0b111000000
FORCE_SET = 1 << 9
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11
# ATTITUDE_TARGET_TYPEMASK
ROLL_RATE_IGNORE = 1 << 0
PITCH_RATE_IGNORE = 1 << 1
ATTITUDE_IGNORE = 1 << 7

MAX_PENDING = 8192  # queued set-points (stamped mode streams ahead); beyond it the oldest are dropped
STAMP_TOL_S = 1e-6


@dataclass
class OffboardStats:
    received: int = 0  # accepted set-points
    applied: int = 0
    bad_value: int = 0  # NaN / inf in a used field
    bad_frame: int = 0  # coordinate_frame other than MAV_FRAME_LOCAL_NED, or a force set-point
    late: int = 0  # stamped mode: arrived after the control step it was due for
    dropped: int = 0  # queue full
    lost: int = 0  # failsafe trips


@dataclass(frozen=True)
class Setpoint:
    """One decoded set-point. Per DOF (x, y, z, phi, theta, psi): position / rate / acceleration, NaN where
    the message does not set it (see the module docstring for what NaN means)."""

    stamp_s: float
    pos: np.ndarray  # (6,) m / rad, NaN = continue from the current reference
    rate: np.ndarray  # (6,) m/s / rad/s, NaN = 0
    acc: np.ndarray  # (6,) m/s^2 / rad/s^2, NaN = 0
    dofs: tuple[int, ...]  # the DOFs this set-point governs


# a decoded set-point's pos, rate, acc (rows) before its fields are set: copied, never written
_NAN_ROWS = np.full((3, 6), np.nan)


def _finite(*vals) -> bool:
    """Every value a Python int or float (bool included, as isinstance counts it) and finite."""
    for v in vals:
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            return False
    return True


# the DOFs of the two decoded set-points as the index arrays setpoint_apply takes (made once)
_DOF_INDEX = {dofs: np.array(dofs, dtype=np.int64) for dofs in ((0, 1, 2, 5), (3, 4))}


def decode_position_target(msg, stamp_s: float) -> Setpoint | str:
    """SET_POSITION_TARGET_LOCAL_NED -> Setpoint for x, y, z, psi; or the reason it is refused
    ('frame' or 'value')."""
    mask = int(msg.type_mask)
    if int(msg.coordinate_frame) != MAV_FRAME_LOCAL_NED or mask & FORCE_SET:
        return "frame"
    pos, rate, acc = _NAN_ROWS.copy()  # one array, three rows
    groups = (
        (POS_IGNORE, pos, (msg.x, msg.y, msg.z)),
        (VEL_IGNORE, rate, (msg.vx, msg.vy, msg.vz)),
        (ACC_IGNORE, acc, (msg.afx, msg.afy, msg.afz)),
    )
    for bits, out, vals in groups:
        if mask & bits != bits:  # a group is used unless all three of its bits are set
            if not _finite(*vals):
                return "value"
            out[0], out[1], out[2] = vals
    if not mask & YAW_IGNORE:
        if not _finite(msg.yaw):
            return "value"
        pos[5] = msg.yaw
    if not mask & YAW_RATE_IGNORE:
        if not _finite(msg.yaw_rate):
            return "value"
        rate[5] = msg.yaw_rate
    return Setpoint(stamp_s, pos, rate, acc, (0, 1, 2, 5))


def decode_attitude_target(msg, stamp_s: float) -> Setpoint | str:
    """SET_ATTITUDE_TARGET -> Setpoint for phi, theta (Euler rates from the body rates); or 'value'."""
    mask = int(msg.type_mask)
    pos, rate, acc = _NAN_ROWS.copy()  # one array, three rows
    q = [float(v) for v in msg.q]
    rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    if not mask & ATTITUDE_IGNORE:
        n = math.sqrt(sum(v * v for v in q)) if _finite(*q) else math.nan
        if not (math.isfinite(n) and n > 0.5):
            return "value"
        # the ZYX angles of q / n (each component divided as numpy divides the array; the compiled scalar
        # kernel quat_to_euler calls)
        phi, theta, _psi = quat_euler3(q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        pos[3], pos[4] = phi, theta
    need = [i for i, bit in enumerate((ROLL_RATE_IGNORE, PITCH_RATE_IGNORE)) if not mask & bit]
    if need:
        w = [float(r) if _finite(r) else math.nan for r in rates]
        if any(not math.isfinite(w[i]) for i in need):
            return "value"
        w = [0.0 if not math.isfinite(v) else v for v in w]
        att_phi = pos[3] if math.isfinite(pos[3]) else 0.0
        att_theta = pos[4] if math.isfinite(pos[4]) else 0.0
        euler_rates = t_theta(att_phi, att_theta) @ np.array(w)
        for i in need:
            rate[3 + i] = euler_rates[i]
    return Setpoint(stamp_s, pos, rate, acc, (3, 4))


class OffboardSetpoints:
    """Queue of set-points and the reference they define (module docstring). Loop times in s."""

    def __init__(self, timeout_s: float = 1.0, stamped: bool = False) -> None:
        self.timeout_s = float(timeout_s)
        self.stamped = bool(stamped)
        self.stats = OffboardStats()
        self._queue: list[tuple[float, int, Setpoint]] = []  # sorted by (stamp, arrival)
        self._seq = 0
        # per DOF (columns): the trajectory's position, rate, acceleration and the time they apply from
        # (rows S_P, S_V, S_A, S_T0 of the compiled setpoint_apply / setpoint_reference; _p, _v, _a, _t are
        # its rows)
        self._st = np.zeros((4, 6))
        self._p, self._v, self._a, self._t = self._st[S_P], self._st[S_V], self._st[S_A], self._st[S_T0]
        self.engaged = False
        self.last_applied_s: float | None = None  # stamp of the newest applied set-point
        self.last_step_s = -math.inf  # time of the last reference() call
        self.lost = False
        _warm_kernels()

    # -- input -------------------------------------------------------------------------------------
    def on_message(self, msg, now_s: float) -> bool:
        """Take a SET_POSITION_TARGET_LOCAL_NED or SET_ATTITUDE_TARGET received at loop time now_s.
        Returns True when accepted; a refused one is counted in stats."""
        kind = msg.get_type()
        if self.stamped:
            stamp = float(msg.time_boot_ms) * 1e-3
        else:
            stamp = float(now_s)
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            sp = decode_position_target(msg, stamp)
        elif kind == "SET_ATTITUDE_TARGET":
            sp = decode_attitude_target(msg, stamp)
        else:
            return False
        if isinstance(sp, str):
            if sp == "frame":
                self.stats.bad_frame += 1
            else:
                self.stats.bad_value += 1
            return False
        self.push(sp)
        return True

    def push(self, sp: Setpoint) -> None:
        """Queue a decoded set-point (stamp in loop time s)."""
        self.stats.received += 1
        if self.stamped and sp.stamp_s < self.last_step_s - STAMP_TOL_S:
            self.stats.late += 1
        q = self._queue
        entry = (sp.stamp_s, self._seq, sp)
        if not q or q[-1][0] <= sp.stamp_s:  # the usual in-order stream: its place is the end (seq grows)
            q.append(entry)
        else:
            bisect.insort(q, entry, key=lambda e: (e[0], e[1]))
        self._seq += 1
        if len(self._queue) > MAX_PENDING:
            del self._queue[0]
            self.stats.dropped += 1

    # -- mode ----------------------------------------------------------------------------------------
    def engage(self, t: float, eta) -> None:
        """Entering OFFBOARD / GUIDED at loop time t: start from the held pose eta (NED m / ZYX rad)."""
        self._p[:] = np.asarray(eta, dtype=float)
        self._v[:] = 0.0
        self._a[:] = 0.0
        self._t[:] = float(t)
        self.engaged = True
        self.lost = False
        self.last_applied_s = None
        if not self.stamped:  # only the stream since the last arrival matters: drop what went stale
            self._queue = [e for e in self._queue if e[0] >= t - self.timeout_s]

    def disengage(self) -> None:
        self.engaged = False

    # -- output -------------------------------------------------------------------------------------
    def _apply(self, sp: Setpoint) -> None:
        """The set-point's DOFs take its trajectory from its stamp on (compiled: setpoint_apply)."""
        dofs = _DOF_INDEX.get(sp.dofs)
        if dofs is None:  # a Setpoint pushed by hand with other DOFs
            dofs = np.array(sp.dofs, dtype=np.int64)
        f64 = np.float64
        pos, rate, acc = np.asarray(sp.pos, f64), np.asarray(sp.rate, f64), np.asarray(sp.acc, f64)
        setpoint_apply(self._st, dofs, pos, rate, acc, float(sp.stamp_s))
        self.last_applied_s = sp.stamp_s
        self.stats.applied += 1

    def reference(self, t: float, eta=None) -> Reference:
        """The reference at control step t (s): applies every set-point due by t, then extrapolates. Sets
        `lost` (and counts it once) when the stream has stopped for more than timeout_s."""
        self.last_step_s = float(t)
        k = bisect.bisect_right(self._queue, t + STAMP_TOL_S, key=lambda e: e[0])
        due, self._queue = self._queue[:k], self._queue[k:]
        for _stamp, _seq, sp in due:
            self._apply(sp)
        if (
            not self.lost
            and self.last_applied_s is not None
            and t - self.last_applied_s > self.timeout_s + STAMP_TOL_S
        ):
            self.lost = True
            self.stats.lost += 1
        out = np.empty((3, 6))
        setpoint_reference(self._st, float(t), out)  # eta_r, eta_r_dot and a copy of the accelerations
        return Reference.of_rows(out)

    @property
    def pending(self) -> int:
        return len(self._queue)

    def counters(self) -> dict[str, int]:
        s = self.stats
        return {
            "received": s.received, "applied": s.applied, "late": s.late, "bad_value": s.bad_value,
            "bad_frame": s.bad_frame, "dropped": s.dropped, "lost": s.lost, "pending": self.pending,
        }  # fmt: skip
