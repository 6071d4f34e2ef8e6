"""Liveness probes of the reliability tests: a pymavlink GCS that checks HEARTBEAT, PING and COMMAND_LONG
answers, the autopilot's live stats file (--stats-file, rewritten every second) and the simulator's status
lines."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as M

from tests.integration.clients import PymavlinkGcs

SIM_T = re.compile(r"^status t=([-\d.]+)s")


class ProbeGcs(PymavlinkGcs):
    """A pymavlink GCS (sysid 255) on the autopilot's udpin port; `alive()` runs the three checks."""

    timeout_s = 10.0

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self._ping_seq = 0

    def wait(self, mtype, timeout: float | None = None, cond=None):
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + (self.timeout_s if timeout is None else timeout)
        last_hb = 0.0
        seen: dict[str, int] = {}
        while time.monotonic() < deadline:
            if time.monotonic() - last_hb > 0.5:
                self.send_heartbeat()
                last_hb = time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
                if m.get_type() in types and (cond is None or cond(m)):
                    return m
        raise AssertionError(f"no matching {sorted(types)} from the autopilot in {timeout} s (got {seen})")

    def latest(self, mtype: str, window_s: float = 1.0):
        """The last `mtype` received during window_s s (what queued up before is read and dropped)."""
        last = None
        deadline = time.monotonic() + window_s
        while time.monotonic() < deadline or last is None:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=0.1)
            if m is not None:
                last = m
            elif time.monotonic() > deadline + 5.0:
                raise AssertionError(f"no {mtype} from the autopilot")
        return last

    def heartbeat(self, timeout: float | None = None):
        return self.wait(
            "HEARTBEAT", timeout, cond=lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1
        )

    def ping(self, timeout: float | None = None) -> float:
        """Round trip (s) of a PING addressed to everyone (target 0/0), answered to us (target 255/190)."""
        self._ping_seq += 1
        seq = self._ping_seq
        t0 = time.monotonic()
        self.retrying(
            lambda: self.mav.ping_send(int(time.time() * 1e6), seq, 0, 0),
            "PING",
            lambda m: m.seq == seq and m.target_system == 255 and m.get_srcSystem() == 1,
            timeout,
        )
        return time.monotonic() - t0

    def retrying(self, send, mtype: str, cond, timeout: float | None = None, every_s: float = 1.0):
        """send(), wait for a matching mtype, resend every `every_s` s (as a GCS does on a lossy link)."""
        deadline = time.monotonic() + (self.timeout_s if timeout is None else timeout)
        while True:
            send()
            left = deadline - time.monotonic()
            try:
                return self.wait(mtype, max(0.05, min(every_s, left)), cond)
            except AssertionError:
                if time.monotonic() + 0.05 >= deadline:
                    raise

    def command(self, cmd: int, *params: float, timeout: float | None = None) -> int:
        """COMMAND_LONG (resent every second until answered); returns the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        ack = self.retrying(
            lambda: self.mav.command_long_send(1, 1, cmd, 0, *p),
            "COMMAND_ACK",
            lambda m: m.command == cmd and m.target_system == 255,
            timeout,
        )
        return ack.result

    def alive(self, timeout: float | None = None) -> dict:
        """HEARTBEAT seen, PING answered, COMMAND_LONG disarm ACKed ACCEPTED; returns what was seen."""
        hb = self.heartbeat(timeout)
        rtt = self.ping(timeout)
        ack = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, timeout=timeout)
        assert ack == M.MAV_RESULT_ACCEPTED, f"disarm COMMAND_ACK result {ack}, expected ACCEPTED (0)"
        return {"base_mode": hb.base_mode, "ping_rtt_s": rtt, "ack": ack}


def read_stats(path: str | Path, timeout: float = 10.0) -> dict:
    """The autopilot's stats file (JSON, replaced atomically: never torn); waits until it exists."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return json.loads(Path(path).read_text())
        except FileNotFoundError:
            if time.monotonic() > deadline:
                raise AssertionError(f"the autopilot wrote no stats file {path} in {timeout} s") from None
            time.sleep(0.1)


def loop_rate(path: str | Path, window_s: float) -> tuple[float, dict, dict]:
    """Control ticks per wall second over about window_s (two stats snapshots); (rate Hz, first, last)."""
    a = read_stats(path)
    time.sleep(window_s)
    b = read_stats(path)
    deadline = time.monotonic() + 5.0
    while b["wall_s"] <= a["wall_s"] and time.monotonic() < deadline:  # not rewritten yet
        time.sleep(0.2)
        b = read_stats(path)
    return rate_between(a, b), a, b


def rate_between(a: dict, b: dict) -> float:
    dt = b["wall_s"] - a["wall_s"]
    return (b["ticks"] - a["ticks"]) / dt if dt > 0 else float("nan")


def sim_time(lines) -> float:
    """The simulator's latest sim time (s) from its 'status t=...' lines (NaN before the first)."""
    for line in reversed(list(lines)):
        m = SIM_T.match(line)
        if m:
            return float(m.group(1))
    return float("nan")
