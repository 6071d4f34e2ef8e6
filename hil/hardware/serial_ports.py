"""Serial ports of a companion computer: which exist, their owner, group and mode, whether this user may
open them, their /dev/serial/by-id names, and which processes hold them open.

A flight controller on USB is /dev/ttyACM* (CDC ACM: Pixhawk, Navigator's RP2040 bridge) or /dev/ttyUSB*
(FTDI/CP210x adapters, SiK radios); a Pi's UART is /dev/ttyAMA* (serial0 links to it). The device is
`root:dialout` mode 0660 on Debian and Raspberry Pi OS, so the autopilot's user must be in `dialout`
(the systemd unit adds it with SupplementaryGroups=). Two processes reading one port split its bytes
between them, so a holder other than the one that should read it is named.
"""

from __future__ import annotations

import glob
import grp
import os
import pwd
import stat
from dataclasses import dataclass

from hil.hardware.check import FAIL, OK, WARN, Check

PATTERNS = ("ttyACM*", "ttyUSB*", "ttyAMA*", "ttyTHS*", "serial[0-9]")


@dataclass(frozen=True)
class Port:
    path: str  # the device node (symlinks resolved)
    owner: str
    group: str
    mode: int
    aliases: tuple[str, ...]  # /dev/serial/by-id names and other links given
    holders: tuple[tuple[int, str], ...]  # (pid, command name) with it open
    access: bool  # this process may open it read-write


def _name(getter, ident: int) -> str:
    try:
        return getter(ident)[0]
    except KeyError:
        return str(ident)


def holders(path: str, proc: str = "/proc") -> tuple[tuple[int, str], ...]:
    """Processes with `path` open (their /proc/PID/fd links), of those this user may inspect (root: all)."""
    out = []
    me = os.getpid()
    for pid_dir in glob.glob(os.path.join(proc, "[0-9]*")):
        pid = int(os.path.basename(pid_dir))
        if pid == me:
            continue
        try:
            fds = os.listdir(os.path.join(pid_dir, "fd"))
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(os.path.join(pid_dir, "fd", fd)) == path:
                    with open(os.path.join(pid_dir, "comm")) as f:
                        out.append((pid, f.read().strip()))
                    break
            except OSError:
                continue
    return tuple(sorted(out))


def describe(path: str, aliases: tuple[str, ...] = ()) -> Port:
    real = os.path.realpath(path)
    st = os.stat(real)
    return Port(
        path=real,
        owner=_name(pwd.getpwuid, st.st_uid),
        group=_name(grp.getgrgid, st.st_gid),
        mode=stat.S_IMODE(st.st_mode),
        aliases=aliases,
        holders=holders(real),
        access=os.access(real, os.R_OK | os.W_OK),
    )


def find_ports(dev: str = "/dev", extra: tuple[str, ...] = ()) -> dict[str, tuple[str, ...]]:
    """Device node -> its alias links (by-id names, the paths given in `extra`)."""
    ports: dict[str, list[str]] = {}
    for pat in PATTERNS:
        for p in glob.glob(os.path.join(dev, pat)):
            real = os.path.realpath(p)
            ports.setdefault(real, [])
            if real != p:
                ports[real].append(p)
    for link in sorted(glob.glob(os.path.join(dev, "serial", "by-id", "*"))) + list(extra):
        real = os.path.realpath(link)
        if os.path.exists(real):
            ports.setdefault(real, [])
            if link != real:
                ports[real].append(link)
    return {k: tuple(sorted(set(v))) for k, v in sorted(ports.items())}


def judge(port: Port, needed: bool, in_groups: bool) -> Check:
    """One line for a port. `needed`: a link the autopilot will open (a problem is FAIL, not WARN)."""
    bad = FAIL if needed else WARN
    also = f" ({', '.join(port.aliases)})" if port.aliases else ""
    who = f"{port.owner}:{port.group} {port.mode:04o}"
    name = f"serial {port.path}"
    if not port.access:
        join = "" if in_groups else f"; sudo usermod -aG {port.group} $USER and log in again"
        return Check(name, bad, f"{who}{also}: no read/write access for this user{join}")
    if port.holders:
        held = ", ".join(f"pid {pid} ({comm})" for pid, comm in port.holders)
        return Check(name, bad, f"{who}{also}: held by {held}; two readers split the bytes: stop it first")
    return Check(name, OK, f"{who}{also}: free, read/write ok")


def check_serial_ports(needed: tuple[str, ...] = (), dev: str = "/dev") -> list[Check]:
    """A line per serial port found (and per port in `needed`, which must exist)."""
    out = []
    ports = find_ports(dev, tuple(p for p in needed if os.path.exists(p)))
    needed_real = {os.path.realpath(p) for p in needed}
    groups = set(os.getgroups()) | {os.getgid()}
    for path in needed:
        if not os.path.exists(path):
            out.append(
                Check(
                    f"serial {path}", FAIL, "no such device: plugged in? (dmesg | tail; ls /dev/serial/by-id)"
                )
            )
    for real, aliases in ports.items():
        try:
            p = describe(real, aliases)
        except OSError as e:  # unplugged between the listing and now
            out.append(Check(f"serial {real}", FAIL if real in needed_real else WARN, f"vanished: {e}"))
            continue
        in_groups = _gid(p.group) in groups
        out.append(judge(p, real in needed_real, in_groups))
    if not ports and not needed:
        out.append(
            Check(
                "serial ports",
                WARN,
                f"none found ({', '.join(PATTERNS)} under {dev}): flight controller on USB?",
            )
        )
    return out


def _gid(group: str) -> int:
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        return int(group) if group.isdigit() else -1
