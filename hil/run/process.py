"""Child processes that are started in their own process group and always cleaned up.

Used by `hil up` (supervision) and by the integration tests. Output is captured line by line in a
background thread so a caller can wait for a readiness line without blocking the child on a full pipe.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections import deque


class ManagedProcess:
    """A child process with captured output, started in a new session (its own process group)."""

    def __init__(
        self,
        argv: list[str],
        env: dict[str, str] | None = None,
        name: str = "child",
        cwd: str | None = None,
        keep_lines: int = 5000,
    ) -> None:
        self.argv = argv
        self.name = name
        self.lines: deque[str] = deque(maxlen=keep_lines)
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            argv,
            env=env,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, name=f"out-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for(self, text: str, timeout: float = 30.0) -> str:
        """Block until a line containing `text` appears; return that line. Raises on timeout or exit."""
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                lines = list(self.lines)
                for line in lines[seen:]:
                    if text in line:
                        return line
                seen = len(lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
                    raise RuntimeError(
                        f"{self.name} exited ({self.proc.returncode}) before printing "
                        f"{text!r}:\n{self.output()[-3000:]}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(
                        f"{self.name} did not print {text!r} in {timeout} s:\n{self.output()[-3000:]}"
                    )
                self._cond.wait(min(left, 0.2))

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM the whole group, then SIGKILL after `timeout` s. Returns the exit code."""
        self.signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(timeout)
        # reap anything left in the group (e.g. helper processes of a driver)
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        return self.proc.returncode
