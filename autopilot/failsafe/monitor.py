"""FailsafeMonitor: what the autopilot does when a link, a sensor, a thruster or the vehicle's envelope fails.

Pure: no I/O, no clock. The loop hands it one `Observation` per control step and applies the `Decision` it
returns (mode change through the Commander, thruster mask to the allocator, degraded control axes to the
core, STATUSTEXTs to the GCS, SYS_STATUS bits and the HEARTBEAT state). Parameters choose the actions, as in
ArduSub and PX4 (`FailsafeParams`, registered as GCS parameters by the app):

- GCS heartbeat lost: a GCS was seen and none for FS_GCS_TIMEOUT s (wall clock) -> FS_GCS_ENABLE: 0 off,
  1 warn, 2 hold, 3 surface.
- IMU lost: no IMU sample for imu_timeout_s (loop clock) -> surface with heave-only control (no attitude
  feedback: roll/pitch left to the vehicle's metacentric stability).
- pressure lost: no pressure sample for pressure_timeout_s -> FS_PRESS_ENABLE: 0 off, 1 warn, 2 depth hold
  (depth from the nav fix), 3 surface. (ArduSub's FS_PRESS_ENABLE watches the enclosure pressure; ours is
  the external depth sensor, the one the brief asked for.)
- nav fix lost: no nav fix for nav_timeout_s -> warn; no horizontal control (depth + heading hold on
  pressure and IMU alone); a position mode (MISSION, HOLD, POSITION_HOLD, GUIDED, RTL, CIRCLE) -> DEPTH_HOLD,
  and the Commander refuses position modes until the fix is back.
- ESC i lost: no esc.Status for esc_timeout_s, or NodeStatus health ERROR or worse, or esc.Status
  error_count rising -> warn; allocation over the remaining thrusters (pseudo-inverse without its column);
  surface if the rest cannot act on every DOF the full set could. ESC back -> full allocation.
- CAN bus fault (the bus the ESCs are on): at least can_fail_frac of the frames sent over the last
  can_window_s refused (ENOBUFS, interface down, adapter gone), or the bus bus-off or down -> every ESC on
  it counts as lost at once (as a silent ESC, without waiting esc_timeout_s for their Status to stop):
  no thruster left to allocate over, so the thrust-authority rule surfaces. Cleared once a whole window
  passes without a refused frame and the bus is neither bus-off nor down. Fewer failures, error frames or an
  error-warning / error-passive controller -> a warning (held can_warn_hold_s after the last one, so an
  intermittent fault is announced once, not every time).
- thruster dead: its ESC reports (almost) no rpm while commanded for dead_after_s -> as a lost ESC; every
  dead_retry_s the thruster is given back on trial, declared back once it turns with its command.
- thruster stuck: over stuck_window_s its command moved over at least stuck_cmd_span while its ESC's fresh
  rpm samples (at least 3, turning, >= dead_rpm) stayed within stuck_rpm_tol, or every command was one way
  (|c| >= dead_command) and every rpm the other (a reversible ESC's rpm has its command's sign), and this held
  for stuck_confirm_s -> as a lost ESC (masked; its held thrust is left to the controllers' integral action).
  Masked, it is commanded 0: once its rpm falls below dead_rpm for alive_after_s it follows its command
  again and is given back. A thruster stuck at the very command it is given cannot be told from a healthy
  one; it is found as soon as the command moves.
- depth limit: depth > FS_DEPTH_MAX m (0 = off) -> surface.
- geofence: FENCE_ENABLE and horizontal distance from home > FENCE_RADIUS m -> surface.
- leak: NAMED_VALUE_INT "LEAK" = 1 on the HIL link -> FS_LEAK_ENABLE: 0 off, 1 warn, 2 surface.
- control-loop overruns: more than FS_OVR_RATE overruns per s over overrun_window_s -> warn.

"hold" is Mode.HOLD (PX4 AUTO.LOITER, ArduSub POSHOLD) while the nav fix is healthy, else DEPTH_HOLD.

The per-thruster rules (ESC lost, thruster dead, thruster stuck) run as one compiled call per control step
over preallocated arrays (autopilot.failsafe.thrusters.ThrusterChecks, autopilot.failsafe.kernels); an
`Observation`'s ESCs come as an EscBank (the loop's, refilled in place) or a list of EscObservation.

Choices where ArduSub/PX4 leave room:
- A trigger acts once, on its rising edge, and only while armed. The failsafe mode stays in effect until
  the operator changes mode (ArduSub: surfacing continues until the pilot picks a mode; PX4 likewise keeps
  the failsafe mode until the user takes over). The operator may override while the cause persists; the same
  trigger fires again only after its cause cleared and came back.
- When the cause clears it is announced (INFO); the vehicle keeps the failsafe mode (no automatic return to
  the mission). Degradations that are physical necessities (thruster mask, no horizontal control without a
  nav fix, heave-only control without an IMU) end by themselves when the cause clears.
- A sensor counts as lost only after it has been seen once (a vehicle never given a nav fix is not in a nav
  failsafe; the pre-arm checks keep it disarmed instead).
- Severity: MAV_SEVERITY_CRITICAL for actions that surface and for IMU loss, ALERT for a leak, ERROR for a
  lost pressure sensor or ESC, WARNING for warn-only and nav loss, INFO for recoveries.
- HEARTBEAT system_status: MAV_STATE_EMERGENCY while in SURFACE because of a failsafe, MAV_STATE_CRITICAL
  while any trigger is active (degraded), else ACTIVE/STANDBY (the Commander decides, see
  `Commander.system_state`).

Clocks: sensor times are on the loop clock `t` (sensor time in lockstep, monotonic since start in real time),
so a stalled simulator in lockstep is never a sensor loss; the GCS heartbeat is on the wall clock `wall`
(monotonic s), because a ground station is a real-time agent; ESC times are on the loop clock too.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from autopilot.failsafe.kernels import (
    EV_DEAD,
    EV_ESC_BACK,
    EV_ESC_LOST,
    EV_FOLLOWS,
    EV_MADE,
    EV_STUCK,
    EV_STUCK_ON,
    EV_TURNING,
)
from autopilot.failsafe.thrusters import EscBank, EscObservation, ThrusterChecks
from autopilot.types import Mode, ParamSpec

# MAV_SEVERITY
SEV_EMERGENCY, SEV_ALERT, SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 0, 1, 2, 3, 4, 5, 6
# MAV_STATE
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 3, 4, 5, 6
# MAV_SYS_STATUS_SENSOR bits (onboard_control_sensors_*)
S_GYRO, S_ACCEL, S_MAG, S_PRESSURE = 1, 2, 4, 8
S_VISION_POSITION = 1 << 7
S_ANGULAR_RATE_CONTROL, S_ATTITUDE_STABILIZATION, S_YAW_POSITION = 1 << 10, 1 << 11, 1 << 12
S_Z_CONTROL, S_XY_CONTROL, S_MOTOR_OUTPUTS = 1 << 13, 1 << 14, 1 << 15
S_GEOFENCE, S_AHRS, S_PROPULSION = 1 << 20, 1 << 21, 1 << 30
# MAV_SYS_STATUS_SENSOR_EXTENDED bits (onboard_control_sensors_*_extended)
SX_LEAK = 2

# Control axes the core keeps (tau components X Y Z K M N): what a degradation leaves
AXES_FULL = (True, True, True, True, True, True)
AXES_NO_XY = (False, False, True, True, True, True)  # nav fix lost: depth + attitude/heading only
AXES_HEAVE_ONLY = (False, False, True, False, False, False)  # IMU lost: no attitude feedback

POSITION_MODES = frozenset({Mode.MISSION, Mode.GUIDED, Mode.RTL, Mode.HOLD, Mode.POSITION_HOLD, Mode.CIRCLE})


@dataclass
class FailsafeParams:
    """Failsafe settings. Enable codes as in the module table; times in s, distances in m, rates in 1/s."""

    gcs_enable: int = 1  # FS_GCS_ENABLE
    gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT (ArduSub's default)
    press_enable: int = 3  # FS_PRESS_ENABLE
    leak_enable: int = 2  # FS_LEAK_ENABLE
    depth_max_m: float = 100.0  # FS_DEPTH_MAX (the BlueROV2's rated depth); 0 = off
    fence_enable: int = 0  # FENCE_ENABLE
    fence_radius_m: float = 300.0  # FENCE_RADIUS (ArduPilot's default)
    overrun_rate: float = 2.0  # FS_OVR_RATE: overruns per s (0 = off); 2/s = 4 % of a 50 Hz loop
    overrun_window_s: float = 5.0
    imu_timeout_s: float = 1.0  # IMU at 250 Hz: 250 samples missing (a stalled real-time sim is not a loss)
    pressure_timeout_s: float = 1.5  # pressure at 50 Hz
    nav_timeout_s: float = 2.5  # nav fix at 5 Hz: 12 fixes missing
    esc_timeout_s: float = 1.0  # esc.Status at 20 Hz per ESC
    esc_error_hold_s: float = 2.0  # an ESC whose error_count rose is lost until it stays still this long
    dead_command: float = 0.08  # a thruster commanded at least this much (|c|) ...
    dead_rpm: float = 40.0  # ... whose ESC reports less than this many rpm ...
    dead_after_s: float = 1.0  # ... for this long is dead (prop lost, motor stalled): masked like a lost ESC
    dead_cmd_tau_s: float = 0.2  # the dead rule judges the command low-passed with this time constant (s)
    dead_retry_s: float = 5.0  # a dead thruster is given back to the allocator on trial after this long
    alive_after_s: float = 0.5  # a trial thruster turning with its command this long is declared back
    stuck_window_s: float = 2.0  # a thruster whose command spans stuck_cmd_span within this window ...
    stuck_cmd_span: float = 0.2  # ... (of the -1..1 command) ...
    stuck_rpm_tol: float = 20.0  # ... while its rpm spans less than this (0.5 % of a T200 3800 rpm) ...
    stuck_confirm_s: float = 1.0  # ... for this long (a healthy rpm catches up with a late command) is stuck
    # CAN bus: 3 frames per 8-ESC RawCommand (docs/can.md): a quarter of the frames refused breaks more than
    # half the transfers (0.75^3 = 0.42 intact), so the ESCs get under half their commands
    can_fail_frac: float = 0.25
    can_window_s: float = 0.5  # 25 control steps at 50 Hz: ~75 RawCommand frames judged
    can_warn_hold_s: float = 5.0
    depth_hysteresis_m: float = 0.5
    fence_hysteresis_m: float = 1.0

    def __setattr__(self, name: str, value) -> None:
        """Every write (the constructor's, a GCS parameter's, a test's) counts in `version` (not a field), so
        ThrusterChecks reads its twelve settings again only after one changed, not by comparing them all
        every control step (~0.4 us a step)."""
        object.__setattr__(self, name, value)
        object.__setattr__(self, "version", self.__dict__.get("version", 0) + 1)


#: (param name, FailsafeParams field, minimum, maximum, unit, doc); names <= 16 chars (MAVLink param_id)
PARAM_TABLE: list[tuple[str, str, float, float, str, str]] = [
    ("FS_GCS_ENABLE", "gcs_enable", 0, 3, "", "GCS heartbeat loss: 0 off, 1 warn, 2 hold, 3 surface"),
    ("FS_GCS_TIMEOUT", "gcs_timeout_s", 0.5, 120.0, "s", "GCS heartbeat timeout"),
    ("FS_PRESS_ENABLE", "press_enable", 0, 3, "", "pressure sensor loss: 0 off, 1 warn, 2 hold, 3 surface"),
    ("FS_LEAK_ENABLE", "leak_enable", 0, 2, "", "leak: 0 off, 1 warn, 2 surface"),
    ("FS_DEPTH_MAX", "depth_max_m", 0.0, 1000.0, "m", "depth limit, surface beyond it (0 = off)"),
    ("FENCE_ENABLE", "fence_enable", 0, 1, "", "horizontal geofence around home: 0 off, 1 surface"),
    ("FENCE_RADIUS", "fence_radius_m", 1.0, 10000.0, "m", "geofence radius from home"),
    ("FS_OVR_RATE", "overrun_rate", 0.0, 1000.0, "1/s", "warn above this control-loop overrun rate"),
]
INT_FIELDS = {"gcs_enable", "press_enable", "leak_enable", "fence_enable"}


def param_specs(params: FailsafeParams) -> list[tuple[ParamSpec, object, object]]:
    """(spec, getter, setter) per failsafe parameter, routed to the fields of `params`."""
    out = []
    for name, attr, lo, hi, unit, doc in PARAM_TABLE:

        def getter(a=attr) -> float:
            return float(getattr(params, a))

        def setter(v: float, a=attr) -> None:
            if a in INT_FIELDS:
                if not float(v).is_integer():
                    raise ValueError("must be a whole number")
                setattr(params, a, int(v))
            else:
                setattr(params, a, float(v))

        out.append((ParamSpec(name, float(getattr(params, attr)), lo, hi, unit, doc), getter, setter))
    return out


@dataclass(slots=True)
class CanObservation:
    """The thrusters' CAN bus as the autopilot sees it (bridge.can.BusHealth): monotonic counts."""

    tx_frames: int = 0  # frames the bus took
    tx_errors: int = 0  # frames it refused
    error_frames: int = 0
    state: str = "ok"  # ok | error-warning | error-passive | bus-off | down
    last_error: str = ""


@dataclass(slots=True)
class Observation:
    """What the loop observed at one control step. Times: `t` loop clock (s), `wall` monotonic (s)."""

    t: float
    wall: float
    armed: bool
    mode: Mode
    gcs_last: float | None = None  # wall clock of the newest GCS heartbeat (None: no GCS yet)
    imu_last: float | None = None  # loop clock of the newest IMU sample
    pressure_last: float | None = None
    nav_last: float | None = None
    # per thruster (allocation column order): an EscBank (the loop's) or EscObservation list; None: no CAN
    escs: EscBank | list[EscObservation] | None = None
    leak: bool = False
    depth_m: float = math.nan  # estimated depth (m, positive down)
    home_distance_m: float | None = None  # horizontal distance from home (m), None without a home
    overruns: int = 0  # control-loop overruns so far (monotonic counter)
    can: CanObservation | None = None  # the ESCs' bus; None: no CAN


@dataclass
class Decision:
    """What the loop must do after one step."""

    mode: Mode | None = None  # failsafe mode change to make now (None: none)
    reason: str = ""
    thrusters: np.ndarray = field(default_factory=lambda: np.ones(0, dtype=bool))  # allocation mask
    axes: tuple[bool, ...] = AXES_FULL  # tau components the core keeps
    texts: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text) to announce
    active: list[str] = field(default_factory=list)  # names of the active triggers
    unhealthy: int = 0  # MAV_SYS_STATUS_SENSOR bits to report unhealthy
    disabled: int = 0  # bits to report not enabled (a control function the failsafe switched off)
    unhealthy_ext: int = 0  # MAV_SYS_STATUS_SENSOR_EXTENDED bits to report unhealthy
    position_lost: bool = False  # the Commander refuses position modes while true


@dataclass
class _Trigger:
    active: bool = False
    since: float = math.nan


class FailsafeMonitor:
    """Edge-triggered failsafes over an `Observation` per control step (see the module docstring)."""

    def __init__(self, params: FailsafeParams | None = None, b_matrix=None, n_thrusters: int | None = None):
        """b_matrix (6 x n): thruster configuration, to judge what the remaining thrusters can still do."""
        self.params = params or FailsafeParams()
        self.b = None if b_matrix is None else np.asarray(b_matrix, dtype=float)
        self.n = int(self.b.shape[1]) if self.b is not None else int(n_thrusters or 0)
        self.full_rank = int(np.linalg.matrix_rank(self.b)) if self.b is not None and self.n else 0
        self.triggers: dict[str, _Trigger] = {}
        self._checks = ThrusterChecks(self.n)  # ESC lost, dead, stuck: state arrays and the compiled step
        self._bank = EscBank(self.n)  # an observation given as a list (or another width) is copied here
        self._names = [(f"esc{i}", f"thr{i}", f"stuck{i}") for i in range(self.n)]
        self._rank_cache: dict[bytes, bool] = {}  # thruster mask -> full rank (the B matrix is fixed)
        self._overruns: deque[tuple[float, int]] = deque()
        self._can_hist: deque[tuple[float, int, int, int]] = deque()  # (t, attempts, refused, error frames)
        self._can_warn_t = -math.inf  # loop time of the newest CAN error seen
        self.last = Decision(thrusters=np.ones(self.n, dtype=bool))
        self._all_thrusters = self.last.thrusters  # placeholder mask of a step whose _escs() sets its own
        self._mask, self._mask_ok = self.last.thrusters, True  # the allocation mask and its rank check
        self._active: list[str] = []  # names of the active triggers, rebuilt when one changes
        self._active_dirty = False

    # -- helpers -----------------------------------------------------------------------------------------
    def _edge(self, name: str, cond: bool, t: float) -> int:
        """+1 on a rising edge, -1 on a falling edge, 0 otherwise."""
        trig = self.triggers.get(name)
        if trig is None:
            trig = self.triggers[name] = _Trigger()
        if cond and not trig.active:
            trig.active, trig.since = True, t
            self._active_dirty = True
            return 1
        if not cond and trig.active:
            trig.active = False
            self._active_dirty = True
            return -1
        return 0

    def active(self, name: str) -> bool:
        trig = self.triggers.get(name)
        return trig is not None and trig.active

    @staticmethod
    def _stale(last: float | None, now: float, timeout: float) -> bool:
        """A source seen once and not for its timeout."""
        return last is not None and now - last > timeout

    def _overrun_rate(self, t: float, count: int) -> float:
        """Overruns per s over the last overrun_window_s of the loop clock."""
        q = self._overruns
        q.append((t, count))
        while len(q) > 2 and t - q[1][0] >= self.params.overrun_window_s:
            q.popleft()
        span = t - q[0][0]
        if span < 0.5 * self.params.overrun_window_s:
            return 0.0
        return (count - q[0][1]) / span

    def _rank_ok(self, mask: np.ndarray) -> bool:
        if self.b is None or not self.n:
            return True
        key = mask.tobytes()
        ok = self._rank_cache.get(key)
        if ok is None:
            ok = bool(mask.any()) and int(np.linalg.matrix_rank(self.b[:, mask])) >= self.full_rank
            self._rank_cache[key] = ok
        return ok

    # -- the step ------------------------------------------------------------------------------------------
    def update(self, obs: Observation) -> Decision:
        """Evaluate every trigger at this step; returns the decision (also kept in `last`)."""
        d = Decision(thrusters=self._all_thrusters if obs.escs is not None else np.ones(self.n, dtype=bool))
        want: list[tuple[int, Mode, str]] = []  # (priority, mode, reason): surface 2 beats hold 1
        t = obs.t

        def surface(reason: str) -> None:
            want.append((2, Mode.SURFACE, reason))

        nav_lost = self._sensors(obs, d, t, want, surface)
        bus_fault = self._can_bus(obs, d, t)
        if obs.escs is not None:
            self._escs(obs, d, t, surface, bus_fault)
        self._gcs_link(obs, d, t, want, surface, nav_lost)
        self._envelope(obs, d, t, surface)
        self._loop_timing(obs, d, t)
        if self._active_dirty:  # a trigger changed this step: the active names again, in the dict's order
            self._active = [n for n, trig in self.triggers.items() if trig.active]
            self._active_dirty = False
        d.active = list(self._active)
        if want and obs.armed:
            _prio, d.mode, d.reason = max(want, key=lambda w: w[0])
        self.last = d
        return d

    def _sensors(self, obs: Observation, d: Decision, t: float, want: list, surface) -> bool:
        """IMU, nav fix and pressure sensor freshness (loop clock); returns whether the nav fix is lost."""
        p = self.params
        imu_lost = self._stale(obs.imu_last, t, p.imu_timeout_s)
        e = self._edge("imu", imu_lost, t)
        if e > 0:
            d.texts.append((SEV_CRITICAL, "Failsafe: IMU lost, surfacing (heave control only)"))
            surface("IMU lost")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: IMU back"))
        nav_lost = self._stale(obs.nav_last, t, p.nav_timeout_s)
        e = self._edge("nav", nav_lost, t)
        if e > 0:
            d.texts.append((SEV_WARNING, "Failsafe: nav fix lost, depth+heading hold only"))
            if obs.mode in POSITION_MODES:
                want.append((1, Mode.DEPTH_HOLD, "nav fix lost"))
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: nav fix back"))
        press_lost = self._stale(obs.pressure_last, t, p.pressure_timeout_s)
        e = self._edge("pressure", press_lost and p.press_enable > 0, t)
        if e > 0:
            act = {1: "warning only", 2: "depth hold on nav fix", 3: "surfacing"}[min(p.press_enable, 3)]
            d.texts.append(
                (SEV_ERROR if p.press_enable == 1 else SEV_CRITICAL, f"Failsafe: pressure lost, {act}")
            )
            if p.press_enable == 2:
                want.append((1, Mode.DEPTH_HOLD, "pressure lost"))
            elif p.press_enable >= 3:
                surface("pressure lost")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: pressure sensor back"))
        if imu_lost:
            d.unhealthy |= S_GYRO | S_ACCEL | S_MAG | S_AHRS
            d.disabled |= S_ANGULAR_RATE_CONTROL | S_ATTITUDE_STABILIZATION | S_YAW_POSITION | S_XY_CONTROL
            d.axes = AXES_HEAVE_ONLY
        if nav_lost:
            d.unhealthy |= S_VISION_POSITION | S_AHRS
            d.disabled |= S_XY_CONTROL
            d.position_lost = True
            if not imu_lost:
                d.axes = AXES_NO_XY
        if press_lost:
            d.unhealthy |= S_PRESSURE
        return nav_lost

    def _gcs_link(self, obs: Observation, d: Decision, t: float, want: list, surface, nav_lost: bool) -> None:
        """GCS heartbeat loss (wall clock): warn, hold (depth hold without a nav fix) or surface."""
        p = self.params
        gcs_lost = p.gcs_enable > 0 and self._stale(obs.gcs_last, obs.wall, p.gcs_timeout_s)
        e = self._edge("gcs", gcs_lost, t)
        if e > 0:
            act = {1: "warning only", 2: "holding", 3: "surfacing"}[min(p.gcs_enable, 3)]
            d.texts.append(
                (SEV_CRITICAL if p.gcs_enable > 1 else SEV_WARNING, f"Failsafe: GCS heartbeat lost, {act}")
            )
            if p.gcs_enable == 2:
                want.append((1, Mode.DEPTH_HOLD if nav_lost else Mode.HOLD, "GCS heartbeat lost"))
            elif p.gcs_enable >= 3:
                surface("GCS heartbeat lost")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: GCS heartbeat back"))

    def _envelope(self, obs: Observation, d: Decision, t: float, surface) -> None:
        """Depth limit, geofence and leak, each with its hysteresis."""
        p = self.params
        depth = obs.depth_m
        if self.active("depth"):
            too_deep = (
                p.depth_max_m > 0 and math.isfinite(depth) and depth > p.depth_max_m - p.depth_hysteresis_m
            )
        else:
            too_deep = p.depth_max_m > 0 and math.isfinite(depth) and depth > p.depth_max_m
        e = self._edge("depth", too_deep, t)
        if e > 0:
            d.texts.append(
                (
                    SEV_CRITICAL,
                    f"Failsafe: depth {depth:.1f} m beyond FS_DEPTH_MAX {p.depth_max_m:g} m, surfacing",
                )
            )
            surface("depth limit")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: back above FS_DEPTH_MAX"))
        dist = obs.home_distance_m
        fence_on = bool(p.fence_enable) and dist is not None and math.isfinite(dist)
        margin = p.fence_hysteresis_m if self.active("fence") else 0.0
        breach = fence_on and dist > p.fence_radius_m - margin
        e = self._edge("fence", breach, t)
        if e > 0:
            d.texts.append(
                (
                    SEV_CRITICAL,
                    f"Failsafe: geofence breached ({dist:.1f} m > {p.fence_radius_m:g} m), surfacing",
                )
            )
            surface("geofence")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: back inside the geofence"))
        if breach or (p.depth_max_m > 0 and too_deep):
            d.unhealthy |= S_GEOFENCE
        e = self._edge("leak", bool(obs.leak) and p.leak_enable > 0, t)
        if e > 0:
            d.texts.append(
                (SEV_ALERT, "Failsafe: leak detected" + (", surfacing" if p.leak_enable >= 2 else ""))
            )
            if p.leak_enable >= 2:
                surface("leak")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: leak sensor dry"))
        if obs.leak:
            d.unhealthy_ext |= SX_LEAK

    def _loop_timing(self, obs: Observation, d: Decision, t: float) -> None:
        """Control loop overruns per second above FS_OVR_RATE: a warning."""
        p = self.params
        rate = self._overrun_rate(t, obs.overruns)
        if self.active("overruns"):
            over = p.overrun_rate > 0 and rate > 0.5 * p.overrun_rate
        else:
            over = p.overrun_rate > 0 and rate > p.overrun_rate
        e = self._edge("overruns", over, t)
        if e > 0:
            d.texts.append(
                (SEV_WARNING, f"Control loop overruns: {rate:.1f}/s (FS_OVR_RATE {p.overrun_rate:g})")
            )
        elif e < 0:
            d.texts.append((SEV_INFO, "Control loop overruns back to normal"))

    def _can_bus(self, obs: Observation, d: Decision, t: float) -> bool:
        """CAN bus faults (module docstring): True while every ESC on the bus counts as lost."""
        c = obs.can
        if c is None:
            return False
        p = self.params
        q = self._can_hist
        q.append((t, c.tx_frames + c.tx_errors, c.tx_errors, c.error_frames))
        while len(q) > 2 and t - q[1][0] >= p.can_window_s:  # q[0]: the newest reading a window ago
            q.popleft()
        t0, attempts0, refused0, frames0 = q[0]
        attempts, refused = c.tx_frames + c.tx_errors - attempts0, c.tx_errors - refused0
        error_frames = c.error_frames - frames0
        cut = c.state in ("bus-off", "down")
        if self.active("can"):
            fault = cut or refused > 0
        else:
            fault = cut or (attempts > 0 and refused >= p.can_fail_frac * attempts)
        e = self._edge("can", fault, t)
        if e > 0:
            why = f"{c.state}" if cut else f"{refused}/{attempts} frames refused"
            detail = f" ({c.last_error})" if c.last_error else ""
            d.texts.append((SEV_ERROR, f"Failsafe: CAN bus {why}{detail}, ESCs unreachable"))
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: CAN bus back, ESCs reachable"))
        if refused > 0 or error_frames > 0 or c.state in ("error-warning", "error-passive"):
            if not fault and not self.active("can_errors"):
                what = f"{refused} send failures" if refused else f"{error_frames} error frames"
                if c.state != "ok":
                    what += f", {c.state}"
                d.texts.append(
                    (SEV_WARNING, f"CAN bus: {what} in {t - t0:.1f} s ({c.last_error or c.state})")
                )
            self._can_warn_t = t
        self._edge("can_errors", t - self._can_warn_t < p.can_warn_hold_s, t)
        if fault:
            d.unhealthy |= S_MOTOR_OUTPUTS | S_PROPULSION
        return fault

    def _escs(self, obs: Observation, d: Decision, t: float, surface, bus_fault: bool = False) -> None:
        """ESC lost, thruster dead and stuck (one compiled call over every thruster: autopilot.failsafe.
        kernels), the allocation mask and the thrust-authority rule. While the bus is at fault every ESC is
        masked; their own loss texts are left out (the bus text says it)."""
        escs = obs.escs
        bank = escs if isinstance(escs, EscBank) and escs.n == self.n else self._bank.load(escs)
        checks = self._checks
        events = checks.step(t, bank, self.params, bus_fault)
        if events:
            self._thruster_events(events, d, t, bus_fault)
        if checks.mask_changed:
            self._mask = checks.mask  # a new array per change: a decision's mask is never mutated
            self._mask_ok = self._rank_ok(self._mask)
        d.thrusters = self._mask
        if checks.bad:
            d.unhealthy |= S_MOTOR_OUTPUTS | S_PROPULSION
        e = self._edge("thrust_authority", not self._mask_ok, t)
        if e > 0:
            n_ok = int(d.thrusters.sum())
            d.texts.append(
                (SEV_CRITICAL, f"Failsafe: {n_ok}/{self.n} thrusters cannot control every axis, surfacing")
            )
            surface("thrusters lost")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: thrust authority back"))

    def _thruster_events(self, events: list, d: Decision, t: float, bus_fault: bool) -> None:
        """The kernel's events in order: triggers made (the dict keeps first-evaluation order, which
        `active` lists), trigger edges and their texts."""
        triggers, names, texts = self.triggers, self._names, d.texts
        for kind, i, a, b, c in events:
            i = int(i)
            if kind == EV_MADE:
                triggers[names[i][int(a)]] = _Trigger()
                continue
            self._active_dirty = True
            if kind == EV_ESC_LOST:
                self._set(names[i][0], True, t)
                if not bus_fault:
                    why = "silent" if a else "reporting errors"
                    texts.append((SEV_ERROR, f"Failsafe: ESC {i} lost ({why}), re-allocating"))
            elif kind == EV_ESC_BACK:
                self._set(names[i][0], False, t)
                texts.append((SEV_INFO, f"Failsafe cleared: ESC {i} back, full allocation"))
            elif kind == EV_DEAD:
                self._set(names[i][1], True, t)
                texts.append(
                    (
                        SEV_ERROR,
                        f"Failsafe: thruster {i} not turning (rpm {a:.0f} at {b:+.2f}), re-allocating",
                    )
                )
            elif kind == EV_TURNING:
                self._set(names[i][1], False, t)
                texts.append((SEV_INFO, f"Failsafe cleared: thruster {i} turning again"))
            elif kind == EV_STUCK:
                texts.append(
                    (
                        SEV_ERROR,
                        f"Failsafe: thruster {i} stuck (rpm {a:.0f} while commanded {b:+.2f}..{c:+.2f}), "
                        "re-allocating",
                    )
                )
            elif kind == EV_FOLLOWS:
                texts.append((SEV_INFO, f"Failsafe cleared: thruster {i} follows its command again"))
            else:  # EV_STUCK_ON / EV_STUCK_OFF
                self._set(names[i][2], kind == EV_STUCK_ON, t)

    def _set(self, name: str, active: bool, t: float) -> None:
        trig = self.triggers[name]
        trig.active = active
        if active:
            trig.since = t
