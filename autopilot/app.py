"""The autopilot process's loop: sensor source -> AutopilotCore step -> actuator sinks -> GCS face.

    SensorSource (HIL link, TCP 4560)  --samples-->  AutopilotCore  --commands-->  ActuatorSinks (RawCommand)
    <--answer (HIL_ACTUATOR_CONTROLS)--                              <--esc.Status (EscFeedback)--
    GCS UDP 14550/14540  <-> GcsServer (Commander, params, missions, telemetry)

The parts are built by autopilot.assemble; what differs by vehicle kind is the kind profile's
(autopilot.kinds.profile).

Timing:
- lockstep: the source's sensor time (SensorFrame, HIL_SENSOR.time_usec) is the clock. Every frame is answered
  (HIL_ACTUATOR_CONTROLS, time_usec echoed, LOCKSTEP); on control periods (every 1/loop_rate of sensor time)
  the core steps first and the commands go to the sinks (one RawCommand, flagged CAN_SENT:
  bridge.mavlink.hil_contract).
- real time: a deadline-based fixed-rate loop on the monotonic clock (FixedRateScheduler semantics, but
  waiting in select() so sensor and GCS traffic is served while waiting). Each control step is also answered
  (no LOCKSTEP bit) with the time_usec of the newest sensor frame used, so the simulator can measure
  sensor-to-command latency and can take the commands when told to.
"""

from __future__ import annotations

import gc
import json
import math
import select
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.assemble import Parts, assemble
from autopilot.gcs.params import write_json_atomic
from autopilot.io.intake import SensorIntake
from autopilot.io.samples import SensorFrame
from autopilot.kinds.profile import MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING, LoopFacts
from autopilot.status_view import build_view
from autopilot.timing import SensorPhaseLock, TickStats
from bridge.mavlink.hil_contract import LOCKSTEP
from common.kernel_census import KernelCensus, late_notice

GCS_POLL_PERIOD_S = 0.004
VIEW_MAX_AGE_S = 0.1  # rebuild the GCS view at least this often (s) even when no stream is due
# real time: GCS and CAN servicing (view, telemetry, ESC Status decoding: up to a few ms in bursts) is
# deferred while the next control tick is this close, so it runs after the tick instead of delaying it
SERVICE_GUARD_S = 0.002
CAN_POLL_PERIOD_S = 0.004  # the bus is read this often (only ESC telemetry comes back: GCS streams <= 5 Hz)
CAN_RX_BUDGET_S = 0.001  # and for at most this long per read: a flooded bus costs the loop <= 25 % of a core
# lockstep: the bus is read once per sensor frame, on its sensor time, at most this many frames (a frame
# count, not a wall-clock budget: what the autopilot sees at step k depends on sim time only)
LOCKSTEP_CAN_MAX_FRAMES = 2048
LIVE_STATS_PERIOD_S = 1.0  # --stats-file: the live figures are rewritten (atomically) this often, wall s


@dataclass
class AppConfig:
    """Command-line settings of the autopilot process."""

    vehicle: str = "bluerov2-heavy"
    hil: str = "tcp:127.0.0.1:4560"
    bus: str = "mcast:0"  # 'none' = HIL_ACTUATOR_CONTROLS only
    output: str = "can"  # can | mavlink | pwm (thruster commands path; pwm: through the board, --sensors fc:)
    sensors: str = "hil"  # hil (the HIL link, --hil) or fc:LINK[,profile=...] (autopilot.io.board)
    lockstep: bool = False
    # None: the vehicle kind's rate and baseline (autopilot.control.registry, autopilot.core)
    loop_rate_hz: float | None = None
    controller: str | None = None
    personality: str = "px4"
    gcs: list[str] = field(default_factory=lambda: ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"])
    param_file: str | None = None
    node_id: int = 10  # the autopilot's DroneCAN node id (ArduPilot's default too)
    status_every_s: float = 0.0  # print a status line this often (wall s); 0 = never
    duration_s: float | None = None  # stop after this much loop time (s)
    connect_timeout_s: float = 30.0  # give up when the simulator is not reachable for this long (0 = never)
    phase_lock: bool = True  # real time: lock control ticks just after HIL_SENSOR arrivals (autopilot.timing)
    lockstep_every: int = 1  # lockstep: 1 = answer every HIL_SENSOR (PX4 protocol); > 1 = the simulator
    # waits only every N steps (vehicle-sim --lockstep-every N): answer control steps only
    stats_file: str | None = None  # at exit write the loop's timing figures (JSON) here
    signing_key_file: str | None = None  # MAVLink 2 signing key (hex, base64 or passphrase); see gcs.signing
    gcs_clock: str = "wall"  # the GCS face's streams and GCS-loss age: "wall" or "sim" (autopilot.gcs.server)


class AutopilotApp:
    """The loop over the parts of autopilot.assemble (given, or built from `config`); no numerics here."""

    def __init__(self, config: AppConfig, parts: Parts | None = None) -> None:
        self.config = config
        p = self.parts = parts or assemble(config)
        self.vehicle, self.profile, self.commander, self.core = p.vehicle, p.profile, p.commander, p.core
        self.gcs, self.can_port, self.esc = p.gcs, p.can_port, p.esc
        self.source, self.sinks, self.answer = p.source, p.sinks, p.answer
        self.gcs.setpoint_handler = lambda msg: self.core.offboard.on_message(msg, self.loop_time())
        # lockstep: a frame whose control step is due reads the estimate (_on_frame); real time: none does
        reads = self.core.control_step_may_be_due if config.lockstep else None
        self.intake = SensorIntake(self.core, self.profile.gps_kwargs, self._on_frame, config.lockstep, reads)
        for name, check in self.profile.pre_arm_checks(lambda: self.intake.leak):
            self.commander.add_pre_arm_check(name, check)
        self.last_sensor_us, self.last_sensor_t = 0, math.nan  # the newest SensorFrame
        self.overruns = 0
        self._census: KernelCensus | None = None  # taken at READY (run)
        self.tick_stats = TickStats(1.0 / config.loop_rate_hz, skip=round(2.0 * config.loop_rate_hz))
        self.phase_lock = SensorPhaseLock() if config.phase_lock and not config.lockstep else None
        self._last_step = None
        self._stop = False
        self._t0 = self._last_status = time.monotonic()
        self._last_gcs = self._last_can = self._last_view = self._last_live_stats = -math.inf
        self._can_read_due = True  # lockstep: read the CAN socket at the next frame (none since our answer)
        # _fds: the GCS endpoint list and count it was built for, its serial ports (their descriptors can
        # change), the descriptors the lists were built from, and the lists (without, with the GCS's)
        self._fd_eps: object = None
        self._fd_neps = -1
        self._fd_movable: list = []
        self._fd_key: tuple | None = None
        self._fd_lists: tuple[list[int], list[int]] = ([], [])

    def loop_time(self) -> float:
        """The autopilot's clock (s), the one its time_boot_ms reports and control steps run on: the
        source's sensor time in lockstep, monotonic time since start-up in real time."""
        if self.config.lockstep:
            return self.last_sensor_t if math.isfinite(self.last_sensor_t) else 0.0
        return time.monotonic() - self._t0

    # -- sensor frames and control ------------------------------------------------------------------------
    def _on_frame(self, s: SensorFrame) -> None:
        """The end of a sensor instant: the clock moves; in lockstep, step when due and answer."""
        t = s.t
        if self.config.lockstep and self.can_port is not None:
            # lockstep: the bus is read on sensor time, before this step's control: the simulator sends step
            # k's esc.Status before HIL_SENSOR k+1 and waits for our answer, so this read sees exactly the
            # frames of the steps before (on the wall clock, _service, what a step sees would depend on the
            # machine's timing). The socket is read at the first frame after each answer only (the simulator
            # puts frames on the bus only between our answer and its next HIL_SENSOR), whatever the TCP
            # reads' grouping; later frames dispatch what is queued and run the tickers.
            wire = "once" if self._can_read_due else "none"
            self._can_read_due = False
            self.can_port.poll(t, max_frames=LOCKSTEP_CAN_MAX_FRAMES, wire=wire)
        self.last_sensor_us = s.time_usec
        self.last_sensor_t = t
        if self.phase_lock is not None:
            self.phase_lock.on_sensor(s.time_usec, time.monotonic())
        if self.config.lockstep:
            flags = LOCKSTEP
            due = self.core.control_due(t)
            if due:
                flags |= self._control_step(t)
            if due or self.config.lockstep_every <= 1:
                out = self._last_step.commands if self._last_step is not None else []
                self.answer.send(s.time_usec, out, flags)
                self._can_read_due = True

    # -- control -----------------------------------------------------------------------------------
    def _control_step(self, t: float) -> int:
        """Failsafes, the core at loop time t, the GCS notices, the sinks; returns the sinks' flags."""
        last = self._last_step.commands if self._last_step is not None else None
        it = self.intake
        gcs_last = self.gcs.gcs_heartbeat_ref(time.monotonic(), t)  # gcs_heartbeat_t on the wall clock
        facts = LoopFacts(gcs_last, it.last, it.leak, self.overruns, last)
        self.profile.failsafe_step(t, facts)
        step = self._last_step = self.core.step(t)
        for seq in step.reached:
            self.gcs.mission_item_reached(seq)
        if step.finished:
            self.gcs.statustext(MAV_SEVERITY_INFO, "Mission finished")
        name = self.core.config.controller
        for text in step.warnings:  # e.g. an adaptive state held by its projection
            self.gcs.statustext(
                MAV_SEVERITY_WARNING, text if text.startswith(f"{name}:") else f"{name}: {text}"
            )
        for text in step.notices:  # e.g. offboard set-points lost
            self.gcs.statustext(MAV_SEVERITY_WARNING, text)
        self.profile.after_step(step)
        flags = 0
        for sink in self.sinks:
            flags = sink.send(self.last_sensor_us, step.commands, flags)
        return flags

    def _view(self):
        return build_view(
            self.core,
            self.commander,
            self.profile,
            self.esc,
            int(self.loop_time() * 1000),
            self._last_step,
            self.intake.seen,
        )

    # -- main loop ------------------------------------------------------------------------------------------
    def request_stop(self, *_args) -> None:
        self._stop = True

    def _fds(self, gcs: bool = True) -> list[int]:
        """Descriptors to wait on: the source's, the CAN bus (real time only), (gcs=True) the GCS sockets.
        The lists are built again only when a descriptor changed (a reconnect, a reopened serial port,
        another set of GCS endpoints), not for every wait."""
        eps = self.gcs.link.endpoints
        if eps is not self._fd_eps or len(eps) != self._fd_neps:  # the GCS endpoints: UDP sockets stay put
            self._fd_eps, self._fd_neps = eps, len(eps)
            self._fd_movable = [e for e in eps if not isinstance(e.sock, socket.socket)]  # serial ports
            self._fd_key = None
        movable = [e.sock.fileno() for e in self._fd_movable] if self._fd_movable else None
        key = (self.source.fds(), movable)
        if key != self._fd_key:
            self._fd_key = key
            own = list(key[0])
            # lockstep reads the bus only on sensor time (_on_frame): its traffic need not wake the loop
            if self.can_port is not None and not self.config.lockstep:
                own.append(self.can_port.fileno() if hasattr(self.can_port, "fileno") else -1)
            self._fd_lists = (
                [fd for fd in own if fd >= 0],
                [fd for fd in own + [e.sock.fileno() for e in eps] if fd >= 0],
            )
        return self._fd_lists[1 if gcs else 0]

    def _service(self, now: float) -> None:
        if (
            self.can_port is not None
            and not self.config.lockstep
            and now - self._last_can >= CAN_POLL_PERIOD_S
        ):
            self._last_can = now
            self.can_port.poll(now, deadline=time.monotonic() + CAN_RX_BUDGET_S)
        # every GCS_POLL_PERIOD_S wall s, and on a sim-time face when a stream is due on sim time too (the
        # loop's time is read only for a poll or a sim-time face: most passes of the loop do neither)
        gcs = self.gcs
        due = now - self._last_gcs >= GCS_POLL_PERIOD_S
        sim_now = self.loop_time() if due or gcs.sim_clock else math.nan
        if due or (gcs.sim_clock and gcs.sim_poll_due(sim_now)):
            self._last_gcs = now
            if self.commander.home is None and self.profile.position_source in self.intake.seen:
                o = self.core.config.origin
                self.commander.set_home(o.lat_deg, o.lon_deg, o.alt_m)
            # the view (estimator, ESC telemetry, controller figures) only when a stream goes out now or the
            # last one is stale: most 4 ms polls only receive, and REQUEST_MESSAGE answers use the last view
            snow = self.gcs.stream_now(now, sim_now)  # = now on the GCS face's default wall clock
            fresh = self.gcs.scheduler.any_due(snow) or snow - self._last_view >= VIEW_MAX_AGE_S
            if fresh:
                self._last_view = snow
            self.gcs.poll(now, self._view() if fresh else None, sim_now)
        if self.config.status_every_s and now - self._last_status >= self.config.status_every_s:
            self._last_status = now
            print(self.status_line(), flush=True)
        if self.config.stats_file and now - self._last_live_stats >= LIVE_STATS_PERIOD_S:
            self._last_live_stats = now
            self._write_stats(self.live_stats(now), fsync=False)

    def status_line(self) -> str:
        eta, _ = self.core.estimator.estimate()
        c, src = self.commander, self.source.counters()
        depth = eta[2] if all(math.isfinite(float(v)) for v in eta) else math.nan
        return (
            f"autopilot: t={self.last_sensor_t:8.2f}s mode={c.mode.value} armed={int(c.armed)} "
            f"depth={depth:6.2f}m steps={self.core.steps} overruns={self.overruns} "
            f"tick_late_p99={self.tick_stats.recent_p99_ms():.2f}ms "
            f"hil_msgs={src['messages']} hil_bad={src['bad_bytes'] + self.intake.bad_values} "
            f"mission={c.mission_current}/{len(c.mission)} "
            f"failsafe={','.join(self.profile.decision.active) or '-'}"
            + ("" if self.esc is None else " " + self.esc.status_fields())
            + (f" {board()}" if (board := getattr(self.source, "status_fields", None)) else "")
        )

    def _connect_first(self) -> None:
        """Connect the sensor source, serving the GCS face meanwhile (a GCS sees the vehicle, unhealthy,
        while the simulator or the flight controller is not up yet). HilLinkError after `connect_timeout_s`
        (0: never give up)."""
        start = time.monotonic()
        said = False
        while not self._stop:
            try:
                self.source.connect(timeout_s=0.5)
                return
            except RuntimeError:
                waited = time.monotonic() - start
                if self.config.connect_timeout_s and waited >= self.config.connect_timeout_s:
                    raise
                if not said:
                    print(f"autopilot: waiting for {self.source.peer} at {self.source.endpoint}", flush=True)
                    said = True
                self._service(time.monotonic())

    def run(self) -> int:
        self._connect_first()
        if self._stop:
            self.close()
            return 0
        mode = "lockstep" if self.config.lockstep else f"real time {self.config.loop_rate_hz:g} Hz"
        print(
            f"autopilot: vehicle {self.vehicle.name}, controller {self.core.config.controller}, {mode}",
            flush=True,
        )
        print(
            f"autopilot: HIL {self.source.endpoint}; CAN {self.config.bus} (node {self.config.node_id}); "
            f"GCS {', '.join(self.config.gcs)}; personality {self.config.personality}",
            flush=True,
        )
        print("autopilot: READY", flush=True)
        self._census = KernelCensus()  # every kernel the loop calls is warm by now: late() names a miss
        gc.collect()
        gc.freeze()  # startup objects leave the collector's scans: shorter GC pauses inside the loop
        self._cpu0 = time.process_time()
        self._loop(1.0 / self.config.loop_rate_hz)
        self._report_timing()
        self.close()
        return 0

    def _loop(self, period: float) -> None:
        """Wait on the descriptors, feed the source's samples, tick (real time), service the GCS and CAN."""
        lockstep, source = self.config.lockstep, self.source
        next_tick = time.monotonic() + period
        start = self.intake.loop_start = time.monotonic()
        while not self._stop:
            now = time.monotonic()
            if self.config.duration_s is not None and now - start >= self.config.duration_s:
                break
            if not source.connected:
                try:
                    source.connect(timeout_s=1.0)
                    self._can_read_due = True
                except Exception:
                    self._service(now)
                    continue
            timeout = 0.02 if lockstep else max(0.0, min(next_tick - now, GCS_POLL_PERIOD_S))
            guarded = not lockstep and next_tick - now <= SERVICE_GUARD_S
            # GCS sockets wake us only when their poll is due: a flood must not spin this loop in between
            gcs_wait = self._last_gcs + GCS_POLL_PERIOD_S - now
            if gcs_wait > 0:
                timeout = min(timeout, gcs_wait)
            try:  # just before a tick only the source wakes us (the rest waits until after the tick)
                select.select(source.fds() if guarded else self._fds(gcs=gcs_wait <= 0), [], [], timeout)
            except (OSError, ValueError):
                time.sleep(0.001)
            self.intake.feed(source.poll(now))
            now = time.monotonic()
            if not lockstep and now >= next_tick:
                scheduled = next_tick
                lateness = self.tick_stats.tick(now, scheduled)
                if lateness >= period:
                    self.overruns += 1
                    next_tick += period * math.floor(lateness / period)
                t = now - self._t0  # = loop_time(): the clock of time_boot_ms and of stamped set-points
                flags = self._control_step(t)
                self.answer.send(self.last_sensor_us, self._last_step.commands, flags)
                self.tick_stats.work(control_s=time.monotonic() - now)
                next_tick += period
                if self.phase_lock is not None:
                    next_tick += self.phase_lock.correction(scheduled)
                now = time.monotonic()
            if lockstep or next_tick - now > SERVICE_GUARD_S:
                self._service(now)
                if not lockstep:
                    self.tick_stats.work(service_s=time.monotonic() - now)

    def timing_stats(self) -> dict:
        """Real-time loop figures: ticks, overruns, tick lateness and interval deviation (ms)."""
        out = self.tick_stats.summary()
        out["loop_mode"] = "lockstep" if self.config.lockstep else "realtime"  # "mode" is the flight mode
        out["phase_lock"] = self.phase_lock is not None
        out["cpu_s"] = time.process_time() - getattr(self, "_cpu0", 0.0)
        out["late_kernels"] = self._census.late() if self._census is not None else []
        if self.phase_lock is not None:
            out["phase_error_ms"] = self.phase_lock.last_error_s * 1e3
        return out

    def live_stats(self, now: float) -> dict:
        """Cheap running figures (no percentiles), rewritten into the stats file every LIVE_STATS_PERIOD_S so
        a crash loses at most that much: wall s since start, control steps, real-time ticks and overruns,
        link and bus error counters (HIL bad bytes/values, GCS bad packets, CAN decoder and bus counters)."""
        link, src = self.gcs.link.stats, self.source.counters()
        out = {
            "final": False,
            "wall_s": now - self._t0,
            "loop_t_s": self.last_sensor_t if math.isfinite(self.last_sensor_t) else None,
            "steps": self.core.steps,
            "ticks": self.tick_stats.ticks,
            "overruns": self.tick_stats.overruns,
            "armed": bool(self.commander.armed),
            "mode": self.commander.mode.value,
            "hil_messages": src["messages"],
            "hil_bad_bytes": src["bad_bytes"],
            "hil_bad_values": self.intake.bad_values,
            "hil_reconnects": src["reconnects"],
            "gcs_rx_packets": link.rx_packets,
            "gcs_rx_messages": link.rx_messages,
            "gcs_rx_bad": link.rx_bad,
            "gcs_rx_unknown": link.rx_unknown,
            "gcs_handler_errors": self.gcs.stats.handler_errors,
        }
        if self.can_port is not None:
            out["can_decoder"] = dict(self.can_port.counters)
            out["can_bus"] = dict(self.can_port.bus.counters)
        return out

    def _write_stats(self, stats: dict, fsync: bool = True) -> None:
        try:
            write_json_atomic(Path(self.config.stats_file), stats, fsync=fsync)
        except (OSError, ValueError) as e:
            print(f"autopilot: cannot write {self.config.stats_file}: {e}", flush=True)

    def _report_timing(self) -> None:
        """One line `autopilot: timing {json}` on stdout (and the stats file if configured)."""
        stats = self.timing_stats()
        print(f"autopilot: timing {json.dumps(stats)}", flush=True)
        if line := late_notice("autopilot", stats["late_kernels"]):
            print(line, flush=True)
        print(f"autopilot: offboard {json.dumps(self.core.offboard.counters())}", flush=True)
        if self.config.stats_file:
            self._write_stats({**self.live_stats(time.monotonic()), **stats, "final": True})

    def close(self) -> None:
        self.source.close()
        self.gcs.close()
        if self.can_port is not None:
            self.can_port.close()
