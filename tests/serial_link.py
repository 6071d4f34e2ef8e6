"""PtySerialLink: a serial cable between two processes, made of two pty pairs and a relay thread.

Each end is a device path (a symlink in a temporary folder to a pty's slave, e.g. ``tmp/ttySIM`` and
``tmp/ttyFC``) that anything opening a serial port can open, pyserial included: give one end to each process
(``link.endpoint("a")`` -> ``"serial:tmp/ttySIM:921600"``). The relay thread moves bytes between the two
pty masters and behaves as the wire of a UART at ``baud``:

- **Byte budget**: each way at most ``baud / 10`` bytes per second (8N1: start + 8 data + stop bits), in
  bursts of at most ``burst_s`` of link time. The relay reads only what the budget allows, so a writer
  faster than the line fills its pty buffer and then gets EAGAIN, as with a real UART's driver.
- **Loss**: each byte is dropped with probability ``drop`` and replaced by a random other value with
  probability ``corrupt`` (seeded: ``seed``), both ways; ``set_faults`` changes them while running.
- **Overrun**: bytes the receiving side does not read (its pty buffer full) are lost and counted.
- **Unplug / replug**: ``unplug("b")`` closes that end's pty (the process holding it reads end of file /
  EIO, as when a USB cable is pulled) and removes its path; ``replug("b")`` makes a new pty at the same path.

``link.stats["ab"]`` / ``["ba"]`` (a ``DirectionStats``) count what went each way: passed, dropped,
corrupted, overrun. Use it as a context manager (``with PtySerialLink(tmp_path, 921600) as link:``) or
``start()`` / ``close()``. Linux ptys only (``pty``, ``tty``); no socat needed.
"""

from __future__ import annotations

import errno
import os
import pty
import select
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BITS_PER_BYTE = 10  # 8N1


@dataclass
class DirectionStats:
    """Bytes that went one way: read from the sender, dropped, corrupted, lost to overrun, delivered."""

    read: int = 0
    dropped: int = 0
    corrupted: int = 0
    overrun: int = 0
    delivered: int = 0


class _End:
    """One end of the cable: a pty pair, its slave reachable at ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.master = -1
        self.plug()

    def plug(self) -> None:
        master, slave = pty.openpty()
        tty.setraw(slave)  # no echo, no line editing: a byte pipe until pyserial configures it again
        name = os.ttyname(slave)
        os.close(slave)
        os.set_blocking(master, False)
        if self.path.is_symlink() or self.path.exists():
            self.path.unlink()
        self.path.symlink_to(name)
        self.master = master

    def unplug(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1
        if self.path.is_symlink():
            self.path.unlink()


class PtySerialLink:
    """A UART-like cable between ends "a" and "b" (see the module doc)."""

    def __init__(
        self,
        folder: Path,
        baud: int = 921600,
        drop: float = 0.0,
        corrupt: float = 0.0,
        seed: int = 0,
        names: tuple[str, str] = ("ttyA", "ttyB"),
        burst_s: float = 0.002,
    ) -> None:
        self.baud = int(baud)
        self.rate = self.baud / BITS_PER_BYTE  # bytes per second each way
        self.burst = max(16.0, self.rate * burst_s)
        self.drop, self.corrupt = float(drop), float(corrupt)
        self._rng = np.random.default_rng(seed)
        folder = Path(folder)
        self.ends = {"a": _End(folder / names[0]), "b": _End(folder / names[1])}
        self.stats = {"ab": DirectionStats(), "ba": DirectionStats()}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- what a test uses
    def path(self, end: str) -> str:
        return str(self.ends[end].path)

    def endpoint(self, end: str, baud: int | None = None) -> str:
        """``serial:PATH:BAUD`` of one end (the link's baud unless given)."""
        return f"serial:{self.path(end)}:{baud or self.baud}"

    def set_faults(self, drop: float | None = None, corrupt: float | None = None) -> None:
        with self._lock:
            if drop is not None:
                self.drop = float(drop)
            if corrupt is not None:
                self.corrupt = float(corrupt)

    def unplug(self, end: str) -> None:
        with self._lock:
            self.ends[end].unplug()

    def replug(self, end: str) -> None:
        with self._lock:
            self.ends[end].plug()

    def start(self) -> PtySerialLink:
        self._thread = threading.Thread(target=self._run, name="pty-serial-link", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for e in self.ends.values():
            e.unplug()

    def __enter__(self) -> PtySerialLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the relay
    def _run(self) -> None:
        tokens = {"ab": self.burst, "ba": self.burst}
        idle_until = {"a": 0.0, "b": 0.0}  # a master with no slave open reads EIO at once: back off
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            for k in tokens:
                tokens[k] = min(self.burst, tokens[k] + (now - last) * self.rate)
            last = now
            with self._lock:
                srcs = {
                    d: self.ends[d[0]].master
                    for d in ("ab", "ba")
                    if tokens[d] >= 1.0 and self.ends[d[0]].master >= 0 and now >= idle_until[d[0]]
                }
            try:
                ready, _, _ = select.select(list(srcs.values()), [], [], 0.001) if srcs else ([], 0, 0)
            except (OSError, ValueError):  # an end was unplugged meanwhile
                ready = []
            if not srcs:
                time.sleep(0.001)
            for d, fd in srcs.items():
                if fd in ready:
                    self._move(d, fd, tokens, idle_until)

    def _move(self, d: str, fd: int, tokens: dict, idle_until: dict) -> None:
        with self._lock:
            try:
                data = os.read(fd, int(tokens[d]))
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EIO: nobody holds this end's device open
                if exc.errno == errno.EIO:
                    idle_until[d[0]] = time.monotonic() + 0.005
                return
            if not data:
                return
            tokens[d] -= len(data)
            st = self.stats[d]
            st.read += len(data)
            out = self._damage(data, st)
            dst = self.ends[d[1]].master
            if not out:
                return
            if dst < 0:
                st.overrun += len(out)
                return
            try:
                n = os.write(dst, out)
            except (BlockingIOError, OSError):
                n = 0
            st.delivered += n
            st.overrun += len(out) - n

    def _damage(self, data: bytes, st: DirectionStats) -> bytes:
        if self.drop <= 0 and self.corrupt <= 0:
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if self.corrupt > 0:
            hit = self._rng.random(arr.size) < self.corrupt
            k = int(hit.sum())
            if k:
                arr[hit] ^= self._rng.integers(1, 256, size=k, dtype=np.uint8)
                st.corrupted += k
        if self.drop > 0:
            keep = self._rng.random(arr.size) >= self.drop
            st.dropped += int(arr.size - keep.sum())
            arr = arr[keep]
        return arr.tobytes()
