"""`hil doctor`: check this machine for what the stack needs and say what to do about each problem.

Checks: Python version, the packages the stack imports, the default ports (HIL TCP 4560 must be free;
14550 / 14540 are where a GCS / MAVSDK listen, so "in use" there is only a note), the CAN buses usable
here (mcast loopback: a real send/receive round trip on a private bus number; socketcan:vcan0), and qemu
for the vcan VM. Each line is OK, NOTE or PROBLEM; exit 1 when a required check fails.

Every check is a small function returning `Check`, so tests can run them one by one.
"""

from __future__ import annotations

import importlib
import os
import random
import socket
import sys
from dataclasses import dataclass

from bridge.can import CanBusError, open_bus, socketcan_available
from hil.commands.up import parser
from hil.devtools.vcan_vm import find_qemu
from hil.devtools.vcan_vm_image import APT_HINT
from hil.run.stack import port_in_use

REQUIRED_PACKAGES = [
    ("numpy", "numpy"),
    ("scipy", "scipy"),
    ("numba", "numba"),
    ("pymavlink", "pymavlink"),
    ("can", "python-can"),
    ("dronecan", "dronecan"),
    ("msgpack", "msgpack"),
    ("matplotlib", "matplotlib"),
    ("mavsdk", "mavsdk"),  # `hil demo` / `hil mission` fly through MAVSDK
]
OPTIONAL_PACKAGES = [("mavsdk_grpc", "mavsdk-grpc", "used by the tests"),
                     ("pytest", "pytest", "runs the tests"),
                     ("MAVProxy", "MAVProxy", "optional GCS")]  # fmt: skip


@dataclass(frozen=True)
class Check:
    """One result: level OK / NOTE / PROBLEM; required PROBLEMs make the exit code 1."""

    name: str
    level: str
    text: str
    required: bool = True

    def line(self) -> str:
        return f"{self.level:8s} {self.name:22s} {self.text}"


def check_python() -> Check:
    v = sys.version_info
    ok = v >= (3, 11)
    text = f"{sys.version.split()[0]} ({sys.executable})"
    if not ok:
        text += ": need 3.11 or newer; install python3.11 and run ./run again"
    return Check("python", "OK" if ok else "PROBLEM", text)


def check_package(module: str, dist: str, required: bool = True, why: str = "") -> Check:
    try:
        mod = importlib.import_module(module)
    except Exception as e:
        fix = f"pip install {dist} (or run ./run to set up .venv)"
        level = "PROBLEM" if required else "NOTE"
        detail = f"not importable ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); {fix}"
        return Check(f"package {dist}", level, detail + (f"; {why}" if why else ""), required)
    ver = getattr(mod, "__version__", "")
    return Check(f"package {dist}", "OK", f"{ver or 'importable'}", required)


def check_tcp_port(port: int, what: str) -> Check:
    """The HIL port must be free for the simulator to listen (TIME_WAIT left by a stopped stack is free:
    hil.run.stack.port_in_use probes as the simulator binds)."""
    if port_in_use(port):
        return Check(
            f"port {port}/tcp",
            "PROBLEM",
            f"{what} port in use (another simulator or `hil up`?); stop it or use `hil up --hil-port N`",
        )
    return Check(f"port {port}/tcp", "OK", f"free ({what})")


def check_udp_port(port: int, what: str) -> Check:
    """GCS / MAVSDK ports: the autopilot sends there; a listener is fine (that is the GCS)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return Check(
                f"port {port}/udp",
                "NOTE",
                f"something listens ({what}: fine if it is your GCS; a second `hil mission` cannot bind it)",
                required=False,
            )
    return Check(f"port {port}/udp", "OK", f"free ({what})", required=False)


def check_mcast(bus_number: int | None = None, timeout_s: float = 2.0) -> Check:
    """Round trip of one CAN frame between two sockets of a private mcast bus (loopback only)."""

    n = bus_number if bus_number is not None else random.Random(os.urandom(8)).randint(200, 250)
    spec = f"mcast:{n}"
    a = b = None
    try:
        a, b = open_bus(spec), open_bus(spec)
        da, db = a.driver(), b.driver()
        da.send(0x1ABCDE, b"doctor", extended=True)
        f = db.receive(timeout_s)
        if f is None or bytes(f.data) != b"doctor":
            return Check(
                "CAN mcast",
                "PROBLEM",
                f"{spec}: sent a frame but did not receive it in {timeout_s:g} s; loopback multicast is "
                "blocked (firewall?) - use --bus socketcan:vcan0 or allow multicast on lo",
            )
    except (CanBusError, OSError) as e:
        return Check("CAN mcast", "PROBLEM", f"{spec}: cannot open ({e}); use --bus socketcan:vcan0")
    finally:
        for bus in (a, b):
            if bus is not None:
                bus.close()
    return Check("CAN mcast", "OK", f"loopback send/receive works (tested on {spec}); default bus mcast:0")


def check_socketcan(iface: str = "vcan0") -> Check:
    ok, reason = socketcan_available(iface)
    if ok:
        return Check(f"CAN socketcan:{iface}", "OK", "usable (--bus socketcan:vcan0)", required=False)
    return Check(
        f"CAN socketcan:{iface}",
        "NOTE",
        f"{reason}; not needed (mcast works); to get one: sudo modprobe vcan && sudo ip link add dev {iface} "
        f"type vcan && sudo ip link set up {iface}, or run tests in `hil vcan-vm`",
        required=False,
    )


def check_qemu() -> Check:
    exe = find_qemu()
    if exe:
        return Check("qemu (vcan VM)", "OK", exe, required=False)
    return Check(
        "qemu (vcan VM)", "NOTE", f"not found; only needed for `hil vcan-vm`: {APT_HINT}", required=False
    )


def run_checks(hil_port: int = 4560, gcs_port: int = 14550, api_port: int = 14540) -> list[Check]:
    checks = [check_python()]
    checks += [check_package(m, d) for m, d in REQUIRED_PACKAGES]
    checks += [check_package(m, d, required=False, why=why) for m, d, why in OPTIONAL_PACKAGES]
    checks += [
        check_tcp_port(hil_port, "HIL"),
        check_udp_port(gcs_port, "GCS / QGroundControl"),
        check_udp_port(api_port, "MAVSDK"),
    ]
    if not any(c.level == "PROBLEM" for c in checks if c.name.startswith("package")):
        checks.append(check_mcast())
        checks.append(check_socketcan())
    checks.append(check_qemu())
    return checks


def main(argv: list[str] | None = None) -> int:
    ap = parser("hil doctor", "check this machine: Python, packages, ports, CAN buses, qemu")
    ap.add_argument("--hil-port", type=int, default=4560)
    ap.add_argument("--gcs-port", type=int, default=14550)
    ap.add_argument("--api-port", type=int, default=14540)
    args = ap.parse_args(argv)
    checks = run_checks(args.hil_port, args.gcs_port, args.api_port)
    for c in checks:
        print(c.line(), flush=True)
    bad = [c for c in checks if c.level == "PROBLEM" and c.required]
    print(f"hil doctor: {len(bad)} problem(s)" if bad else "hil doctor: all required checks OK")
    return 1 if bad else 0
