"""Mission guidance: MISSION items -> smooth reference (eta_r, eta_r_dot, eta_r_ddot) in NED / ZYX Euler.

Legs: each NAV item is a straight leg from the previous target (or the vehicle, for the first leg and after a
mode change) to its position. Waypoints are passed without stopping (MAV_CMD_NAV_WAYPOINT param1 = 0, as PX4
and ArduSub read it): the legs are blended through the corner inside the acceptance radius at a speed the
vehicle's limits allow (autopilot.guidance.planner; limits from autopilot.guidance.limits). The vehicle comes
to rest at a stop: the last target, an item with a hold time (NAV_WAYPOINT param1 > 0, NAV_LOITER_TIME,
NAV_LOITER_UNLIM), an item followed by an action (DO_GRIPPER, DO_SET_SERVO: released at rest over the point),
the synthetic targets of RTL / SURFACE / HOLD and the multicopter's take-off and landing. Position, velocity
and acceleration are continuous (what a PID with acceleration feed-forward and the seeds' adaptive laws, which
difference eta_r, need); the compiled kernel (autopilot.guidance.kernels) evaluates the plan.

Heading (WP_YAW_MODE, `heading_mode`), turned while moving, rate and acceleration limited (quintic turns,
queued one after the other):
  0 item: the item's yaw (NAV_WAYPOINT param4, deg) from the start of the leg to it; NaN: along the track
    (PX4 MIS_YAWMODE 0, "heading as set by waypoint");
  1 next: towards the next waypoint, turning when the target changes (PX4 MIS_YAWMODE 1, ArduSub
    WP_YAW_BEHAVIOR 1);
  2 along: along the track, each turn centred on the corner (ArduSub WP_YAW_BEHAVIOR 3, "along GPS course");
  3 held: the heading the mission started with (ArduSub WP_YAW_BEHAVIOR 0, "never change yaw");
  4 thrust: off the track by the offset that needs the least thrust at cruise (limits.thrust_offsets, from
    the vehicle's thrusters and drag: bluerov2-heavy 38 deg, a vectored pair pushing along its own axis), the
    one nearest the last heading, so a square is flown at one heading; each turn centred on the corner.
Legs shorter than 0.5 m horizontally keep the last heading. A HOLD's own heading is always kept.

Speed: 0.25 m/s by default (seed 000 case study); a MAV_CMD_DO_CHANGE_SPEED item (param2 m/s; <= 0 means no
change) sets it from the leg after it; `set_speed` (the GCS's DO_CHANGE_SPEED, WPNAV_SPEED) re-plans the
leg being flown: at once during a cruise, else at the end of the ramp or blend under way (where the
acceleration is zero), so the reference stays smooth.

A stop is reached when the reference has arrived and the vehicle is inside the acceptance radius (m; per item
from NAV_WAYPOINT param2 when > 0); it then holds for the item's time and moves on. A waypoint passed without
stopping counts as reached when the vehicle comes inside its radius, or at the latest when the next stop is
reached. After the last item the reference holds the last target and `finished` is True. Depth = -altitude
(DESIGN.md).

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

from autopilot.guidance.kernels import P_A, P_B, Y_D, Y_PSI0, plan_reference
from autopilot.guidance.kernels import warm_up as _warm_kernels
from autopilot.guidance.limits import DEFAULT, MotionLimits
from autopilot.guidance.mission_items import MissionItem
from autopilot.guidance.planner import Plan, _Rows, as_plan, plan_chain, plan_turns
from autopilot.types import ParamSpec, Reference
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
MIN_LEG_M = 1e-6  # a leg shorter than this is no leg (the target is where the reference is): no corner
HEADING_ITEM, HEADING_NEXT, HEADING_ALONG, HEADING_HOLD, HEADING_THRUST = 0, 1, 2, 3, 4  # WP_YAW_MODE
HEADING_MODES = {
    HEADING_ITEM: "item",
    HEADING_NEXT: "next",
    HEADING_ALONG: "along",
    HEADING_HOLD: "held",
    HEADING_THRUST: "thrust",
}
HEADING_PARAM = ParamSpec(  # the GCS parameter that picks the heading mode (autopilot.assemble registers it)
    "WP_YAW_MODE",
    float(HEADING_ITEM),
    0,
    max(HEADING_MODES),
    "",
    "mission heading: " + ", ".join(f"{k}={v}" for k, v in HEADING_MODES.items()),
)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _nearest(psi: float, course: float, offsets: tuple[float, ...]) -> float:
    """course + the offset (rad) nearest to heading psi: the least turn to a thrust-efficient heading (the
    first offset on a tie), as psi + the turn so the queued turns keep their direction."""
    turns = [_wrap(course + o - psi) for o in offsets]
    return psi + min(turns, key=abs)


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


class MissionGuidance:
    """Turns MissionItems into smooth references; see the module docstring for the profile and the rules."""

    def __init__(
        self,
        origin: GeoOrigin,
        cruise_speed: float = 0.25,
        acceptance_radius: float = 0.3,
        max_accel: float | None = None,
        yaw_rate: float | None = None,
        item0_is_home: bool = False,
        acceptance_axes=(True, True, True),
        limits: MotionLimits | None = None,
        heading_mode: int = HEADING_ITEM,
    ) -> None:
        """cruise_speed m/s, acceptance_radius m, limits (MotionLimits; default limits.DEFAULT) with
        max_accel m/s^2 and yaw_rate rad/s overriding its accel and yaw_rate when given, acceptance_axes:
        which NED axes count in the acceptance distance (e.g. depth only for a depth/pitch vehicle),
        heading_mode: WP_YAW_MODE (module docstring)."""
        self.origin = origin
        self._check_speed(cruise_speed)
        if not (math.isfinite(acceptance_radius) and acceptance_radius > 0):
            raise ValueError(f"acceptance_radius must be > 0, got {acceptance_radius}")
        lim = limits or DEFAULT
        if max_accel is not None or yaw_rate is not None:
            lim = MotionLimits(
                lim.accel if max_accel is None else float(max_accel),
                lim.min_ramp_s,
                lim.yaw_rate if yaw_rate is None else float(yaw_rate),
                lim.yaw_accel,
            )
        self.limits = lim  # used from the next plan on
        self.cruise_speed = float(cruise_speed)
        self.acceptance_radius = float(acceptance_radius)
        self.heading_mode = self._check_heading_mode(heading_mode)
        self.item0_is_home = bool(item0_is_home)
        self.axes = np.asarray(acceptance_axes, dtype=bool)
        self._targets: list[_Target] = []
        self._idx = 0  # the first target not yet reached
        self._plan: Plan | None = None  # the reference from the current start to the next stop
        self._chain0 = 0  # target index of the plan's first leg
        self._stop = 0  # target index of the plan's stop
        self._ref_leg = 0  # leg of the plan the reference is on (0 = the first)
        self._replan_t: float | None = None  # a new cruise speed: re-plan at this time
        self._from_ref = False  # the next plan starts from the last reference (else from the vehicle)
        self._phase = "idle"  # idle | plan | approach | hold | done
        self._hold_until = 0.0
        self._reached: list[int] = []
        self._last_ref: Reference | None = None
        self._held: tuple[Reference | None, Reference] | None = None  # (_last_ref, its hold) of _hold_ref
        self._resume: tuple[list[_Target], int] | None = None
        self._actions: list[MissionItem] = []  # due action items, drained by pop_actions()
        self._start_actions: list[MissionItem] = []  # action items before the first NAV item
        self.launch = np.zeros(3)
        self.launch_yaw = 0.0
        self.mode = "idle"  # idle | mission | hold | rtl | surface
        _warm_kernels()  # the compiled plan reference is loaded now, not at the first mission step

    # ------------------------------------------------------------------ configuration
    @property
    def max_accel(self) -> float:
        return self.limits.accel

    @property
    def yaw_rate(self) -> float:
        return self.limits.yaw_rate

    @staticmethod
    def _check_speed(v: float) -> None:
        if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v <= 5.0):
            raise ValueError(f"speed must be in (0, 5] m/s, got {v}")

    @staticmethod
    def _check_heading_mode(mode) -> int:
        if mode not in HEADING_MODES:
            raise ValueError(f"heading mode must be one of {HEADING_MODES}, got {mode!r}")
        return int(mode)

    def set_heading_mode(self, mode: float) -> None:
        """WP_YAW_MODE (0 item, 1 next, 2 along, 3 held, 4 thrust); used from the next plan (the next stop)
        on."""
        self.heading_mode = self._check_heading_mode(round(mode))

    def set_speed(self, v: float) -> None:
        """New cruise speed (m/s), taking effect on the leg being flown: the plan is remade from the next
        moment the reference cruises or ends a blend (acceleration zero there, so the reference stays
        smooth)."""
        self._check_speed(v)
        if float(v) == self.cruise_speed:
            return
        self.cruise_speed = float(v)
        if self._phase == "plan" and self._plan is not None:
            self._replan_t = -math.inf  # found at the next reference() call (it knows the time)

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
        self._restart()
        self._reached = []
        self._start_actions = start_actions  # due when the mission is flown (not on upload in HOLD)
        self._phase = "plan" if targets else "done"
        self._resume = None
        self.mode = "mission"

    def horizontal_items(self, items: list[MissionItem]) -> list[int]:
        """Seqs of the NAV items whose target lies more than its acceptance radius away horizontally from the
        target before it: what a vehicle that cannot move horizontally could not fly. ValueError as load()
        for items it cannot read."""
        probe = MissionGuidance(self.origin, self.cruise_speed, self.acceptance_radius)
        probe.item0_is_home = self.item0_is_home
        probe.load(items, np.zeros(6))
        tgs = [tg for tg in probe._targets if np.all(np.isfinite(tg.pos[:2]))]
        out = []
        for k in range(1, len(tgs)):
            a, b = tgs[k - 1], tgs[k]
            far = math.hypot(*(b.pos[:2] - a.pos[:2])) > (b.radius or self.acceptance_radius)
            if far and b.seq >= 0 and b.seq not in out:
                out.append(b.seq)
        return out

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
                self._restart()
                self.mode = "mission"
                return
        known = sorted({t.seq for t in targets if t.seq >= 0})
        raise ValueError(f"no NAV item with seq {seq} in the mission (NAV seqs: {known})")

    def _replace_plan(self, targets: list[_Target], mode: str) -> None:
        if self.mode == "mission":
            self._resume = (self._targets, self._idx)
        self._targets = targets
        self._idx = 0
        self._restart()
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
        self._restart()
        if self._idx >= len(self._targets):
            self._phase = "done"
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
    def _restart(self, from_ref: bool = False) -> None:
        """Plan afresh at the next reference() call, from the vehicle (or from the last reference)."""
        self._plan = None
        self._replan_t = None
        self._from_ref = from_ref
        self._phase = "plan"

    def _passes(self, j: int) -> bool:
        """True when target j is a corner to blend through (module docstring: what makes a stop)."""
        tg = self._targets[j]
        return (
            tg.kind == "wp"
            and tg.seq >= 0
            and tg.hold_s == 0
            and not tg.actions
            and j + 1 < len(self._targets)
            and self._targets[j + 1].kind == "wp"
        )

    def _chain(self, first: int, start: np.ndarray) -> tuple[list[int], list[np.ndarray]]:
        """Target indices and positions from target `first` to the next stop; NaN components of a target
        (RTL depth, SURFACE north/east) become the previous point's. A zero-length leg ends the chain."""
        idx, pts, prev = [], [], start
        j = first
        while True:
            tg = self._targets[j]
            tg.pos = np.where(np.isfinite(tg.pos), tg.pos, prev)
            if float(np.linalg.norm(tg.pos - prev)) < MIN_LEG_M:
                if idx:
                    return idx, pts  # the previous target is a stop after all
                return [j], [tg.pos]  # the reference is there already
            idx.append(j)
            pts.append(tg.pos)
            prev = tg.pos
            if not self._passes(j):
                return idx, pts
            j += 1

    def _heading_wishes(self, idx: list[int], pts: list[np.ndarray], start: np.ndarray, t0: float,
                        leg_end: list[float], psi: float) -> list[tuple[float, float, bool]]:  # fmt: skip
        """(time, heading, centred) per leg of a plan, by the heading mode (module docstring); psi: the
        heading (rad) the plan's turns start from."""
        out = []
        prev = start
        for k, (j, p) in enumerate(zip(idx, pts)):
            tg = self._targets[j]
            t_leg = t0 if k == 0 else leg_end[k - 1]
            dx, dy = p[0] - prev[0], p[1] - prev[1]
            prev = p
            along = math.atan2(dy, dx) if math.hypot(dx, dy) >= MIN_HEADING_LEG_M else None
            mode = self.heading_mode
            if math.isfinite(tg.yaw) and (tg.seq < 0 or mode == HEADING_ITEM):
                out.append((t_leg, tg.yaw, False))
            elif mode == HEADING_HOLD or along is None:
                continue
            elif mode == HEADING_THRUST:
                out.append((t_leg, _nearest(psi, along, self.limits.thrust_offsets), k > 0))
            else:
                out.append((t_leg, along, mode != HEADING_NEXT and k > 0))
            if out:
                psi = out[-1][1]
        return out

    def _speeds(self, idx: list[int], first_speed: float) -> list[float]:
        out, v = [], first_speed
        for k, j in enumerate(idx):
            sp = self._targets[j].speed
            if k > 0 and sp is not None:
                v = sp
            out.append(v)
        return out

    def _new_plan(self, t: float, start: np.ndarray, s0: float, psi0: float, first: int, kept_turns,
                  first_speed: float) -> None:  # fmt: skip
        """Plan from `start` (moving at s0 along the leg to target `first`) to the next stop."""
        idx, pts = self._chain(first, start)
        lim = self.limits
        if float(np.linalg.norm(pts[0] - start)) < MIN_LEG_M:  # already there: turn only
            rows, leg_end = _Rows(t, pts[0]), [t]
        else:
            radii = [self._targets[j].radius or self.acceptance_radius for j in idx]
            rows, leg_end = plan_chain(t, start, s0, pts, self._speeds(idx, first_speed), radii, lim)
        psi = psi0 if not kept_turns else kept_turns[-1][Y_PSI0] + kept_turns[-1][Y_D]
        wishes = self._heading_wishes(idx, pts, start, t, leg_end, psi)
        turns = plan_turns(t, psi0, kept_turns, wishes, lim)
        self._plan = as_plan(rows, leg_end, turns, psi0 if not kept_turns else self._plan.psi_start)
        self._chain0, self._stop, self._ref_leg = idx[0], idx[-1], 0
        self._replan_t = None

    def _start_plan(self, t: float, eta: np.ndarray) -> None:
        if self._from_ref and self._last_ref is not None:
            start, psi0 = self._last_ref.eta_r[:3].copy(), float(self._last_ref.eta_r[5])
        else:
            start, psi0 = eta[:3].copy(), float(eta[5])
        tg = self._targets[self._idx]
        if tg.speed is not None:
            self.cruise_speed = tg.speed
        self._new_plan(t, start, 0.0, psi0, self._idx, [], self.cruise_speed)

    def _replan_for_speed(self, t: float) -> None:
        """The cruise speed changed: remake the plan from a moment of zero acceleration (set_speed)."""
        plan = self._plan
        k = plan.piece_at(t)
        if self._replan_t == -math.inf:  # first call after set_speed: find that moment
            self._replan_t = None
            for j in range(k, plan.n_pieces - 1):
                row = plan.pieces[j]
                cruise = not np.any(row[P_B : P_B + 3]) and np.any(row[P_A : P_A + 3])
                if cruise:
                    self._replan_t = max(t, float(row[0]))
                    break
                if j + 1 < plan.n_pieces - 1 and plan.piece_leg[j + 1] != plan.piece_leg[j]:
                    self._replan_t = plan.piece_end(j)  # the end of a blend: on the next leg
                    break
            if self._replan_t is None:
                return  # nothing left to speed up or slow down before the stop: the next plan takes it
        if t < self._replan_t:
            return
        tr = self._replan_t
        j = plan.piece_at(tr)
        out = np.empty((3, 6))
        plan_reference(plan.pieces, plan.n_pieces, plan.turns, plan.n_turns, plan.psi_start, tr, out)
        start, vel = out[0, :3].copy(), out[1, :3]
        leg = plan.piece_leg[j]
        kept = [list(r) for r in plan.turns[: plan.n_turns] if r[0] < tr]
        psi0 = plan.psi_start
        self._new_plan(
            tr, start, float(np.linalg.norm(vel)), psi0, self._chain0 + leg, kept, self.cruise_speed
        )

    def _accepted(self, eta: np.ndarray, tg: _Target) -> bool:
        """The vehicle inside the target's acceptance radius (on the acceptance axes); scalar arithmetic on
        Python floats (each vector read by one tolist, not element by element), as it runs every control
        step."""
        r = tg.radius or self.acceptance_radius
        d2 = 0.0
        for on, x, p in zip(self.axes.tolist(), eta.tolist(), tg.pos.tolist()):  # the first 3 of eta: N E D
            if on:
                d = x - p
                d2 += d * d
        return d2 <= r * r

    def _mark_reached(self, upto: int) -> None:
        """Targets self._idx .. upto (inclusive) are reached: report them, queue their actions."""
        for j in range(self._idx, upto + 1):
            tg = self._targets[j]
            if tg.seq >= 0:
                self._reached.append(tg.seq)
            self._actions.extend(tg.actions)
        self._idx = upto + 1

    def _follow(self, t: float, e: np.ndarray) -> Reference:
        """One step along the plan: the reference, the leg it is on, the corners the vehicle passed."""
        if self._replan_t is not None:
            self._replan_for_speed(t)
        plan = self._plan
        out = np.empty((3, 6))
        plan_reference(plan.pieces, plan.n_pieces, plan.turns, plan.n_turns, plan.psi_start, t, out)
        ref = Reference.of_rows(out)
        last_leg = self._stop - self._chain0
        while self._ref_leg < last_leg and t >= plan.leg_end[self._ref_leg]:
            self._ref_leg += 1
            sp = self._targets[self._chain0 + self._ref_leg].speed
            if sp is not None and self._replan_t is None:
                self.cruise_speed = sp
        for j in range(self._idx, min(self._chain0 + self._ref_leg, self._stop - 1) + 1):
            if self._accepted(e, self._targets[j]):
                self._mark_reached(j)
                break
        if t >= plan.t_end:
            self._phase = "approach"
        return ref

    def _hold_ref(self) -> Reference:
        """The last reference held still (rates and accelerations zero). One object per last reference, handed
        out again while it holds (the guidance holds for most steps of a mission; nobody writes into a
        Reference, and the recorders copy its rows)."""
        src = self._last_ref
        held = self._held
        if held is None or held[0] is not src:
            rows = np.zeros((3, 6))
            if src is not None:
                rows[0] = src.eta_r
            held = self._held = (src, Reference.of_rows(rows))
        return held[1]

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
            if self._phase == "plan":
                if self._plan is None:
                    self._start_plan(t, e)
                ref = self._follow(t, e)
                self._last_ref = ref
                if self._phase == "plan":
                    return ref
            tg = self._targets[self._stop]
            if self._phase == "approach":
                if not self._accepted(e, tg):
                    return self._hold_ref()
                self._mark_reached(self._stop)
                self._idx = self._stop  # still the current item while it holds
                self._hold_until = t + tg.hold_s
                self._phase = "hold"
            if self._phase == "hold":
                if t < self._hold_until:
                    return self._hold_ref()
                self._idx = self._stop + 1
                if self._idx >= len(self._targets):
                    self._phase = "done"
                    return self._hold_ref()
                self._restart(from_ref=True)  # the next plan starts from the last reference (continuous)
        return self._hold_ref()


def unflyable_reason(guidance: MissionGuidance, dofs, law: str, items: list[MissionItem]) -> str | None:
    """Why a controller acting on `dofs` (0..5 = X Y Z K M N) cannot fly `items`, or None: a law that does not
    control X and Y (the seeds' depth/pitch laws on ac-rov) cannot fly a mission that moves horizontally. The
    reason names the items (the GCS shows it as STATUSTEXT)."""
    if 0 in dofs and 1 in dofs:
        return None
    try:
        seqs = guidance.horizontal_items(items)
    except ValueError:
        return None  # load() refuses these items with its own reason later
    if not seqs:
        return None
    names = ", ".join("XYZKMN"[d] for d in dofs)
    return (
        f"this vehicle cannot move horizontally: controller {law} controls {names} only; "
        f"items {', '.join(map(str, seqs))} move horizontally"
    )
