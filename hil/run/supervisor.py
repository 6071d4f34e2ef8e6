"""Supervise the two stack processes: start them, restart a crashed one with backoff, stop all.

`Supervisor` wraps `hil.run.stack.Stack` (same processes, same arguments). It never blocks: the caller calls
`poll()` a few times a second (from `hil up`'s main loop or a thread of `hil demo`). A child that dies on
its own is restarted after a backoff (1, 2, 4 ... s, at most `max_restarts` times per child); after that
the supervisor gives up loudly (`failed` is set with one line saying which child and how it ended) and
the caller stops everything. `stop()` SIGTERMs each child's process group (then SIGKILL), so helper
processes of a child (grandchildren) go too.

`StatusBoard` turns the children's status lines into the one live line `hil up` shows: sim time (s),
real-time factor, mode, armed, depth (m, positive down, the autopilot's estimate), ESC command rate, the
autopilot's CAN bus state with its fault counters once one is not 0 (refused frames, error frames, bus-off),
and with a flight controller as the sensor board its state, HEARTBEAT age, link and stream rates.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hil.run.process import ManagedProcess
from hil.run.stack import Stack, StackConfig, StackError

_KV = re.compile(r"(\w+)=\s*([^\s=]+)(?=\s|$)")


def parse_kv(line: str) -> dict[str, str]:
    """``a=1 b= 2.0s`` -> {'a': '1', 'b': '2.0s'} (the children's status line format)."""
    return {k: v for k, v in _KV.findall(line)}


def _float(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        return float(text.rstrip("sm"))
    except ValueError:
        return None


@dataclass
class StatusBoard:
    """Latest values read from the status lines (None until seen)."""

    sim_t_s: float | None = None
    rtf: float | None = None
    connected: bool | None = None
    source: str | None = None
    raw_commands: int | None = None
    esc_rate_hz: float | None = None
    mode: str | None = None
    armed: bool | None = None
    depth_m: float | None = None
    mission: str | None = None
    faults: str | None = None  # the simulator's active faults ("esc1:silent,..."; "none")
    can: dict[str, str] = field(default_factory=dict)  # the autopilot's CAN bus state and fault counters
    board: dict[str, str] = field(default_factory=dict)  # its sensor board (autopilot.io.board), if any
    _last_raw: tuple[float, int] | None = field(default=None, repr=False)

    def feed(self, line: str, now: float | None = None) -> None:
        """Take one output line of either child; unknown lines are ignored."""
        if line.startswith("status t="):
            kv = parse_kv(line)
            self.sim_t_s = _float(kv.get("t"))
            self.rtf = _float(kv.get("rtf"))
            self.connected = kv.get("connected") == "yes" if "connected" in kv else None
            self.source = kv.get("src")
            self.faults = kv.get("faults")
            raw = kv.get("can_raw_commands")
            if raw is not None and raw.isdigit():
                n, now = int(raw), time.monotonic() if now is None else now
                if self._last_raw is not None and now > self._last_raw[0] and n >= self._last_raw[1]:
                    self.esc_rate_hz = (n - self._last_raw[1]) / (now - self._last_raw[0])
                self._last_raw = (now, n)
                self.raw_commands = n
        elif line.startswith("autopilot: t="):
            kv = parse_kv(line)
            self.mode = kv.get("mode")
            self.armed = kv.get("armed") == "1" if "armed" in kv else None
            self.depth_m = _float(kv.get("depth"))
            self.mission = kv.get("mission")
            self.can = {k: v for k, v in kv.items() if k == "can" or k.startswith("can_")}
            self.board = {k: v for k, v in kv.items() if k == "board" or k.startswith("board_")}

    def line(self) -> str:
        def f(v, fmt):
            return "?" if v is None else format(v, fmt)

        if self.source is None:
            esc = "?"
        elif self.source == "can":
            esc = f"CAN {f(self.esc_rate_hz, '.0f')} cmd/s"
        else:
            esc = f"{self.source} (no CAN commands)"
        armed = "?" if self.armed is None else ("ARMED" if self.armed else "disarmed")
        faults = f" FAULTS={self.faults}" if self.faults not in (None, "none") else ""
        can = ""  # the bus state; its fault counters once one is not 0
        if "can" in self.can:
            counts = [f"{k[4:]}={v}" for k, v in self.can.items() if k != "can" and v != "0"]
            can = f" can={self.can['can']}" + "".join(" " + c for c in counts)
        board = "" if "board" not in self.board else " board=" + self.board["board"]
        board += "".join(f" {k[6:]}={v}" for k, v in self.board.items() if k != "board")
        return (
            f"t={f(self.sim_t_s, '.1f')}s rtf={f(self.rtf, '.2f')} mode={self.mode or '?'} {armed} "
            f"depth={f(self.depth_m, '.2f')}m mission={self.mission or '?'} esc={esc}{can}{board}{faults}"
        )


@dataclass
class _Child:
    name: str
    start: Callable[[], ManagedProcess]
    proc: ManagedProcess | None = None
    restarts: int = 0
    restart_at: float | None = None
    read: int = 0  # lines of proc already fed to the status board


class Supervisor:
    """Start, watch and restart vehicle_sim + autopilot. `out` receives one-line notices."""

    def __init__(
        self,
        config: StackConfig,
        max_restarts: int = 3,
        backoff_s: float = 1.0,
        out: Callable[[str], None] = print,
        start_timeout_s: float = 60.0,
    ) -> None:
        self.stack = Stack(config)
        self.config = config
        self.max_restarts = max_restarts
        self.backoff_s = backoff_s
        self.out = out
        self.start_timeout_s = start_timeout_s
        self.board = StatusBoard()
        self.failed: str | None = None
        self.children = [
            _Child("vehicle-sim", lambda: self.stack.start_sim(self.start_timeout_s)),
            _Child("autopilot", lambda: self.stack.start_autopilot(self.start_timeout_s)),
        ]

    def start(self) -> None:
        """Start both children (sim first). Raises StackError with the child's own error line."""
        self.stack.check_ports()
        try:
            for c in self.children:
                c.proc = self._start_child(c)
        except StackError:
            self.stop()
            raise

    def _start_child(self, c: _Child) -> ManagedProcess:
        try:
            return c.start()
        except (RuntimeError, TimeoutError) as e:
            p = self.stack.sim if c.name == "vehicle-sim" else self.stack.autopilot
            if p is not None:
                p.stop()
            raise StackError(f"{c.name} did not start: {_last_error(str(e), p)}") from None

    def pids(self) -> list[int]:
        return [c.proc.pid for c in self.children if c.proc is not None]

    def poll(self, now: float | None = None) -> None:
        """Feed new output to the board; restart a dead child when its backoff is over; give up loudly."""
        now = time.monotonic() if now is None else now
        for c in self.children:
            p = c.proc
            if p is None or self.failed:
                continue
            lines = list(p.lines)
            if c.read > len(lines):
                c.read = 0
            for line in lines[c.read :]:
                self.board.feed(line)
            c.read = len(lines)
            if p.alive():
                continue
            if c.restart_at is None:
                code = p.proc.returncode
                if c.restarts >= self.max_restarts:
                    self.failed = (
                        f"{c.name} exited (code {code}) and was restarted {c.restarts} times; giving up. "
                        f"Its last line: {_tail(p)}"
                    )
                    self.out(f"hil up: {self.failed}")
                    continue
                delay = self.backoff_s * 2**c.restarts
                c.restart_at = now + delay
                self.out(f"hil up: {c.name} exited (code {code}); restarting in {delay:g} s: {_tail(p)}")
            elif now >= c.restart_at:
                c.restart_at = None
                c.restarts += 1
                try:
                    c.proc = self._start_child(c)
                    c.read = 0
                    self.out(f"hil up: {c.name} restarted (pid {c.proc.pid}, restart {c.restarts})")
                except StackError as e:
                    self.out(f"hil up: {e}")
                    c.proc = p  # stays dead; next poll schedules the next attempt or gives up

    def stop(self) -> None:
        self.stack.stop()


def _tail(p: ManagedProcess) -> str:
    lines = [ln for ln in p.output().splitlines() if ln.strip()]
    return lines[-1][:300] if lines else "(no output)"


def _last_error(message: str, p: ManagedProcess | None) -> str:
    """The child's own error line (e.g. 'vehicle-sim: error: --vehicle: ...') rather than a dump."""
    text = p.output() if p is not None else message
    for line in reversed(text.splitlines()):
        if "error" in line.lower() or line.startswith(("hil-autopilot:", "vehicle-sim:")):
            return line.strip()[:400]
    return message.splitlines()[0][:400]
