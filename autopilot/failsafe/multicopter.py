"""MulticopterFailsafe: the minimal multicopter failsafes (PX4 behaviour), pure: no I/O, no clock.

The loop hands it one `MulticopterObservation` per control step and applies the `MulticopterDecision` (a
mode change through Commander.failsafe_set_mode, STATUSTEXTs). autopilot.failsafe.monitor.FailsafeMonitor is
the
underwater one (surfacing, thruster masks); a multicopter cannot surface, so its actions are RTL and LAND:

- GCS link lost: a GCS heartbeat was seen and none for COM_DL_LOSS_T s (wall clock, PX4 default 10 s) ->
  NAV_DLL_ACT: 0 off, 1 warn, 2 RTL (default), 3 LAND (PX4's numbers for disabled / - / Return / Land; PX4
  ships 0, we ship RTL as the brief asks for a link-loss action).
- barometer lost: a pressure sample was seen and none for `baro_timeout_s` (loop clock, 0.5 s: the
  estimator's own pressure timeout) -> FS_BARO_ACT: 0 off, 1 warn, 2 RTL, 3 LAND (default; the height then
  comes from the GPS altitude alone, 0.5 m epv: land rather than fly a mission on it).
- battery critical: the ESC-reported pack voltage below BAT_CRIT_V (V; default 19.8 V = 3.3 V/cell on the
  quad-x 6S pack, PX4's BAT_CRIT_THR in volts; the simulator's pack sags to ~20.2 V at full thrust) for
  `battery_confirm_s` (1 s, so a load sag does not trigger) -> COM_LOW_BAT_ACT: 0 off, 1 warn, 2 RTL, 3 LAND
  (default; PX4's 3 is "Return at critical, land at emergency"; ours lands at once); or no voltage at all
  for `battery_timeout_s` (2 s) after one was seen -> the same action (battery monitoring lost).

Rules as FailsafeMonitor's: a trigger acts once, on its rising edge, only while armed and in the air (on
the ground nothing is flown: PX4 does not fire link-loss on a landed vehicle); the mode stays until the
operator changes it; a cause that clears is announced (INFO) and re-arms its trigger. A LAND failsafe is
not replaced by an RTL one (the more urgent action wins). Severity: CRITICAL for LAND, WARNING for RTL
and warn-only, INFO for recoveries. Times in s, voltage in V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from autopilot.types import Mode

SEV_CRITICAL, SEV_WARNING, SEV_INFO = 2, 4, 6  # MAV_SEVERITY
ACT_OFF, ACT_WARN, ACT_RTL, ACT_LAND = 0, 1, 2, 3
_ACTION_MODE = {ACT_RTL: Mode.RTL, ACT_LAND: Mode.LAND}


@dataclass
class MulticopterFailsafeParams:
    """Actions (ACT_*) and thresholds; the app registers them as GCS parameters."""

    nav_dll_act: int = ACT_RTL  # GCS link lost
    com_dl_loss_t: float = 10.0  # s without a GCS heartbeat
    fs_baro_act: int = ACT_LAND  # barometer lost
    baro_timeout_s: float = 0.5
    com_low_bat_act: int = ACT_LAND  # battery critical / lost
    bat_crit_v: float = 19.8  # V
    battery_confirm_s: float = 1.0
    battery_timeout_s: float = 2.0


@dataclass
class MulticopterObservation:
    """One control step. t: loop clock (s); wall: monotonic (s); *_last on the loop clock except gcs_last
    (wall clock, a GCS is a real-time agent); battery_v: pack voltage (V), None when no ESC reports one."""

    t: float
    wall: float
    armed: bool
    in_air: bool
    gcs_last: float | None = None
    pressure_last: float | None = None
    battery_v: float | None = None


@dataclass
class MulticopterDecision:
    mode: Mode | None = None  # failsafe mode to set now
    reason: str = ""
    texts: list[tuple[int, str]] = field(default_factory=list)  # (MAV_SEVERITY, text)
    active: list[str] = field(default_factory=list)


class MulticopterFailsafe:
    """See the module docstring."""

    def __init__(self, params: MulticopterFailsafeParams | None = None) -> None:
        self.params = params or MulticopterFailsafeParams()
        self.reset()

    def reset(self) -> None:
        self._active: dict[str, bool] = {"gcs": False, "baro": False, "battery": False}
        self._low_since: float | None = None
        self._battery_seen_t: float | None = None
        self._landing = False  # a LAND failsafe is in effect (an RTL one may not replace it)

    def _lost_gcs(self, o: MulticopterObservation) -> bool:
        return o.gcs_last is not None and o.wall - o.gcs_last > self.params.com_dl_loss_t

    def _lost_baro(self, o: MulticopterObservation) -> bool:
        return o.pressure_last is not None and o.t - o.pressure_last > self.params.baro_timeout_s

    def _battery_cause(self, o: MulticopterObservation) -> str | None:
        p = self.params
        v = o.battery_v
        if v is not None and math.isfinite(v) and v > 0.0:
            self._battery_seen_t = o.t
            if v < p.bat_crit_v:
                self._low_since = o.t if self._low_since is None else self._low_since
                if o.t - self._low_since >= p.battery_confirm_s:
                    return f"battery critical ({v:.1f} V < {p.bat_crit_v:.1f} V)"
                return None
            self._low_since = None
            return None
        self._low_since = None
        if self._battery_seen_t is not None and o.t - self._battery_seen_t > p.battery_timeout_s:
            return "battery voltage lost"
        return None

    def update(self, o: MulticopterObservation) -> MulticopterDecision:
        """One step: rising edges act (armed and in the air), falling edges are announced."""
        p = self.params
        d = MulticopterDecision()
        if not o.armed:
            self._landing = False
        bat = self._battery_cause(o)
        causes = {
            "gcs": ("GCS link lost" if self._lost_gcs(o) else None, p.nav_dll_act),
            "baro": ("barometer lost" if self._lost_baro(o) else None, p.fs_baro_act),
            "battery": (bat, p.com_low_bat_act),
        }
        for name, (cause, action) in causes.items():
            was = self._active[name]
            if cause is None:
                if was:
                    d.texts.append((SEV_INFO, f"Failsafe cleared: {name} back"))
                self._active[name] = False
                continue
            d.active.append(name)
            if was or not (o.armed and o.in_air) or action == ACT_OFF:
                continue  # acted already, or nothing flown (it acts once airborne)
            self._active[name] = True
            mode = _ACTION_MODE.get(int(action))
            if mode is None:
                d.texts.append((SEV_WARNING, f"Failsafe: {cause} (warning only)"))
                continue
            if mode is Mode.RTL and (self._landing or d.mode is Mode.LAND):
                d.texts.append((SEV_WARNING, f"Failsafe: {cause}, already landing"))
                continue
            sev = SEV_CRITICAL if mode is Mode.LAND else SEV_WARNING
            what = "landing" if mode is Mode.LAND else "returning to launch"
            d.texts.append((sev, f"Failsafe: {cause}, {what}"))
            d.mode, d.reason = mode, cause
            self._landing = self._landing or mode is Mode.LAND
        return d
