"""A real flight stack's SITL binary on our physics: the simulator process and the firmware process, started,
watched and stopped as one (ArduSub SITL in hil.run.ardusub, PX4 SITL in hil.run.px4).

`FirmwareStack` owns the two ManagedProcesses, a scratch working directory when none is given (SITL writes
its parameters, eeprom and logs there) and the start order (the physics first, so the firmware finds it);
a subclass says how to start its firmware (`start_firmware`) and which error to raise. `supervise` is the
loop of `hil up --autopilot <firmware>`: it relays the simulator's status lines and ends when a child exits
(exit 1 with its last line), on Ctrl-C / SIGTERM, or after --duration.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from hil.errors import UserError
from hil.run.process import ManagedProcess
from hil.run.signals import Stopped, stop_signals
from hil.run.stack import StackError


def last_line(e: BaseException, p: ManagedProcess | None) -> str:
    """The last line a child printed (what it died of), else the first line of the error."""
    out = p.output().strip().splitlines() if p is not None else []
    return out[-1] if out else str(e).splitlines()[0]


class FirmwareStack:
    """Simulator + firmware. Subclasses set `error`, `sim_name`, `tmp_prefix` and `start_firmware`; `cfg`
    needs `sim_argv()` and `workdir` (None: a scratch directory removed at stop)."""

    error: type[StackError] = StackError
    sim_name = "sim"
    tmp_prefix = "firmware-"

    def __init__(self, cfg, env: dict[str, str] | None = None) -> None:
        self.cfg = cfg
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.sim: ManagedProcess | None = None
        self.firmware: ManagedProcess | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.workdir: Path | None = cfg.workdir

    def scratch(self) -> Path:
        """The firmware's working directory, made now (a temporary one when the config names none)."""
        if self.workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix=self.tmp_prefix)
            self.workdir = Path(self._tmp.name)
        self.workdir.mkdir(parents=True, exist_ok=True)
        return self.workdir

    def start_sim(self, timeout: float = 120.0) -> ManagedProcess:
        self.sim = ManagedProcess(self.cfg.sim_argv(), env=self.env, name=self.sim_name)
        self._await(self.sim, "READY", timeout, f"{self.sim_name} did not start")
        return self.sim

    def start_firmware(self, timeout: float = 120.0) -> ManagedProcess:
        raise NotImplementedError

    def _await(self, p: ManagedProcess, line: str, timeout: float, what: str) -> None:
        """Wait for `line` in p's output; the stack's error with p's last line when it does not come."""
        try:
            p.wait_for(line, timeout=timeout)
        except (RuntimeError, TimeoutError) as e:
            raise self.error(f"{what}: {last_line(e, p)}") from None

    def start(self, timeout: float = 120.0) -> FirmwareStack:
        try:
            self.start_sim(timeout)
            self.start_firmware(timeout)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for p in (self.firmware, self.sim):
            if p is not None:
                p.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def pids(self) -> list[int]:
        return [p.pid for p in (self.sim, self.firmware) if p is not None]

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def supervise(
    stack: FirmwareStack,
    banner: str,
    status: Callable[[str], str | None],
    duration: float | None,
    status_every: float,
    note=print,
) -> int:
    """Run `stack` until a child exits (1), Ctrl-C / SIGTERM or `duration` s (0). `banner` is printed first
    (what starts and where a GCS connects); `status(line)` turns a simulator output line into the status
    line to print, or None; the newest one is printed every `status_every` s."""
    rc = 0
    with stop_signals():
        try:
            note(banner)
            stack.start()
            assert stack.sim is not None and stack.firmware is not None
            note(
                f"hil up: READY ({stack.sim.name} pid {stack.sim.pid}, "
                f"{stack.firmware.name} pid {stack.firmware.pid})"
            )
            t0 = next_status = time.monotonic()
            while True:
                now = time.monotonic()
                dead = [p for p in (stack.sim, stack.firmware) if not p.alive()]
                if dead:
                    last = (dead[0].output().strip().splitlines() or ["(no output)"])[-1]
                    note(f"hil up: {dead[0].name} exited ({dead[0].proc.returncode}): {last}")
                    rc = 1
                    break
                if now >= next_status:
                    next_status = now + status_every
                    lines = [s for s in map(status, stack.sim.output().splitlines()) if s is not None]
                    if lines:
                        note(lines[-1])
                if duration is not None and now - t0 >= duration:
                    break
                time.sleep(0.1)
        except StackError as e:
            raise UserError(str(e)) from None
        except Stopped as s:
            note(f"hil up: {s}: stopping")
        finally:
            stack.stop()
    note("hil up: stopped")
    return rc
