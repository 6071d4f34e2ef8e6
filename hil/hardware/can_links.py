"""CAN interfaces of this machine (SocketCAN): name, up or down, controller state, bitrate, error counters.

Read from `ip -details -statistics -json link show` (iproute2) where it works, else from /sys/class/net
(type 280 is ARPHRD_CAN; sysfs has no bitrate, so it is then "unknown"; busybox's `ip` has no -json).
Our ESCs and DroneCAN's default run at 1 Mbit/s (docs/companion.md gives the `ip link set` line); a
controller in BUS-OFF sends nothing (FAIL), ERROR-PASSIVE or ERROR-WARNING means a wiring or termination
fault in the making (WARN), and restart-ms 0 leaves a bus-off controller off until someone restarts it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import dataclass

from hil.hardware.check import FAIL, OK, WARN, Check

ARPHRD_CAN = 280
BITRATE = 1_000_000  # DroneCAN's default and our ESC nodes' (docs/companion.md)
SETUP = "sudo ip link set {name} up type can bitrate 1000000 restart-ms 100"


@dataclass(frozen=True)
class CanIface:
    name: str
    kind: str  # can (a controller), vcan, vxcan, slcan shows as can
    up: bool
    state: str | None  # ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE, BUS-OFF, STOPPED, SLEEPING
    bitrate: int | None
    berr: tuple[int, int] | None  # tx, rx error counters
    restart_ms: int | None
    bus_off_count: int | None  # from the statistics (`ip -s`)


def parse_ip_json(text: str) -> list[CanIface]:
    """The CAN interfaces in the output of `ip -details [-statistics] -json link show`."""
    out = []
    for link in json.loads(text or "[]"):
        info = link.get("linkinfo") or {}
        kind = info.get("info_kind")
        if kind not in ("can", "vcan", "vxcan") and link.get("link_type") != "can":
            continue
        data = info.get("info_data") or {}
        bt = data.get("bittiming") or {}
        berr = data.get("berr_counter")
        xstats = (info.get("info_xstats") or {}) if isinstance(info.get("info_xstats"), dict) else {}
        out.append(
            CanIface(
                name=link.get("ifname", "?"),
                kind=kind or "can",
                up="UP" in (link.get("flags") or []),
                state=data.get("state"),
                bitrate=bt.get("bitrate") or data.get("bittiming_bitrate"),
                berr=(int(berr.get("tx", 0)), int(berr.get("rx", 0))) if berr else None,
                restart_ms=data.get("restart_ms"),
                bus_off_count=xstats.get("bus_off"),
            )
        )
    return out


def from_sysfs(root: str = "/sys/class/net") -> list[CanIface]:
    """The CAN interfaces sysfs shows (no state or bitrate there)."""
    out = []
    for name in sorted(os.listdir(root)) if os.path.isdir(root) else []:
        try:
            with open(os.path.join(root, name, "type")) as f:
                if int(f.read().strip()) != ARPHRD_CAN:
                    continue
            with open(os.path.join(root, name, "flags")) as f:
                up = bool(int(f.read().strip(), 16) & 0x1)  # IFF_UP
        except (OSError, ValueError):
            continue
        kind = "vcan" if name.startswith("vcan") else "can"
        out.append(CanIface(name, kind, up, None, None, None, None, None))
    return out


def list_interfaces() -> tuple[list[CanIface], str]:
    """The interfaces and where they were read from ("ip" or "sysfs")."""
    ip = shutil.which("ip")
    if ip:
        try:
            r = subprocess.run(
                [ip, "-details", "-statistics", "-json", "link", "show"],
                capture_output=True,
                text=True,
                timeout=5,
            )
            if r.returncode == 0 and r.stdout.lstrip().startswith("["):
                return parse_ip_json(r.stdout), "ip"
        except (OSError, subprocess.SubprocessError, ValueError):
            pass
    return from_sysfs(), "sysfs"


def judge(i: CanIface, needed: bool) -> Check:
    name = f"CAN {i.name}"
    bad = FAIL if needed else WARN
    if not i.up:
        fix = SETUP.format(name=i.name) if i.kind == "can" else f"sudo ip link set {i.name} up"
        return Check(name, bad, f"{i.kind}, down: {fix}")
    if i.kind != "can":
        return Check(name, OK, f"{i.kind}, up (a virtual bus: no controller, no bitrate)")
    parts = [i.state or "state unknown", f"{i.bitrate} bit/s" if i.bitrate else "bitrate unknown"]
    if i.berr is not None:
        parts.append(f"berr tx {i.berr[0]} rx {i.berr[1]}")
    if i.restart_ms is not None:
        parts.append(f"restart-ms {i.restart_ms}")
    if i.bus_off_count:
        parts.append(f"{i.bus_off_count} bus-off since up")
    text = ", ".join(parts)
    if i.state in ("BUS-OFF", "STOPPED"):
        return Check(
            name, FAIL, f"{text}: sends nothing; check wiring, termination (120 ohm each end) and power"
        )
    if i.state in ("ERROR-PASSIVE", "ERROR-WARNING"):
        return Check(name, WARN, f"{text}: errors on the bus: termination, bitrate of the other nodes?")
    if i.bitrate is not None and i.bitrate != BITRATE:
        return Check(name, WARN, f"{text}: our ESCs run at {BITRATE} bit/s: {SETUP.format(name=i.name)}")
    if i.restart_ms == 0:
        return Check(name, WARN, f"{text}: after a bus-off it stays off: {SETUP.format(name=i.name)}")
    return Check(name, OK, text)


def check_can_interfaces(needed: tuple[str, ...] = ()) -> list[Check]:
    """A line per CAN interface (those in `needed` must exist and be up)."""
    ifaces, source = list_interfaces()
    names = {i.name for i in ifaces}
    out = [
        Check(f"CAN {n}", FAIL, f"no such interface (read from {source})") for n in needed if n not in names
    ]
    out += [judge(i, i.name in needed) for i in ifaces]
    if not ifaces:
        out.append(
            Check(
                "CAN interfaces",
                WARN,
                f"none (read from {source}): a USB-CAN adapter with a kernel driver (gs_usb, peak_usb) shows "
                "as can0; an slcan one (CANable with slcan firmware) is used through python-can",
            )
        )
    return out
