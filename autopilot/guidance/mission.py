"""Mission guidance: MISSION items -> smooth reference (eta_r, eta_r_dot, eta_r_ddot) in NED / ZYX Euler.

Legs: each NAV item is a straight leg from the previous target (or the vehicle, for the first leg and after a
mode change) to its position, flown rest-to-rest in two phases:

1. turn: yaw goes from its previous reference to the leg's heading with a quintic rest-to-rest profile
   psi(tau) = psi0 + d (10 tau^3 - 15 tau^4 + 6 tau^5), duration 1.875 |d| / yaw_rate (peak rate = yaw_rate);
2. translate: the path coordinate s runs 0 -> L with a smoothstep speed ramp (v = V (3 tau^2 - 2 tau^3) over
   T_a = 1.5 V / a_max, so the peak acceleration is a_max and the acceleration is continuous, zero at both
   ends of the ramp), a cruise at V, and the mirrored ramp down. Short legs lower V to sqrt(a_max L / 1.5).

Position, velocity and acceleration are therefore continuous (jerk is bounded), which is what a PID with
acceleration feed-forward or the seeds' adaptive laws (which difference eta_r) need. Heading is along the leg
(MAV_CMD_NAV_WAYPOINT param4 = NaN, or legs shorter than 0.5 m horizontally keep the last heading) or the
item's yaw (param4, degrees). Depth = -altitude (DESIGN.md). Cruise speed 0.25 m/s by default (seed 000 case
study), changed by MAV_CMD_DO_CHANGE_SPEED (param2 m/s; <= 0 means no change) from the next leg on.

A target is reached when the reference has arrived and the vehicle is inside the acceptance radius (m; per
item from NAV_WAYPOINT param2 when > 0). Then it holds for the item's time (NAV_WAYPOINT param1,
NAV_LOITER_TIME param1, s; NAV_LOITER_UNLIM forever) and moves on. After the last item the reference holds the
last target and `finished` is True.

Frames: MAV_FRAME_GLOBAL and GLOBAL_INT (alt AMSL), GLOBAL_RELATIVE_ALT(_INT) (alt relative to home),
LOCAL_NED (x, y in m * 1e4 as MissionItem stores them, z = altitude as for the others). lat = lon = 0 on a NAV
item means "here" (the previous target's horizontal position). Item 0 may be home (ArduPilot) -- pass
item0_is_home=True to skip it -- or a real waypoint (PX4, the default).
Pure: time t is passed in, no clock reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.guidance.kernels import (
    EXPONENTS,
    L_DURATION,
    L_DYAW,
    L_E2,
    L_LENGTH,
    L_P0,
    L_T0,
    L_TACC,
    L_TCRUISE,
    L_TMOVE,
    L_TYAW,
    L_U,
    L_V,
    L_YAW0,
    N_LEG,
    leg_reference,
)
from autopilot.guidance.kernels import warm_up as _warm_kernels
from autopilot.guidance.mission_items import MissionItem
from autopilot.types import Reference
from common.checks import all_finite
from common.geo import GeoOrigin

# MAVLink command and frame ids (common.xml)
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_SET_SERVO = 183
MAV_CMD_DO_GRIPPER = 211
ACTION_COMMANDS = (MAV_CMD_DO_GRIPPER, MAV_CMD_DO_SET_SERVO)  # run when the NAV item before them is reached
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
NAV_COMMANDS = (
    MAV_CMD_NAV_WAYPOINT,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
)
MIN_HEADING_LEG_M = 0.5  # horizontal legs shorter than this keep the previous heading


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class _Target:
    seq: int  # mission seq (-1 for synthetic targets: hold, RTL, surface)
    pos: np.ndarray  # NED m
    yaw: float  # rad, NaN = along the leg
    hold_s: float  # s after reaching (inf = loiter unlimited)
    speed: float | None  # cruise speed for the leg to this target (None = current)
    radius: float | None  # acceptance radius, m (None = default)
    kind: str = "wp"  # wp | takeoff | land (autopilot.guidance.air)
    actions: list = field(default_factory=list)  # MissionItems (DO_GRIPPER...) to run once reached


class _Leg:
    """Rest-to-rest leg p0 -> p1 at cruise speed v with peak acceleration a, preceded by a yaw turn."""

    def __init__(
        self, t0: float, p0, p1, yaw0: float, yaw1: float, v: float, a: float, yaw_rate: float
    ) -> None:
        self.t0 = t0
        self.p0 = np.asarray(p0, dtype=float).copy()
        self.p1 = np.asarray(p1, dtype=float).copy()
        d = self.p1 - self.p0
        self.length = float(np.linalg.norm(d))
        self.u = d / self.length if self.length > 1e-9 else np.zeros(3)
        self._p0f, self._uf = self.p0.tolist(), self.u.tolist()  # as floats for evaluate()
        self.yaw0 = yaw0
        self.dyaw = _wrap(yaw1 - yaw0)
        self.t_yaw = 1.875 * abs(self.dyaw) / yaw_rate if yaw_rate > 0 else 0.0
        v = max(v, 1e-6)
        if 1.5 * v * v / a > self.length:  # short leg: no cruise phase
            v = math.sqrt(a * self.length / 1.5)
        self.v = v
        self.t_acc = 1.5 * v / a if v > 0 else 0.0
        ramp = 0.5 * v * self.t_acc
        self.t_cruise = (self.length - 2.0 * ramp) / v if v > 1e-9 else 0.0
        self.t_cruise = max(self.t_cruise, 0.0)
        self.t_move = 2.0 * self.t_acc + self.t_cruise
        self.duration = self.t_yaw + self.t_move
        par = np.zeros(N_LEG)  # the constants above for the compiled evaluate (guidance_kernels)
        par[L_T0], par[L_YAW0], par[L_DYAW], par[L_TYAW] = self.t0, self.yaw0, self.dyaw, self.t_yaw
        par[L_V], par[L_TACC], par[L_TCRUISE], par[L_TMOVE] = self.v, self.t_acc, self.t_cruise, self.t_move
        par[L_LENGTH], par[L_DURATION] = self.length, self.duration
        par[L_P0 : L_P0 + 3], par[L_U : L_U + 3] = self._p0f, self._uf
        par[L_E2 : L_E2 + 4] = EXPONENTS
        self._par = par

    def evaluate(self, t: float) -> tuple[Reference, bool]:
        """(reference at time t (s), True once the leg's duration has passed): the yaw turn, then the path
        coordinate s on p0 + s u (module docstring), compiled (guidance_kernels.leg_reference); the three
        vectors are rows of one fresh array."""
        out = np.empty((3, 6))
        done = leg_reference(self._par, float(t), out)
        return Reference(out[0], out[1], out[2]), done


class MissionGuidance:
    """Turns MissionItems into smooth references; see the module docstring for the profile and the rules."""

    def __init__(
        self,
        origin: GeoOrigin,
        cruise_speed: float = 0.25,
        acceptance_radius: float = 0.3,
        max_accel: float = 0.05,
        yaw_rate: float = 0.2,
        item0_is_home: bool = False,
        acceptance_axes=(True, True, True),
    ) -> None:
        """cruise_speed m/s, acceptance_radius m, max_accel m/s^2 (peak along a leg), yaw_rate rad/s (peak),
        acceptance_axes: which NED axes count in the acceptance distance (e.g. depth only for a depth/pitch
        vehicle)."""
        self.origin = origin
        self._check_speed(cruise_speed)
        for name, val in (("acceptance_radius", acceptance_radius), ("max_accel", max_accel)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be > 0, got {val}")
        if not (math.isfinite(yaw_rate) and yaw_rate > 0):
            raise ValueError(f"yaw_rate must be > 0 rad/s, got {yaw_rate}")
        self.cruise_speed = float(cruise_speed)
        self.acceptance_radius = float(acceptance_radius)
        self.max_accel = float(max_accel)
        self.yaw_rate = float(yaw_rate)
        self.item0_is_home = bool(item0_is_home)
        self.axes = np.asarray(acceptance_axes, dtype=bool)
        self._targets: list[_Target] = []
        self._idx = 0
        self._leg: _Leg | None = None
        self._phase = "idle"  # idle | leg | approach | hold | done
        self._hold_until = 0.0
        self._reached: list[int] = []
        self._last_ref: Reference | None = None
        self._resume: tuple[list[_Target], int] | None = None
        self._actions: list[MissionItem] = []  # due action items, drained by pop_actions()
        self._start_actions: list[MissionItem] = []  # action items before the first NAV item
        self.launch = np.zeros(3)
        self.launch_yaw = 0.0
        self.mode = "idle"  # idle | mission | hold | rtl | surface
        _warm_kernels()  # the compiled leg reference is loaded now, not at the first mission step

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _check_speed(v: float) -> None:
        if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v <= 5.0):
            raise ValueError(f"speed must be in (0, 5] m/s, got {v}")

    def set_speed(self, v: float) -> None:
        """New cruise speed (m/s), used from the next leg on (the current leg keeps its smooth profile)."""
        self._check_speed(v)
        self.cruise_speed = float(v)

    def _item_pos(self, it: MissionItem, prev: np.ndarray) -> np.ndarray:
        if it.frame in (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT):  # altitude AMSL
            alt_amsl = float(it.z)
        elif it.frame in (MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_amsl = float(it.z) + self.origin.alt_m
        elif it.frame == MAV_FRAME_LOCAL_NED:
            return np.array([it.x * 1e-4, it.y * 1e-4, -float(it.z)])
        else:
            raise ValueError(
                f"mission item {it.seq}: frame {it.frame} not supported (use GLOBAL*, LOCAL_NED)"
            )
        if it.x == 0 and it.y == 0:
            n, e = prev[0], prev[1]
        else:
            n, e, _ = self.origin.to_ned(it.lat_deg, it.lon_deg, 0.0)
        return np.array([n, e, -(alt_amsl - self.origin.alt_m)])

    def load(self, items: list[MissionItem], start_eta) -> None:
        """Replace the mission. start_eta (6) is the vehicle's pose now: the launch point for RTL.
        Raises ValueError (state unchanged) for unsupported frames or non-finite fields."""
        eta0 = np.asarray(start_eta, dtype=float).reshape(-1)
        if eta0.shape != (6,) or not np.all(np.isfinite(eta0)):
            raise ValueError("start_eta must be 6 finite numbers")
        seq_items = list(items)
        if self.item0_is_home and seq_items and seq_items[0].seq == 0:
            seq_items = seq_items[1:]
        targets: list[_Target] = []
        prev = eta0[:3].copy()
        speed: float | None = None
        start_actions: list[MissionItem] = []
        for it in seq_items:
            if it.command in ACTION_COMMANDS:
                (targets[-1].actions if targets else start_actions).append(it)
                continue
            special = self._special_targets(it, prev, eta0, speed)
            if special is not None:
                targets.extend(special)
                if special:
                    prev = special[-1].pos
                speed = None
                continue
            if it.command == MAV_CMD_DO_CHANGE_SPEED:
                if math.isfinite(it.param2) and it.param2 > 0:
                    self._check_speed(it.param2)
                    speed = float(it.param2)
                continue
            if it.command not in NAV_COMMANDS:
                continue  # non-NAV command we do not implement: skipped
            if it.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
                targets.append(_Target(-1, np.array([eta0[0], eta0[1], prev[2]]), math.nan, 0.0, speed, None))
                targets.append(_Target(it.seq, np.array([eta0[0], eta0[1], 0.0]), math.nan, 0.0, speed, None))
                prev = targets[-1].pos
                speed = None
                continue
            pos = self._item_pos(it, prev)
            if not np.all(np.isfinite(pos)):
                raise ValueError(f"mission item {it.seq}: position is not finite")
            yaw = math.nan
            hold = 0.0
            radius = None
            if it.command == MAV_CMD_NAV_WAYPOINT:
                hold = max(float(it.param1), 0.0) if math.isfinite(it.param1) else 0.0
                if math.isfinite(it.param2) and it.param2 > 0:
                    radius = float(it.param2)
                if math.isfinite(it.param4):
                    yaw = math.radians(it.param4)
            elif it.command == MAV_CMD_NAV_LOITER_TIME:
                hold = max(float(it.param1), 0.0) if math.isfinite(it.param1) else 0.0
                if math.isfinite(it.param4):
                    yaw = math.radians(it.param4)
            elif it.command == MAV_CMD_NAV_LOITER_UNLIM:
                hold = math.inf
                if math.isfinite(it.param4):
                    yaw = math.radians(it.param4)
            targets.append(_Target(it.seq, pos, yaw, hold, speed, radius))
            speed = None
            prev = pos
        self._targets = targets
        self.launch = eta0[:3].copy()
        self.launch_yaw = float(eta0[5])
        self._idx = 0
        self._leg = None
        self._reached = []
        self._start_actions = start_actions  # due when the mission is flown (not on upload in HOLD)
        self._phase = "leg" if targets else "done"
        self._resume = None
        self.mode = "mission"

    # ------------------------------------------------------------------ state
    @property
    def current_seq(self) -> int:
        """Seq of the mission item being flown, or to resume while in hold/RTL/surface (-1: none)."""
        targets, idx = (self._targets, self._idx) if self.mode == "mission" else (self._resume or ([], 0))
        while idx < len(targets) and targets[idx].seq < 0:  # synthetic target (first RTL leg): next real one
            idx += 1
        return targets[idx].seq if idx < len(targets) else -1

    @property
    def finished(self) -> bool:
        return self._phase == "done"

    @property
    def reached(self) -> list[int]:
        """Seqs reached since the last pop_reached() (not cleared by reading)."""
        return list(self._reached)

    def pop_reached(self) -> list[int]:
        out, self._reached = self._reached, []
        return out

    def pop_actions(self) -> list[MissionItem]:
        """Action items (DO_GRIPPER, DO_SET_SERVO) that became due since the last call, in mission order:
        those after a NAV item are due when it is reached, those before any NAV item at once."""
        out, self._actions = self._actions, []
        return out

    @property
    def current_kind(self) -> str | None:
        """Kind of the target being flown to ('wp', 'takeoff', 'land'), None when idle or done."""
        if self._phase in ("idle", "done") or self._idx >= len(self._targets):
            return None
        return self._targets[self._idx].kind

    def _special_targets(self, it: MissionItem, prev: np.ndarray, eta0: np.ndarray, speed) -> list | None:
        """Hook for vehicle kinds: the targets of item `it` (None: not special, handled here)."""
        return None

    def set_current(self, seq: int) -> None:
        """Fly to mission item `seq` next (MISSION_SET_CURRENT), starting from wherever the vehicle is; also
        ends a hold/RTL/surface. ValueError (state unchanged) when the mission has no NAV item `seq`."""
        targets = self._targets if self.mode == "mission" else (self._resume or ([], 0))[0]
        for i, tg in enumerate(targets):
            if tg.seq == seq and tg.seq >= 0:
                self._targets = targets
                self._resume = None
                self._idx = i
                self._leg = None
                self._phase = "leg"
                self.mode = "mission"
                return
        known = sorted({t.seq for t in targets if t.seq >= 0})
        raise ValueError(f"no NAV item with seq {seq} in the mission (NAV seqs: {known})")

    def _replace_plan(self, targets: list[_Target], mode: str) -> None:
        if self.mode == "mission":
            self._resume = (self._targets, self._idx)
        self._targets = targets
        self._idx = 0
        self._leg = None
        self._phase = "leg"
        self.mode = mode

    def hold(self, eta) -> None:
        """Hold position and heading eta (6) until set_current/resume/load."""
        e = np.asarray(eta, dtype=float).reshape(-1)
        if e.shape != (6,) or not np.all(np.isfinite(e)):
            raise ValueError("hold eta must be 6 finite numbers")
        self._replace_plan([_Target(-1, e[:3].copy(), float(e[5]), math.inf, None, None)], "hold")

    def resume(self) -> None:
        """Back to the mission after hold/RTL/surface, at the item that was current."""
        saved = self._resume
        if saved is None:
            raise ValueError("no mission to resume")
        self._targets, self._idx = saved
        self._resume = None
        self._leg = None
        self._phase = "leg" if self._idx < len(self._targets) else "done"
        self.mode = "mission"

    def return_to_launch(self) -> None:
        """Go to the launch point at the current depth, then straight up to the surface."""
        self._replace_plan(
            [
                _Target(-1, np.array([self.launch[0], self.launch[1], math.nan]), math.nan, 0.0, None, None),
                _Target(-1, np.array([self.launch[0], self.launch[1], 0.0]), math.nan, 0.0, None, None),
            ],
            "rtl",
        )

    def surface(self) -> None:
        """Straight up to the surface (z = 0) from where the vehicle is, then hold there."""
        self._replace_plan(
            [_Target(-1, np.array([math.nan, math.nan, 0.0]), math.nan, 0.0, None, None)], "surface"
        )

    # ------------------------------------------------------------------ reference
    def _start_leg(self, t: float, eta: np.ndarray) -> None:
        tg = self._targets[self._idx]
        if self._last_ref is not None and self._leg is not None:
            p0 = self._last_ref.eta_r[:3].copy()
            yaw0 = float(self._last_ref.eta_r[5])
        else:
            p0 = eta[:3].copy()
            yaw0 = float(eta[5])
        p1 = np.where(np.isfinite(tg.pos), tg.pos, p0)  # NaN components: keep (RTL depth, surface xy)
        tg.pos = p1
        if tg.speed is not None:
            self.cruise_speed = tg.speed
        if math.isfinite(tg.yaw):
            yaw1 = tg.yaw
        else:
            dx, dy = p1[0] - p0[0], p1[1] - p0[1]
            yaw1 = math.atan2(dy, dx) if math.hypot(dx, dy) >= MIN_HEADING_LEG_M else yaw0
        self._leg = _Leg(t, p0, p1, yaw0, yaw1, self.cruise_speed, self.max_accel, self.yaw_rate)
        self._phase = "leg"

    def _accepted(self, eta: np.ndarray, tg: _Target) -> bool:
        d = (eta[:3] - tg.pos) * self.axes
        return float(np.linalg.norm(d)) <= (tg.radius or self.acceptance_radius)

    def _hold_ref(self) -> Reference:
        if self._last_ref is None:
            return Reference(np.zeros(6))
        return Reference(self._last_ref.eta_r.copy(), np.zeros(6), np.zeros(6))

    def reference(self, t: float, eta) -> Reference:
        """Reference at time t (s) for the vehicle at eta (a flat float64 array of 6, measured). Advances the
        mission."""
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        e = eta  # a flat float64 array (read only)
        if e.shape != (6,) or not all_finite(e):
            raise ValueError("eta must be 6 finite numbers")
        if self._phase == "idle" or not self._targets:
            if self._last_ref is None:
                self._last_ref = Reference(e.copy() * np.array([1, 1, 1, 0, 0, 1]))
            return self._hold_ref()
        if self.mode == "mission" and self._start_actions:
            self._actions += self._start_actions
            self._start_actions = []
        for _ in range(len(self._targets) + 2):  # a few zero-length transitions may chain in one call
            if self._phase == "done":
                return self._hold_ref()
            if self._leg is None:
                self._start_leg(t, e)
            tg = self._targets[self._idx]
            if self._phase == "leg":
                ref, done = self._leg.evaluate(t)
                self._last_ref = ref
                if not done:
                    return ref
                self._phase = "approach"
            if self._phase == "approach":
                if not self._accepted(e, tg):
                    return self._hold_ref()
                if tg.seq >= 0:
                    self._reached.append(tg.seq)
                self._actions.extend(tg.actions)
                self._hold_until = t + tg.hold_s
                self._phase = "hold"
            if self._phase == "hold":
                if t < self._hold_until:
                    return self._hold_ref()
                self._idx += 1
                if self._idx >= len(self._targets):
                    self._phase = "done"
                    return self._hold_ref()
                self._phase = "leg"
                # the next leg starts from the last reference (continuous); keep self._leg as the marker
                self._start_leg(t, e)
        return self._hold_ref()
