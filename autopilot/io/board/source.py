"""BoardSource: a real flight controller's normal streams (and a DVL's) as the autopilot's SensorSource.

`hil-autopilot --sensors fc:LINK[,profile=ardusub|px4][,imu=NAME][,baro=N][,nav=dvl|board][,attitude=board]`
reads the board of autopilot.io.board.profiles over a BoardLink (autopilot.io.board.link) instead of the
simulator's HIL link. Each poll:

- decodes the profile's streams and the DVL's messages (autopilot.io.board.decode, pure) into ImuSample,
  PressureSample and NavFixSample (the DVL through autopilot.io.board.dvl, PX4's ODOMETRY directly), their
  times mapped onto the host's monotonic clock, one BoardClock (autopilot.io.board.clock) per time base:
  the board's boot time (every stream of system/component S/C), and each DVL message type's own (the Water
  Linked driver stamps them from three different clocks, or not at all: those take their arrival time);
- feeds the TIMESYNC answers to the board's clock, and re-requests every stream after the board rebooted
  (its boot time went backwards);
- hands a down-looking DISTANCE_SENSOR on as a RangeSample (the estimator's bottom-relative depth,
  autopilot.estimation.navigation.update_range_down);
- ends the batch with a SensorFrame at the newest IMU sample's time (the loop's clock does not follow it:
  the control loop runs on its own clock at its own rate, autopilot.app, real time only);
- sends what is due: HEARTBEAT and TIMESYNC once per s, the stream requests of
  autopilot.io.board.streams.StreamMonitor.

Pre-arm (`pre_arm(now)`, registered by autopilot.assemble): the board's HEARTBEAT (seen in the last 3 s,
from the autopilot the profile expects) and every stream at its minimum rate, or which one is missing and
at what rate it arrives. Stale or missing streams then stop feeding samples, so the existing failsafes (IMU
lost, pressure lost, nav fix lost) act with their STATUSTEXTs.

attitude=board: the board's attitude (ATTITUDE / ATTITUDE_QUATERNION) goes into each nav fix's quaternion,
which the estimator blends in (autopilot.estimation.navigation, k_quat), instead of the DVL's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from autopilot.io.board.clock import BoardClock
from autopilot.io.board.decode import (
    SENSOR_ROTATION_DOWN,
    Attitude,
    Enclosure,
    GlobalPosition,
    Home,
    Range,
    imu_scale_known,
)
from autopilot.io.board.dvl import DvlFusion
from autopilot.io.board.link import BoardLink
from autopilot.io.board.profiles import DVL_STREAMS, BoardProfile
from autopilot.io.board.streams import StreamMonitor
from autopilot.io.samples import ImuSample, NavFixSample, PressureSample, RangeSample, SensorFrame
from common.geo import GeoOrigin

HEARTBEAT_PERIOD_S = 1.0  # ours to the board (a GCS's rate; ArduSub's GCS failsafe waits 5 s by default)
TIMESYNC_PERIOD_S = 1.0
HEARTBEAT_TIMEOUT_S = 3.0  # no board HEARTBEAT for this long: pre-arm says so (3 missed at 1 Hz)
ATTITUDE_MAX_AGE_S = 0.5  # attitude=board: a board attitude older than this is not put into a fix
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE = 18, 8, 4
MAV_COMP_ID_AUTOPILOT1 = 1
AUTOPILOT_NAMES = {3: "ArduPilot", 12: "PX4", 8: "none"}


def parse_sensors(spec: str) -> tuple[str, dict[str, str]]:
    """`fc:LINK[,key=value...]` -> (LINK, options). ValueError (one line) for another form or a bad key."""
    text = str(spec).strip()
    if not text.startswith("fc:"):
        raise ValueError(f"--sensors {spec!r}: expected hil or fc:LINK[,profile=ardusub|px4] "
                         "(e.g. fc:serial:/dev/ttyACM0:115200,profile=ardusub)")  # fmt: skip
    link, *opts = text[3:].split(",")
    options: dict[str, str] = {}
    allowed = {"profile", "imu", "baro", "attitude", "nav"}
    for o in opts:
        key, sep, val = o.partition("=")
        if not sep or key not in allowed:
            raise ValueError(
                f"--sensors: option {o!r} is not one of {', '.join(sorted(allowed))} (key=value)"
            )
        options[key] = val
    if options.get("attitude", "filter") not in ("filter", "board"):
        raise ValueError("--sensors: attitude=filter (our estimator, default) or attitude=board")
    if "baro" in options and not options["baro"].isdigit():
        raise ValueError(f"--sensors: baro={options['baro']} must be 1, 2 or 3")
    if not link:
        raise ValueError("--sensors fc: needs a link, e.g. fc:serial:/dev/ttyACM0:115200")
    return link, options


class BoardSource:
    """SensorSource over a BoardLink (module docstring). `clock`: the host's monotonic clock (s)."""

    def __init__(
        self,
        link: BoardLink,
        profile: BoardProfile,
        attitude_from_board: bool = False,
        depth_of: Callable[[], float | None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link = link
        self.endpoint = link.endpoint
        self.peer = "the flight controller"
        self.profile = profile
        self.attitude_from_board = attitude_from_board
        self.monitor = StreamMonitor(profile)
        self.dvl = DvlFusion(depth_of=depth_of)
        self._clock = clock
        self._streams = profile.by_name()
        self._dvl_streams = {s.name: s for s in DVL_STREAMS}
        self._clocks: dict[tuple, BoardClock] = {}
        self.board_sysid: int | None = None
        self.board_autopilot: int | None = None
        self.board_type: int | None = None
        self._heartbeat_t = -math.inf
        self._sent_hb = self._sent_sync = -math.inf
        self._board_q: tuple[float, object] | None = None  # (host t, q) of the board's attitude
        self.enclosure_pa: float | None = None
        self.board_home: GeoOrigin | None = None  # nav=board: the board's origin, its estimate's NED origin
        self._origin_known = False
        self._connects = 0
        self.reboots = 0
        self.refused = 0  # messages of unknown scale (PX4's RAW_IMU) or refused by a decoder
        self.syncs = 0

    # -- SensorSource
    @property
    def connected(self) -> bool:
        return self.link.connected

    def connect(self, timeout_s: float) -> None:
        self.link.connect(timeout_s)
        if self._connects:
            self.link.counters.reconnects += 1
        self._connects += 1
        self.monitor.restart()
        self._sent_hb = self._sent_sync = -math.inf
        self._send_due(self._clock())

    def fds(self) -> list[int]:
        fd = self.link.fileno()
        return [fd] if fd >= 0 else []

    def poll(self, now: float) -> list:
        host = self._clock()
        out: list = []
        for msg in self.link.poll():
            self._dispatch(msg, host, out)
        if self.link.connected:
            self._send_due(host)
        if len(out) > 1:
            out.sort(key=_time_of)
        imu_t = [s.t for s in out if isinstance(s, ImuSample)]
        if imu_t:
            out.append(SensorFrame(imu_t[-1], round(imu_t[-1] * 1e6)))
        return out

    def counters(self) -> dict:
        c = self.link.counters
        return {
            "messages": c.messages,
            "bad_bytes": c.bad_bytes,
            "unknown": c.unknown,
            "reconnects": c.reconnects,
            "sent": c.sent,
            "send_errors": c.send_errors,
            "clock_jumps": sum(k.jumps for k in self._clocks.values()),
            "board_reboots": self.reboots,
            "timesyncs": self.syncs,
            "refused": self.refused,
            "dvl_fixes": self.dvl.fixes,
            "dvl_rejected": self.dvl.rejected,
            "altitude_m": self.dvl.altitude_m,
            "stream_requests": self.monitor.requests_sent,
            "group_requests": self.monitor.group_requests_sent,
        }

    def close(self) -> None:
        self.link.close()

    # -- pre-arm and status
    def pre_arm(self, now: float | None = None) -> str | None:
        """None when the board and its streams are healthy, else the reasons ("; "-joined)."""
        now = self._clock() if now is None else now
        out = []
        if now - self._heartbeat_t > HEARTBEAT_TIMEOUT_S:
            out.append(f"board: no HEARTBEAT from the flight controller on {self.endpoint}")
        elif self.board_autopilot != self.profile.autopilot:
            got = AUTOPILOT_NAMES.get(self.board_autopilot, str(self.board_autopilot))
            want = AUTOPILOT_NAMES.get(self.profile.autopilot, str(self.profile.autopilot))
            out.append(f"board: HEARTBEAT says {got}, profile {self.profile.name} expects {want}")
        out += self.monitor.problems(now)
        if "origin" in {s.role for s in self.profile.streams} and self.board_home is None:
            out.append("board: no GPS_GLOBAL_ORIGIN yet (its position estimate has no origin)")
        return "; ".join(out) or None

    def status_fields(self, now: float | None = None) -> str:
        """The board in the autopilot's status line (and so in `hil up`'s, hil.run.supervisor):
        'board=STATE board_hb=AGEs board_link=LINK board_rates=ROLE:HZ,...'. STATE: ok (pre-arm passes),
        no-link, no-heartbeat, or degraded (pre-arm names why); AGE: s since its last HEARTBEAT (- before
        one); the rates (Hz) of the streams pre-arm checks and of the board's nav fix (nav=board, PX4's
        ODOMETRY), by role (imu, pressure, nav)."""
        now = self._clock() if now is None else now
        age = now - self._heartbeat_t
        if not self.link.connected:
            state = "no-link"
        elif age > HEARTBEAT_TIMEOUT_S:
            state = "no-heartbeat"
        else:
            state = "ok" if self.pre_arm(now) is None else "degraded"
        rates = self.monitor.rates(now)
        shown = [s for s in self.profile.streams if s.min_hz > 0 or s.role == "nav"]
        roles = [s.role if [t.role for t in shown].count(s.role) == 1 else s.name for s in shown]
        text = ",".join(f"{r}:{rates.get(s.name, 0.0):.0f}" for r, s in zip(roles, shown, strict=True))
        hb = f"{age:.1f}s" if math.isfinite(age) else "-"
        return f"board={state} board_hb={hb} board_link={self.endpoint} board_rates={text or '-'}"

    def stream_rates(self, now: float | None = None) -> dict[str, float]:
        """Achieved rate (Hz) of every stream seen or wanted (for status lines and hil doctor)."""
        return self.monitor.rates(self._clock() if now is None else now)

    # -- receiving
    def _clock_of(self, key: tuple) -> BoardClock:
        c = self._clocks.get(key)
        if c is None:
            c = self._clocks[key] = BoardClock()
        return c

    def _dispatch(self, msg, host: float, out: list) -> None:
        name = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if name == "HEARTBEAT":
            self._heartbeat(msg, src, host)
            return
        if name == "COMMAND_ACK":
            if int(msg.command) == MAV_CMD_SET_MESSAGE_INTERVAL:
                self.monitor.on_ack(int(msg.result))
            return
        if name == "TIMESYNC":
            self._timesync(msg, src, host)
            return
        s = self._streams.get(name)
        dvl = s is None
        if dvl:
            s = self._dvl_streams.get(name)
            if s is None:
                return
        self.monitor.arrived(name, host)
        if s.role == "imu" and not imu_scale_known(name, self.board_autopilot):
            self.refused += 1
            return
        stamp = s.stamp(msg)
        if stamp is None:  # not stamped: its arrival, on a clock of its own (monotonic like the others)
            t = self._clock_of((*src, name, "arrival")).observe(host, host)
        else:
            clock = self._clock_of((*src, name) if dvl else src)
            jumps = clock.jumps
            t = clock.observe(stamp, host)
            if clock.jumps != jumps and not dvl:  # the board's boot time went back: it rebooted
                self.reboots += 1
                self.monitor.restart()
        if s.decode is None:
            return
        try:
            records = s.decode(msg, t)
        except (TypeError, ValueError, AttributeError):
            self.refused += 1
            return
        for rec in records:
            self._route(rec, s.role, host, out)

    def _route(self, rec, role: str, host: float, out: list) -> None:
        if isinstance(rec, (ImuSample, PressureSample)):
            out.append(rec)
        elif isinstance(rec, NavFixSample):
            out.append(self._with_attitude(rec, host))
        elif isinstance(rec, Attitude):
            if role == "attitude":
                self._board_q = (host, rec.q)
                self.dvl.set_attitude(rec.q)
        elif isinstance(rec, Enclosure):
            self.enclosure_pa = rec.pressure_pa
        elif isinstance(rec, Home):  # the EKF origin (fixed), else the first home (ArduPilot moves it)
            if role == "origin" and not self._origin_known:
                self._origin_known = True
                self.board_home = GeoOrigin(rec.lat_deg, rec.lon_deg, rec.alt_m)
            elif role == "home" and self.board_home is None:
                self.board_home = GeoOrigin(rec.lat_deg, rec.lon_deg, rec.alt_m)
        elif isinstance(rec, GlobalPosition):
            out += self._global_fix(rec, host)
        elif isinstance(rec, Range):  # the altitude above the bottom: to the estimator (and the counters)
            self.dvl.feed(rec)
            if rec.orientation == SENSOR_ROTATION_DOWN:
                out.append(RangeSample(rec.t, rec.distance_m, rec.sigma_m))
        else:  # DVL records
            out.extend(self._with_attitude(f, host) for f in self.dvl.feed(rec))

    def _global_fix(self, rec: GlobalPosition, host: float) -> list:
        """nav=board: the board's position in NED from its origin (our origin stands for the board's), as a
        position-only fix: our filter makes the velocity from it and the IMU. GLOBAL_POSITION_INT's velocity
        is not taken: from ArduSub SITL (GPS fused by EKF3) it disagreed with the truth by 0.3 m/s rms (up to
        0.58 m/s) and as much with the rate of change of its own position, while that position was within
        0.03-0.04 m rms of the truth (docs/hardware.md); fused at the nav fix's 0.02 m/s it steered our
        velocity estimate, and the mission overshot by up to 1 m. Nothing before the origin is known. The
        fix's depth is our pressure depth (depth_of) when known: the board's relative altitude is on its own
        reference (ArduSub SITL's read 0.02 m with its Bar30 at 0.65 m), the water sensor is the same."""
        home = self.board_home
        if home is None:
            self.refused += 1
            return []
        n, e, _ = home.to_ned(rec.lat_deg, rec.lon_deg, home.alt_m)
        z = self.dvl.depth_of() if self.dvl.depth_of is not None else None
        z = z if z is not None and math.isfinite(z) else -rec.rel_alt_m
        fix = NavFixSample(rec.t, np.array((n, e, z)), None, None)
        return [self._with_attitude(fix, host)]

    def _with_attitude(self, fix: NavFixSample, host: float) -> NavFixSample:
        if not self.attitude_from_board:
            return fix
        q = self._board_q
        fresh = q is not None and host - q[0] <= ATTITUDE_MAX_AGE_S
        return NavFixSample(fix.t, fix.pos_ned, fix.vel_body, list(q[1]) if fresh else None)

    def _heartbeat(self, msg, src: tuple, host: float) -> None:
        if int(msg.autopilot) == MAV_AUTOPILOT_INVALID or src[1] != MAV_COMP_ID_AUTOPILOT1:
            return  # a GCS, a companion or a peripheral, not the flight controller
        if self.board_sysid is not None and src[0] != self.board_sysid:
            return  # another vehicle on the same router
        self.board_sysid = src[0]
        self.board_autopilot, self.board_type = int(msg.autopilot), int(msg.type)
        self._heartbeat_t = host

    def _timesync(self, msg, src: tuple, host: float) -> None:
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:  # the board asks: answer with our time (ArduPilot and PX4 both send these)
            self.link.send(apm.MAVLink_timesync_message(round(host * 1e9), ts1))
            return
        if self.board_sysid is not None and src[0] != self.board_sysid:
            return
        # our request's ts1 is our monotonic time in ns; tc1 the board's time (ns on its boot clock)
        if self._clock_of(src).observe_sync(tc1 * 1e-9, ts1 * 1e-9, host):
            self.syncs += 1

    # -- sending
    def _send_due(self, host: float) -> None:
        link = self.link
        if host - self._sent_hb >= HEARTBEAT_PERIOD_S:
            self._sent_hb = host
            link.send(apm.MAVLink_heartbeat_message(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))  # fmt: skip
        if host - self._sent_sync >= TIMESYNC_PERIOD_S:
            self._sent_sync = host
            link.send(apm.MAVLink_timesync_message(0, round(host * 1e9)))
        streams, groups = self.monitor.due(host)
        target = self.board_sysid or 1
        for s in streams:
            link.send(apm.MAVLink_command_long_message(
                target, MAV_COMP_ID_AUTOPILOT1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                float(s.msg_id), 1e6 / s.rate_hz, 0.0, 0.0, 0.0, 0.0, 0.0))  # fmt: skip
        for stream_id, hz in groups:
            link.send(apm.MAVLink_request_data_stream_message(target, MAV_COMP_ID_AUTOPILOT1, stream_id,
                                                                round(hz), 1))  # fmt: skip


def _time_of(sample) -> float:
    return sample.t
