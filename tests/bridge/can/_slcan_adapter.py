"""An slcan (Lawicel ASCII) USB-CAN adapter emulated on a pty, for tests: python-can's slcan interface opens
`adapter.path` as it would /dev/ttyACM0 of a CANable, and the adapter bridges to a bridge.can bus.

The protocol as CANable / Lawicel adapters speak it (commands end with CR; OK is CR, error is BEL):
- `S0`..`S8` set the bit rate (10k, 20k, 50k, 100k, 125k, 250k, 500k, 800k, 1M), only while closed;
- `O` open, `L` open listen-only, `C` close; `V` version -> `V1013`, `N` serial -> `NHIL1`, `F` status
  flags -> `F00`;
- `tIIILDD..` (11-bit id) and `TIIIIIIIILDD..` (29-bit) transmit: -> `z` / `Z` then CR when open (not
  listen-only), BEL otherwise; `r`/`R` remote frames likewise;
- frames from the bus go to the host as `t...`/`T...` + CR while open.

Faults: `unplug()` closes the pty's master side, as pulling the USB plug removes the tty: the host's next
write fails with EIO and its reads with an error. With `link` (a path, as /dev/serial/by-id/... names a USB
adapter) the host opens the adapter through that symlink: `unplug()` also removes it, `replug()` makes a
new pty (a new /dev/pts/N, as a replugged adapter may get a new ttyACMn) and points the link at it, the
adapter closed and its bit rate unset as after power-up.
"""

from __future__ import annotations

import os
import select
import threading
import tty

from dronecan.driver.common import CANFrame

from bridge.can import CanBus

BITRATES = {0: 10_000, 1: 20_000, 2: 50_000, 3: 100_000, 4: 125_000, 5: 250_000, 6: 500_000, 7: 800_000}
BITRATES[8] = 1_000_000
OK, ERROR = b"\r", b"\a"


class SlcanAdapter:
    """The emulated adapter: `path` is the host's tty; `bus` the CAN side (frames bridged both ways)."""

    def __init__(self, bus: CanBus, link: str | None = None) -> None:
        self._link = link
        self._new_pty()
        self.bus = bus
        self.driver = bus.driver()
        self.bitrate: int | None = None
        self.is_open = False
        self.listen_only = False
        self.commands: list[str] = []  # every command line received (for assertions)
        self.to_bus = 0
        self.to_host = 0
        self._stop = False
        self._lock = threading.Lock()
        self.plugs = 1
        self._thread = threading.Thread(target=self._run, name="slcan-adapter", daemon=True)
        self._thread.start()

    def _new_pty(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self._slave = slave  # kept open so the host's open/close never hangs the pty up
        self.tty = os.ttyname(slave)
        if self._link is None:
            self.path = self.tty
            return
        tmp = f"{self._link}.new"
        os.symlink(self.tty, tmp)
        os.replace(tmp, self._link)
        self.path = self._link

    # --- the host side -----------------------------------------------------------------------------------
    def _reply(self, data: bytes) -> None:
        try:
            os.write(self.master, data)
        except OSError:
            pass

    def _command(self, line: str) -> None:
        self.commands.append(line)
        c = line[:1]
        if c == "S" and line[1:].isdigit() and int(line[1:]) in BITRATES and not self.is_open:
            self.bitrate = BITRATES[int(line[1:])]
            self._reply(OK)
        elif c in ("O", "L") and not self.is_open:
            self.is_open, self.listen_only = True, c == "L"
            self._reply(OK)
        elif c == "C":
            self.is_open = False
            self._reply(OK)
        elif c == "V":
            self._reply(b"V1013" + OK)
        elif c == "N":
            self._reply(b"NHIL1" + OK)
        elif c == "F":
            self._reply(b"F00" + OK)
        elif c in ("t", "T", "r", "R"):
            frame = self._parse_frame(line)
            if frame is None or not self.is_open or self.listen_only:
                self._reply(ERROR)
                return
            if c in ("t", "T"):
                self.bus.transmit(frame, origin=self.driver)
                self.to_bus += 1
            self._reply((b"z" if c in ("t", "r") else b"Z") + OK)
        else:
            self._reply(ERROR)

    @staticmethod
    def _parse_frame(line: str) -> CANFrame | None:
        ext = line[0] in ("T", "R")
        n = 8 if ext else 3
        try:
            can_id, dlc = int(line[1 : 1 + n], 16), int(line[1 + n])
            data = bytes.fromhex(line[2 + n : 2 + n + 2 * dlc]) if line[0] in ("t", "T") else b""
        except (ValueError, IndexError):
            return None
        if dlc > 8 or (line[0] in ("t", "T") and len(data) != dlc):
            return None
        return CANFrame(can_id, bytearray(data), ext)

    # --- the bus side -------------------------------------------------------------------------------------
    def _forward(self) -> None:
        for f in self.driver.receive_all():
            if not self.is_open:
                continue
            head = f"T{f.id:08X}" if f.extended else f"t{f.id:03X}"
            self._reply(f"{head}{len(f.data)}{bytes(f.data).hex().upper()}".encode() + OK)
            self.to_host += 1

    def _run(self) -> None:
        buf = b""
        while not self._stop:
            with self._lock:
                if self.master < 0:
                    return
                fds = [self.master] + ([self.bus.fileno()] if self.bus.fileno() >= 0 else [])
            try:
                readable, _, _ = select.select(fds, [], [], 0.002)
            except (OSError, ValueError):
                return
            with self._lock:
                if self.master < 0:
                    return
                if self.master in readable:
                    try:
                        buf += os.read(self.master, 4096)
                    except OSError:
                        return
                    while True:
                        for sep in (b"\r", b"\n"):
                            i = buf.find(sep)
                            if i >= 0:
                                break
                        if i < 0:
                            break
                        line, buf = buf[:i].decode(errors="replace"), buf[i + 1 :]
                        if line:
                            self._command(line)
                self._forward()

    # --- faults and teardown --------------------------------------------------------------------------------
    def unplug(self) -> None:
        """Pull the plug: the pty's master closes (the host's writes then fail with EIO); the link goes."""
        with self._lock:
            if self.master >= 0:
                os.close(self.master)
                self.master = -1
            if self._link is not None and os.path.lexists(self._link):
                os.unlink(self._link)

    def replug(self) -> None:
        """Plug it back (needs `link`): a new pty behind the same link, the adapter closed, as powered up."""
        assert self._link is not None, "replug needs the adapter opened through a link"
        self._thread.join(timeout=2.0)
        try:
            os.close(self._slave)
        except OSError:
            pass
        with self._lock:
            self._new_pty()
            self.is_open, self.bitrate = False, None
            self.plugs += 1
        self._thread = threading.Thread(target=self._run, name="slcan-adapter", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop = True
        self.unplug()
        self._thread.join(timeout=2.0)
        try:
            os.close(self._slave)
        except OSError:
            pass
        self.driver.close()
