"""GcsServer: the autopilot's MAVLink vehicle face, driven by the main loop without threads.

    server = GcsServer(GcsConfig(endpoints=["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"],
                                 personality="px4", param_file="params.json"))
    server.params.add_controller(controller)          # gains as MAVLink params
    server.commander.add_pre_arm_check("nav", check)   # callables returning None or a reason
    every step: server.poll(now, view, sim_now)        # now: monotonic s; view: VehicleView

`poll` reads every socket with select timeout 0, answers commands / mission / params / ping / timesync /
FTP, resends stalled mission requests and sends the telemetry that is due.

Clocks (GcsConfig.clock): "wall" (default) runs everything on `now`, the monotonic clock. "sim" is what PX4
SITL does in lockstep: the streams (HEARTBEAT included) are due on `sim_now`, the loop's sensor time, so
a GCS sees 1 heartbeat and 20 ATTITUDE per simulated second however fast the lockstep runs, and the
GCS-loss age (`gcs_heartbeat_ref`) counts simulated seconds. Two things stay on the wall clock because the
GCS does: a HEARTBEAT goes out at least every HEARTBEAT_KEEPALIVE_S wall s (MAVSDK drops a vehicle after
~3 wall s without one: a paused or slow simulator must not look like a lost link), and the GCS loss needs
the timeout to have passed in wall s too (a GCS heartbeats once per wall s: at 20x that is every 20
simulated s, which is not a lost link). Protocol timers (mission resends, notices) stay on `now`.

Bad input is counted in `stats` and never raises. With a signing key (GcsConfig.signing_key_file or
SETUP_SIGNING, see autopilot.gcs.signing) telemetry is signed and unauthenticated writes are dropped
unanswered.
The loop reads the Commander (armed, mode, mission, speed) and reports progress
with `mission_item_reached(seq)` and `statustext(...)`.
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.commander import Commander
from autopilot.gcs.commands import CAPABILITIES, FLIGHT_SW_VERSION, CommandHandler
from autopilot.gcs.link import UdpLink
from autopilot.gcs.mission_protocol import MissionProtocol, validate_item
from autopilot.gcs.mission_store import MissionStore, MissionStoreError, mission_path
from autopilot.gcs.params import ParamRegistry
from autopilot.gcs.personality import get_personality
from autopilot.gcs.signing import Signing
from autopilot.gcs.telemetry import MSG_NAMES, StreamScheduler, TelemetryBuilder
from autopilot.gcs.view import VehicleView
from autopilot.types import ParamError

M = mavlink
HEARTBEAT_ID = M.MAVLINK_MSG_ID_HEARTBEAT
DEFAULT_ENDPOINTS = ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"]
PARAMS_PER_POLL = 40
PARAM_VALUE_BYTES = 37  # a PARAM_VALUE frame: 25-byte payload + MAVLink 2 header 10 + CRC 2 (unsigned)
MAX_STATUSTEXT = 200  # chars; longer texts are cut (4 STATUSTEXT chunks)
SIGNING_NOTICE_PERIOD_S = 10.0  # at most one "ignored unsigned messages" STATUSTEXT per this many s
RX_BUDGET_S = 0.0015  # reading and parsing per poll stops after this long (a flood waits in the socket)
# clock "sim": a HEARTBEAT at least this often in wall s (MAVSDK's connection timeout is ~3 s, QGC's 3.5 s:
# one per wall second is what a real vehicle sends, so a paused simulator keeps the link up)
HEARTBEAT_KEEPALIVE_S = 1.0
CLOCKS = ("wall", "sim")

# MAVLink FTP (we have no file system to offer: every request gets a NAK so clients fall back at once)
FTP_OP_TERMINATE, FTP_OP_RESET, FTP_OP_ACK, FTP_OP_NAK = 1, 2, 128, 129
FTP_ERR_FAIL, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 1, 7, 10
FTP_OP_LIST, FTP_OP_OPEN_RO, FTP_OP_READ, FTP_OP_BURST = 3, 4, 5, 15
MISSION_MSGS = {
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT",
    "MISSION_ACK",
}


@dataclass
class GcsConfig:
    endpoints: list[str] = field(default_factory=lambda: list(DEFAULT_ENDPOINTS))
    personality: str = "px4"
    sysid: int = 1
    compid: int = M.MAV_COMP_ID_AUTOPILOT1
    mav_type: int = M.MAV_TYPE_SUBMARINE
    vehicle_kind: str = "underwater"  # or "multicopter" (PX4 AUTO.TAKEOFF / AUTO.LAND modes)
    param_file: str | Path | None = None
    rates_hz: dict[str, float] | None = None  # None = telemetry.DEFAULT_RATES_HZ
    # MAVLink 2 signing (autopilot.gcs.signing): a key file that must exist (SETUP_SIGNING rewrites it);
    # without one, a key set by SETUP_SIGNING is kept in `<param_file>.signing-key` (memory only if no
    # param file) and loaded from there at the next start.
    signing_key_file: str | Path | None = None
    # "wall" or "sim": the clock of the streams and of the GCS-loss age (module docstring)
    clock: str = "wall"


@dataclass
class ServerStats:
    handler_errors: int = 0
    ignored_not_for_us: int = 0
    unhandled: dict[str, int] = field(default_factory=dict)
    statustexts: int = 0


class GcsServer:
    """MAVLink vehicle face over UdpLink; owns Commander, ParamRegistry and the protocol handlers."""

    def __init__(
        self,
        config: GcsConfig | None = None,
        commander: Commander | None = None,
        params: ParamRegistry | None = None,
    ) -> None:
        self.config = config or GcsConfig()
        if self.config.clock not in CLOCKS:
            raise ValueError(f"GCS clock must be one of {', '.join(CLOCKS)}, got {self.config.clock!r}")
        self.sim_clock = self.config.clock == "sim"
        self.personality = get_personality(self.config.personality, self.config.vehicle_kind)
        self.commander = commander or Commander()
        self.params = params if params is not None else ParamRegistry(self.config.param_file)
        self.scheduler = StreamScheduler(self.config.rates_hz)
        self.builder = TelemetryBuilder(self.personality, self.commander, self.config.mav_type)
        self.commands = CommandHandler(
            self.commander, self.personality, self.scheduler, self._request_message
        )
        self.view = VehicleView()
        self.stats = ServerStats()
        self.gcs_heartbeat_t: float | None = None  # `now` of poll (monotonic s) at the newest GCS heartbeat
        self.gcs_heartbeat_sim_t: float | None = None  # `sim_now` then (clock "sim")
        self._heartbeat_wall = -math.inf  # clock "sim": `now` of our last HEARTBEAT
        self._sim_now: float | None = None
        # SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET for us go here (the loop's OFFBOARD set-points)
        self.setpoint_handler = None
        self._param_queue: deque[int] = deque()
        self._text_queue: deque[tuple[int, str]] = deque(maxlen=100)
        self._text_id = 0
        self.mission = MissionProtocol(self.commander, store=self._load_mission())
        self._t0 = time.monotonic()
        self._sig_noticed = (0, -math.inf)  # (rejections already announced, when)
        self.signing = self._make_signing()
        self.link = UdpLink(self.config.endpoints, self.config.sysid, self.config.compid, self.signing)

    def _load_mission(self) -> MissionStore | None:
        """The mission store next to the parameter file; its mission (if valid) goes into the Commander. A
        restart never restores armed state or mode: the vehicle comes back disarmed, the mission unstarted."""
        if self.config.param_file is None:
            return None
        store = MissionStore(mission_path(self.config.param_file))
        try:
            items = store.load()
        except MissionStoreError as exc:
            self._text_queue.append(
                (M.MAV_SEVERITY_WARNING, f"{exc}; starting without a mission"[:MAX_STATUSTEXT])
            )
            return store
        bad = [i.seq for i in items if validate_item(i, len(items)) != M.MAV_MISSION_ACCEPTED]
        if bad:
            self._text_queue.append(
                (M.MAV_SEVERITY_WARNING, f"Stored mission item {bad[0]} invalid: not loaded")
            )
        elif items:
            self.commander.replace_mission(items)
        return store

    def _make_signing(self) -> Signing:
        if self.config.signing_key_file is not None:
            return Signing.from_key_file(self.config.signing_key_file)
        if self.config.param_file is not None:
            pf = Path(self.config.param_file)
            return Signing.from_store(pf.with_name(pf.name + ".signing-key"))
        return Signing()

    def close(self) -> None:
        self.link.close()

    # --- loop interface ------------------------------------------------------------------------------
    def stream_now(self, now: float, sim_now: float | None) -> float:
        """The time the streams are due on: sim_now with clock "sim" (when given), else now."""
        return sim_now if self.sim_clock and sim_now is not None else now

    def sim_poll_due(self, sim_now: float) -> bool:
        """Clock "sim": True when a stream is due at sim_now (or the face was never polled): the loop then
        polls on sim time as well as on the wall clock, so a stream gets its rate per sim s at any lockstep
        speed, and no more often than the streams' rates need (receiving and answering go on at the loop's
        wall-clock period)."""
        if not self.sim_clock:
            return False
        return self._sim_now is None or self.scheduler.any_due(sim_now)

    def gcs_heartbeat_ref(self, now: float, sim_now: float | None) -> float | None:
        """The newest GCS heartbeat as a time on the monotonic clock for the GCS-loss failsafe, which takes
        `now - ref` as the heartbeat's age. Clock "wall": gcs_heartbeat_t. Clock "sim": the age is the
        smaller of its wall and simulated ages, so the link counts as lost only when both passed the
        timeout (module docstring). now: monotonic s; sim_now: the loop's time (s)."""
        if not self.sim_clock or sim_now is None or self.gcs_heartbeat_sim_t is None:
            return self.gcs_heartbeat_t
        assert self.gcs_heartbeat_t is not None
        age = min(now - self.gcs_heartbeat_t, sim_now - self.gcs_heartbeat_sim_t)
        return now - age

    def poll(self, now: float, view: VehicleView | None = None, sim_now: float | None = None) -> None:
        """One non-blocking step: receive and answer, then send what is due. `now` in s (monotonic);
        sim_now: the loop's time (s, the sensor time in lockstep), the streams' clock with clock "sim"."""
        self._sim_now = sim_now
        if view is not None:
            self.view = view
            while view.status_texts:
                self.statustext(*view.status_texts.pop(0))
        for msg, ep, addr in self.link.recv(deadline=time.monotonic() + RX_BUDGET_S):
            if not self.signing.accepts(msg):
                continue  # unauthenticated write: dropped without an answer, as PX4 and ArduPilot do
            try:
                self._handle(msg, (ep, addr), now)
            except Exception:
                self.stats.handler_errors += 1
        self._signing_notice(now)
        for out in self.mission.tick(now):
            self.link.send(out)
        self._drain_notices()
        self._send_params()
        due = self.scheduler.due(self.stream_now(now, sim_now))
        if self.sim_clock:
            if HEARTBEAT_ID in due:
                self._heartbeat_wall = now
            elif (
                self.scheduler.interval.get(HEARTBEAT_ID, 0) > 0
                and now - self._heartbeat_wall >= HEARTBEAT_KEEPALIVE_S
            ):
                due.append(HEARTBEAT_ID)  # the wall-clock keepalive (module docstring)
                self._heartbeat_wall = now
        for mid in due:
            try:
                for out in self.builder.build(MSG_NAMES[mid], self.view):
                    self.link.send(out, stream=True)
            except Exception:
                self.stats.handler_errors += 1
        while self._text_queue:
            sev, text = self._text_queue.popleft()
            for msg in self._statustext_chunks(sev, text):
                self.link.send(msg)
            self.stats.statustexts += 1

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (MAV_SEVERITY; over 50 chars it goes out in chunks, up to MAX_STATUSTEXT)."""
        self._text_queue.append((int(severity), str(text)))

    def _statustext_chunks(self, severity: int, text: str) -> list:
        """STATUSTEXT messages for `text`: one if it fits in 50 chars, else MAVLink 2 chunks (id != 0,
        chunk_seq 0..n-1, the last one shorter than 50 or followed by an empty chunk) that GCSs reassemble."""
        raw = text.encode("ascii", "replace")[:MAX_STATUSTEXT]
        if len(raw) <= 50:
            return [M.MAVLink_statustext_message(severity, raw, 0, 0)]
        self._text_id = self._text_id % 0xFFFF + 1
        parts = [raw[i : i + 50] for i in range(0, len(raw), 50)]
        if len(parts[-1]) == 50:
            parts.append(b"")  # a full last chunk needs a terminating empty one
        return [M.MAVLink_statustext_message(severity, p, self._text_id, k) for k, p in enumerate(parts)]

    def mission_item_reached(self, seq: int) -> None:
        """The loop reports that mission item `seq` was reached."""
        self.link.send(M.MAVLink_mission_item_reached_message(int(seq)))

    # --- dispatch --------------------------------------------------------------------------------------
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = ts in (0, self.config.sysid) and tc in (0, self.config.compid)
        if not ok:
            self.stats.ignored_not_for_us += 1
        return ok

    def _handle(self, msg, src, now: float) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.type == M.MAV_TYPE_GCS:
            self.gcs_heartbeat_t = now  # GCS presence, for the GCS-loss failsafe (autopilot.failsafe.monitor)
            self.gcs_heartbeat_sim_t = self._sim_now
            return
        if t in ("HEARTBEAT", "SYSTEM_TIME", "RADIO_STATUS", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"):
            return  # GCS presence / pilot input: the loop may read these later; nothing to answer
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(msg):
                replies, notice = self.commands.handle(msg)
                for r in replies:
                    self.link.send(r, only=src)
                if notice:
                    self.statustext(
                        M.MAV_SEVERITY_WARNING if replies[0].result else M.MAV_SEVERITY_INFO, notice
                    )
        elif t in MISSION_MSGS:
            if self._for_us(msg):
                for r in self.mission.handle(msg, now):
                    self.link.send(r, only=src if r.get_type() != "MISSION_CURRENT" else None)
        elif t in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET") and self.setpoint_handler:
            if self._for_us(msg):
                self.setpoint_handler(msg)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg):  # (re)start the list: repeated requests never queue more than one list
                self._param_queue = deque(range(len(self.params)))
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                self._param_read(msg, src)
        elif t == "PARAM_SET":
            if self._for_us(msg):
                self._param_set(msg)
        elif t == "SET_MODE":
            if msg.target_system == self.config.sysid:
                notice = self.commands.set_mode_message(msg)
                if notice:
                    self.statustext(M.MAV_SEVERITY_WARNING, notice)
                self.link.send(self.builder.heartbeat())
        elif t == "PING":
            if msg.target_system == 0:
                self.link.send(
                    M.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    ),
                    only=src,
                )
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self.link.send(M.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1), only=src)
        elif t == "SETUP_SIGNING":
            if msg.target_system == self.config.sysid:
                ok, text = self.signing.handle_setup(msg, self.commander.armed)
                self.statustext(M.MAV_SEVERITY_NOTICE if ok else M.MAV_SEVERITY_WARNING, text)
        elif t == "FILE_TRANSFER_PROTOCOL":
            if msg.target_system == self.config.sysid and msg.target_component in (0, self.config.compid):
                reply = self._ftp_nak(msg)
                if reply is not None:
                    self.link.send(reply, only=src)
        else:
            self.stats.unhandled[t] = self.stats.unhandled.get(t, 0) + 1

    def _signing_notice(self, now: float) -> None:
        """Tell the operator (rate-limited) that writes are being ignored for want of a valid signature:
        a GCS without the key otherwise only sees its commands time out."""
        st = self.signing.stats
        done, when = self._sig_noticed
        if st.rejected > done and now - when >= SIGNING_NOTICE_PERIOD_S:
            top = max(st.rejected_by_type, key=st.rejected_by_type.get)
            self.statustext(
                M.MAV_SEVERITY_WARNING,
                f"Signing: ignored {st.rejected - done} unsigned msgs ({top})",
            )
            self._sig_noticed = (st.rejected, now)

    def _drain_notices(self) -> None:
        while self.mission.notices:
            self.statustext(M.MAV_SEVERITY_WARNING, self.mission.notices.pop(0))
        while self.link.notices:  # a serial link's stream rates scaled to fit its baud rate
            self.statustext(M.MAV_SEVERITY_NOTICE, self.link.notices.pop(0))

    # --- params --------------------------------------------------------------------------------------
    def _param_msg(self, name: str):
        value = self.params.get(name)
        return M.MAVLink_param_value_message(
            name.encode(), value, M.MAV_PARAM_TYPE_REAL32, len(self.params), self.params.index(name)
        )

    def _send_params(self) -> None:
        fit = self.link.room() // PARAM_VALUE_BYTES  # a serial link takes what its queue holds, no more
        for _ in range(min(PARAMS_PER_POLL, len(self._param_queue), fit)):
            idx = self._param_queue.popleft()
            if idx < len(self.params):
                self.link.send(self._param_msg(self.params.name_at(idx)))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00")[0]

    def _param_read(self, msg, src) -> None:
        try:
            if msg.param_index >= 0:
                name = self.params.name_at(msg.param_index)
            else:
                name = self._param_name(msg.param_id)
                if name not in self.params:
                    raise ParamError(f"unknown parameter {name!r}")
        except ParamError:
            return  # the protocol has no error answer for reads: stay silent, the client times out
        self.link.send(self._param_msg(name), only=src)

    def _param_set(self, msg) -> None:
        name = self._param_name(msg.param_id)
        if name not in self.params:
            self.statustext(M.MAV_SEVERITY_WARNING, f"Param {name}: unknown")
            return
        try:
            value = msg.param_value
            if msg.param_type not in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_REAL64) and math.isfinite(
                value
            ):
                if not float(value).is_integer():
                    # PX4 bytewise int encoding arrives as a float holding int bits: decode it
                    value = struct.unpack("<i", struct.pack("<f", value))[0]
            self.params.set(name, value)
        except ParamError as exc:
            self.statustext(M.MAV_SEVERITY_WARNING, str(exc))
        except OSError as exc:
            self.statustext(M.MAV_SEVERITY_ERROR, f"Param store failed: {exc}")
        self.link.send(self._param_msg(name))

    # --- request message / ftp ------------------------------------------------------------------------
    def _request_message(self, mid: int) -> list | None:
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [
                M.MAVLink_autopilot_version_message(
                    CAPABILITIES,
                    FLIGHT_SW_VERSION,
                    0,
                    0,
                    0,
                    [0] * 8,
                    [0] * 8,
                    [0] * 8,
                    0,
                    0,
                    0x48494C0000000000 | self.config.sysid,
                    [0] * 18,
                )
            ]
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return self.builder.home_position() or None
        if mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return [self.mission.mission_current_msg()]
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.builder.heartbeat()]
        if mid in MSG_NAMES:
            return self.builder.build(MSG_NAMES[mid], self.view) or None
        return None

    def _ftp_nak(self, msg):
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return None
        seq, session, opcode, _size, _req, _burst, _pad, _offset = struct.unpack("<HBBBBBBI", payload[:12])
        if opcode in (FTP_OP_TERMINATE, FTP_OP_RESET):
            op, err = FTP_OP_ACK, None
        elif opcode in (FTP_OP_OPEN_RO, FTP_OP_LIST, FTP_OP_READ, FTP_OP_BURST):
            op, err = FTP_OP_NAK, FTP_ERR_FILE_NOT_FOUND
        else:
            op, err = FTP_OP_NAK, FTP_ERR_UNKNOWN_COMMAND
        body = struct.pack(
            "<HBBBBBBI", (seq + 1) & 0xFFFF, session, op, 0 if err is None else 1, opcode, 0, 0, 0
        )
        body += b"" if err is None else bytes([err])
        return M.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(body.ljust(251, b"\x00"))
        )
