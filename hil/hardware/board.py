"""The flight controller as the sensor board: its HEARTBEAT on a link and the achieved rate of each stream
the autopilot reads from it.

The link is one of the project's endpoints (`serial:/dev/ttyACM0:115200`, `udpin:0.0.0.0:14550`,
`tcp:HOST:PORT`, ...; bridge.mavlink.endpoint), opened here through pymavlink's mavutil, the well-kept
client (doctor is a diagnostic, not the hot path). The board's HEARTBEAT (a component that is not a GCS,
with an autopilot type) picks the profile: ArduPilot (ArduSub) or PX4. Unless told to listen only, doctor
asks for each stream with MAV_CMD_SET_MESSAGE_INTERVAL at the rate below, as the autopilot
does at start (on ArduPilot and PX4 the interval holds for this link until reboot), then counts what
arrives for `window_s`.

Rates wanted: the autopilot's own (autopilot.io.board.profiles, its default options, where each rate's
reason is written), for the streams its loop reads (IMU, water pressure, attitude, the board's clock); a
stream is essential where the autopilot's pre-arm check needs it (a minimum rate above 0).
A stream counts as achieved at 80 % of the rate wanted: a few-second window cut at arbitrary instants and
a board's stream scheduler (which runs late under load, as ArduPilot's does) lose a sample or two.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

from pymavlink import mavutil

from autopilot.io.board.profiles import profile as board_profile
from bridge.mavlink.endpoint import parse_endpoint
from hil.hardware.check import FAIL, OK, WARN, Check

ACHIEVED = 0.8  # fraction of the wanted rate that counts as achieved (module docstring)
HEARTBEAT_TIMEOUT_S = 5.0  # boards send HEARTBEAT at 1 Hz: five missed ones
WINDOW_S = 4.0  # 40 samples of a 10 Hz stream: one lost at an edge is 2.5 %
SETTLE_S = 1.2  # after the requests, before counting: a board applies a new interval at the stream's next
# slot, up to 1 s away for the 1 Hz streams it starts with; 0.2 s for the COMMAND_ACKs to arrive


@dataclass(frozen=True)
class Stream:
    name: str
    want_hz: float
    essential: bool  # the autopilot cannot arm without it


AUTOPILOTS = {3: "ArduPilot", 12: "PX4"}  # MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4
BOARD_PROFILE = {"ArduPilot": "ardusub", "PX4": "px4"}  # the autopilot's profile of each (--sensors fc:...)
CHECKED_ROLES = ("imu", "pressure", "attitude", "time")  # the streams the loop reads (module docstring)


def wanted_streams(autopilot: str) -> tuple[Stream, ...]:
    """The streams doctor asks ``autopilot``'s board for and judges: the autopilot profile's, at its rates."""
    streams = board_profile(BOARD_PROFILE[autopilot]).streams
    return tuple(Stream(s.name, s.rate_hz, s.min_hz > 0) for s in streams if s.role in CHECKED_ROLES)


PROFILES: dict[str, tuple[Stream, ...]] = {name: wanted_streams(name) for name in BOARD_PROFILE}


def mavutil_address(link: str) -> tuple[str, dict]:
    """Our endpoint text -> pymavlink's connection string and keyword arguments (ValueError if bad)."""
    ep = parse_endpoint(link)
    if ep.kind == "serial":
        return ep.host, {"baud": ep.port}
    scheme = {"tcp": "tcp", "tcpin": "tcpin", "udp": "udpout", "udpin": "udpin", "udpout": "udpout"}[ep.kind]
    return f"{scheme}:{ep.host}:{ep.port}", {}


def judge_streams(profile: str, counts: Counter, window_s: float, acks: dict[str, int] | None) -> list[Check]:
    """A line per stream of the profile (rate wanted, achieved, the board's answer) and one for the rest."""
    out = []
    for s in PROFILES[profile]:
        rate = counts.get(s.name, 0) / window_s
        answer = ""
        if acks is not None:
            res = acks.get(s.name)
            answer = "request unanswered" if res is None else ("" if res == 0 else f"request refused ({res})")
        name = f"stream {s.name}"
        wanted = f"wanted {s.want_hz:g} Hz" + (f", {answer}" if answer else "")
        if rate >= ACHIEVED * s.want_hz:
            out.append(Check(name, OK, f"{rate:.1f} Hz ({wanted})"))
        elif rate > 0:
            need = "the loop needs it" if s.essential else "optional"
            fix = "raise the board's stream rate (ArduSub: SRn_ parameters)"
            out.append(
                Check(
                    name, WARN, f"{rate:.1f} Hz ({wanted}): below {ACHIEVED * s.want_hz:g} Hz, {need}; {fix}"
                )
            )
        else:
            level = FAIL if s.essential else WARN
            why = "the autopilot cannot arm without it" if s.essential else "optional"
            out.append(Check(name, level, f"not received in {window_s:g} s ({wanted}): {why}"))
    known = {s.name for s in PROFILES[profile]} | {"HEARTBEAT"}
    others = sorted((n, c) for n, c in counts.items() if n not in known and not n.startswith("BAD_DATA"))
    if others:
        listed = ", ".join(f"{n} {c / window_s:.1f}" for n, c in others)
        out.append(Check("streams (others)", OK, f"Hz: {listed}"))
    return out


def _heartbeat_text(hb, mav) -> str:
    from_ = f"system {hb.get_srcSystem()} component {hb.get_srcComponent()}"
    vtype = (
        mavutil.mavlink.enums["MAV_TYPE"][hb.type].name.removeprefix("MAV_TYPE_")
        if hb.type in mavutil.mavlink.enums["MAV_TYPE"]
        else hb.type
    )
    armed = "armed" if hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed"
    return f"{AUTOPILOTS.get(hb.autopilot, f'autopilot {hb.autopilot}')} {vtype}, {from_}, {armed}"


def check_board(
    link: str,
    timeout_s: float = HEARTBEAT_TIMEOUT_S,
    window_s: float = WINDOW_S,
    request: bool = True,
) -> list[Check]:
    """The board's HEARTBEAT on `link`, then its streams' rates (requested first unless `request` is off)."""
    name = "board"
    try:
        address, kw = mavutil_address(link)
    except (ValueError, KeyError) as e:
        return [Check(name, FAIL, f"{link}: {e}")]
    try:
        conn = mavutil.mavlink_connection(address, source_system=255, source_component=190, **kw)
    except ImportError as e:
        return [
            Check(name, FAIL, f"{link}: {e}: serial links need pyserial: pip install 'hil-stack[companion]'")
        ]
    except Exception as e:  # OSError, pyserial's SerialException, a refused TCP connection: one line each
        return [
            Check(
                name, FAIL, f"{link}: cannot open: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
            )
        ]
    try:
        return _probe(conn, link, timeout_s, window_s, request)
    finally:
        conn.close()


def _probe(conn, link: str, timeout_s: float, window_s: float, request: bool) -> list[Check]:
    mav = conn.mav
    hb = _wait_heartbeat(conn, timeout_s)
    if hb is None:
        got = mav.total_bytes_received
        hint = (
            f"{got} bytes but no valid MAVLink ({mav.total_receive_errors} bad): wrong baud rate or protocol?"
            if got
            else "nothing received: wrong port, board not powered, or its MAVLink port not on this link?"
        )
        return [Check("board", FAIL, f"{link}: no HEARTBEAT in {timeout_s:g} s; {hint}")]
    out = [Check("board", OK, f"{link}: HEARTBEAT from {_heartbeat_text(hb, mav)}")]
    profile = AUTOPILOTS.get(hb.autopilot)
    if profile is None:
        out.append(
            Check(
                "board profile",
                WARN,
                f"autopilot type {hb.autopilot}: not ArduPilot or PX4; streams unchecked",
            )
        )
        return out
    sysid, compid = hb.get_srcSystem(), hb.get_srcComponent()
    pending: list[str] = []
    if request:
        for s in PROFILES[profile]:
            msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{s.name}")
            mav.command_long_send(
                sysid,
                compid,
                mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                msg_id,
                1e6 / s.want_hz,
                0,
                0,
                0,
                0,
                0,
            )
            pending.append(s.name)
    acks: dict[str, int] = {}
    counts: Counter = Counter()
    settle_end = time.monotonic() + (SETTLE_S if request else 0.0)
    end = settle_end + window_s
    last_hb = 0.0
    while (now := time.monotonic()) < end:
        if now - last_hb >= 1.0:  # a GCS heartbeat: a UDP board learns where to send, and sees a peer
            last_hb = now
            mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = conn.recv_match(blocking=True, timeout=min(0.1, max(0.0, end - now)))
        if m is None or m.get_srcSystem() != sysid:
            continue
        kind = m.get_type()
        if kind == "COMMAND_ACK" and m.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and pending:
            acks[pending.pop(0)] = int(m.result)  # the board answers the requests in order
        if time.monotonic() >= settle_end:
            counts[kind] += 1
    out += judge_streams(profile, counts, window_s, acks if request else None)
    return out


def _wait_heartbeat(conn, timeout_s: float):
    mav = conn.mav
    deadline = time.monotonic() + timeout_s
    last_hb = 0.0
    while (now := time.monotonic()) < deadline:
        if now - last_hb >= 1.0:
            last_hb = now
            mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if (
            m is not None
            and m.type != mavutil.mavlink.MAV_TYPE_GCS
            and m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID
        ):
            return m
    return None
