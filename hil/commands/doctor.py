"""`hil doctor`: check this machine for what the stack needs and say what to do about each problem.

Plain `hil doctor` (the simulation machine): Python, the packages the stack imports, the default ports (HIL
TCP 4560 must be free; 14550 / 14540 are where a GCS / MAVSDK listen, so "in use" there is only a warning),
the CAN buses usable here (mcast loopback: a real send/receive round trip on a private bus number;
socketcan:vcan0), and qemu for the vcan VM.

`hil doctor --hardware` (a companion computer, docs/companion.md): Python, the autopilot's packages, where
numba's cache goes, real-time priority, the serial ports and their owners, the CAN interfaces
(hil.hardware); with `--board LINK` the flight controller's HEARTBEAT and stream rates, with `--can SPEC`
the DroneCAN nodes heard on that bus against the vehicle's ESCs.

Each line is ok, warn or fail with the reason; exit 1 when any check fails. Every check is a small function
returning Check lines, so tests can run them one by one.
"""

from __future__ import annotations

import importlib
import os
import random
import resource
import socket
import sys

from autopilot.numba_cache import PACKAGE_DIR, choose_numba_cache_dir, writable_dir
from bridge.can import CanBusError, open_bus, socketcan_available
from bridge.mavlink.endpoint import parse_endpoint
from hil.commands.up import parser
from hil.devtools.vcan_vm import find_qemu
from hil.devtools.vcan_vm_image import APT_HINT
from hil.hardware.board import HEARTBEAT_TIMEOUT_S, WINDOW_S, check_board
from hil.hardware.can_links import check_can_interfaces
from hil.hardware.can_nodes import LISTEN_S, check_can_nodes
from hil.hardware.check import FAIL, OK, WARN, Check, guarded
from hil.hardware.serial_ports import check_serial_ports
from hil.run.stack import port_in_use

# the autopilot's (the base install, pyproject.toml [project] dependencies): (module, distribution)
AUTOPILOT_PACKAGES = [
    ("numpy", "numpy"),
    ("scipy", "scipy"),
    ("numba", "numba"),
    ("pymavlink", "pymavlink"),
    ("can", "python-can"),
    ("dronecan", "dronecan"),
    ("msgpack", "msgpack"),
]
# the simulation machine's extras: (module, distribution, what needs it, the extra that installs it)
SIM_PACKAGES = [
    ("matplotlib", "matplotlib", "plots of `hil scenario`, `hil demo`, `hil compare`", "plots"),
    ("mavsdk", "mavsdk", "`hil demo` and `hil mission` fly through MAVSDK", "gcs-client"),
]
OPTIONAL_PACKAGES = [("mavsdk_grpc", "mavsdk-grpc", "used by the tests"),
                     ("pytest", "pytest", "runs the tests"),
                     ("MAVProxy", "MAVProxy", "optional GCS")]  # fmt: skip
DEFAULT_VEHICLE = "bluerov2-heavy"  # hil-autopilot's default, the reference vehicle


def check_python() -> Check:
    v = sys.version_info
    text = f"{sys.version.split()[0]} ({sys.executable})"
    if v < (3, 11):
        return Check("python", FAIL, text + ": need 3.11 or newer; install python3.11 and run ./run again")
    return Check("python", OK, text)


def check_package(module: str, dist: str, missing: str = FAIL, why: str = "", extra: str = "") -> Check:
    try:
        mod = importlib.import_module(module)
    except Exception as e:
        fix = (
            f"pip install 'hil-stack[{extra}]'"
            if extra
            else f"pip install {dist} (or run ./run to set up .venv)"
        )
        detail = f"not importable ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); {fix}"
        return Check(f"package {dist}", missing, detail + (f"; {why}" if why else ""))
    ver = getattr(mod, "__version__", "")
    return Check(f"package {dist}", OK, f"{ver or 'importable'}")


def check_tcp_port(port: int, what: str) -> Check:
    """The HIL port must be free for the simulator to listen (TIME_WAIT left by a stopped stack is free:
    hil.run.stack.port_in_use probes as the simulator binds)."""
    if port_in_use(port):
        return Check(
            f"port {port}/tcp",
            FAIL,
            f"{what} port in use (another simulator or `hil up`?); stop it or use `hil up --hil-port N`",
        )
    return Check(f"port {port}/tcp", OK, f"free ({what})")


def check_udp_port(port: int, what: str) -> Check:
    """GCS / MAVSDK ports: the autopilot sends there; a listener is fine (that is the GCS)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return Check(
                f"port {port}/udp",
                WARN,
                f"something listens ({what}: fine if it is your GCS; a second `hil mission` cannot bind it)",
            )
    return Check(f"port {port}/udp", OK, f"free ({what})")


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
                FAIL,
                f"{spec}: sent a frame but did not receive it in {timeout_s:g} s; loopback multicast is "
                "blocked (firewall?) - use --bus socketcan:vcan0 or allow multicast on lo",
            )
    except (CanBusError, OSError) as e:
        return Check("CAN mcast", FAIL, f"{spec}: cannot open ({e}); use --bus socketcan:vcan0")
    finally:
        for bus in (a, b):
            if bus is not None:
                bus.close()
    return Check("CAN mcast", OK, f"loopback send/receive works (tested on {spec}); default bus mcast:0")


def check_socketcan(iface: str = "vcan0") -> Check:
    ok, reason = socketcan_available(iface)
    if ok:
        return Check(f"CAN socketcan:{iface}", OK, "usable (--bus socketcan:vcan0)")
    return Check(
        f"CAN socketcan:{iface}",
        WARN,
        f"{reason}; not needed (mcast works); to get one: sudo modprobe vcan && sudo ip link add dev {iface} "
        f"type vcan && sudo ip link set up {iface}, or run tests in `hil vcan-vm`",
    )


def check_qemu() -> Check:
    exe = find_qemu()
    if exe:
        return Check("qemu (vcan VM)", OK, exe)
    return Check("qemu (vcan VM)", WARN, f"not found; only needed for `hil vcan-vm`: {APT_HINT}")


def check_numba_cache() -> Check:
    """Where the autopilot's compiled kernels are kept (autopilot.numba_cache) and that it can write there."""
    set_dir = os.environ.get("NUMBA_CACHE_DIR")
    if set_dir:
        if writable_dir(set_dir):
            return Check("numba cache", OK, f"{set_dir} (NUMBA_CACHE_DIR), writable")
        return Check(
            "numba cache", FAIL, f"{set_dir} (NUMBA_CACHE_DIR) is not writable: every start compiles"
        )
    where = choose_numba_cache_dir(os.environ, os.path.join(PACKAGE_DIR, "__pycache__"))
    if where is None and writable_dir(os.path.join(PACKAGE_DIR, "__pycache__")):
        return Check(
            "numba cache", OK, f"beside the code ({os.path.dirname(PACKAGE_DIR)}/*/__pycache__), writable"
        )
    if where is None:
        return Check("numba cache", FAIL, "no writable place: set NUMBA_CACHE_DIR (docs/companion.md)")
    return Check(
        "numba cache", OK, f"{where} (the code's folder is read-only; autopilot.numba_cache picks it)"
    )


def check_realtime() -> Check:
    """Whether this user may raise the loop to a real-time priority (the systemd unit's LimitRTPRIO=)."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    if os.geteuid() == 0:
        return Check(
            "real-time priority", OK, "root: SCHED_FIFO allowed (the unit runs as a user: LimitRTPRIO=)"
        )
    if soft == 0:
        return Check(
            "real-time priority",
            WARN,
            "RLIMIT_RTPRIO 0: the loop cannot run SCHED_FIFO; the systemd unit sets LimitRTPRIO= and "
            "CPUSchedulingPolicy=fifo (deploy/systemd/hil-autopilot.service)",
        )
    return Check("real-time priority", OK, f"RLIMIT_RTPRIO {soft}")


def run_checks(hil_port: int = 4560, gcs_port: int = 14550, api_port: int = 14540) -> list[Check]:
    checks = [check_python()]
    checks += [check_package(m, d) for m, d in AUTOPILOT_PACKAGES]
    checks += [check_package(m, d, WARN, why, extra) for m, d, why, extra in SIM_PACKAGES]
    checks += [check_package(m, d, WARN, why) for m, d, why in OPTIONAL_PACKAGES]
    checks += [
        check_tcp_port(hil_port, "HIL"),
        check_udp_port(gcs_port, "GCS / QGroundControl"),
        check_udp_port(api_port, "MAVSDK"),
    ]
    if not any(c.level == FAIL for c in checks if c.name.startswith("package")):
        checks.append(check_mcast())
        checks.append(check_socketcan())
    checks.append(check_qemu())
    return checks


def hardware_checks(args) -> list[Check]:
    """The companion computer's checks; each device check is guarded (a missing device is a line)."""
    serial_needed = ()
    board_serial = False
    if args.board:
        try:
            ep = parse_endpoint(args.board)
            board_serial = ep.kind == "serial"
            serial_needed = (ep.host,) if board_serial else ()
        except ValueError as e:
            return [Check("board", FAIL, str(e))]
    can_ifaces = ()
    if args.can and args.can.startswith("socketcan:"):
        can_ifaces = (args.can.partition(":")[2],)
    checks = [check_python()]
    checks += [check_package(m, d) for m, d in AUTOPILOT_PACKAGES]
    checks.append(
        check_package("serial", "pyserial", FAIL if board_serial else WARN, "serial links", "companion")
    )
    checks.append(check_numba_cache())
    checks.append(check_realtime())
    checks += guarded("serial ports", check_serial_ports, serial_needed)
    checks += guarded("CAN interfaces", check_can_interfaces, can_ifaces)
    if args.board:
        window = args.rate_window
        checks += guarded("board", check_board, args.board, args.board_timeout, window, not args.listen_only)
    if args.can:
        checks += guarded(f"CAN bus {args.can}", check_can_nodes, args.can, args.can_listen, args.vehicle)
    return checks


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise ValueError(text)
    return v


def main(argv: list[str] | None = None) -> int:
    ap = parser(
        "hil doctor", "check this machine: Python, packages, ports, CAN buses, qemu; --hardware: devices"
    )
    ap.add_argument("--hil-port", type=int, default=4560)
    ap.add_argument("--gcs-port", type=int, default=14550)
    ap.add_argument("--api-port", type=int, default=14540)
    hw = ap.add_argument_group("companion computer (--board and --can imply --hardware)")
    hw.add_argument(
        "--hardware", action="store_true", help="serial ports, CAN interfaces, numba cache, priority"
    )
    hw.add_argument(
        "--board", metavar="LINK", help="the flight controller's link, e.g. serial:/dev/ttyACM0:115200"
    )
    hw.add_argument("--board-timeout", type=_positive, default=HEARTBEAT_TIMEOUT_S, metavar="S",
                    help=f"wait S seconds for its HEARTBEAT (default {HEARTBEAT_TIMEOUT_S:g})")  # fmt: skip
    hw.add_argument("--rate-window", type=_positive, default=WINDOW_S, metavar="S",
                    help=f"count each stream for S seconds (default {WINDOW_S:g})")  # fmt: skip
    hw.add_argument(
        "--listen-only", action="store_true", help="do not request the streams (SET_MESSAGE_INTERVAL)"
    )
    hw.add_argument(
        "--can", metavar="SPEC", help="listen for DroneCAN nodes on this bus, e.g. socketcan:can0"
    )
    hw.add_argument("--can-listen", type=_positive, default=LISTEN_S, metavar="S",
                    help=f"listen S seconds (default {LISTEN_S:g})")  # fmt: skip
    hw.add_argument(
        "--vehicle", default=DEFAULT_VEHICLE, help="whose ESC nodes to expect (default %(default)s)"
    )
    args = ap.parse_args(argv)
    if args.hardware or args.board or args.can:
        checks = hardware_checks(args)
    else:
        checks = run_checks(args.hil_port, args.gcs_port, args.api_port)
    for c in checks:
        print(c.line(), flush=True)
    bad = [c for c in checks if c.level == FAIL]
    print(f"hil doctor: {len(bad)} check(s) failed" if bad else "hil doctor: no check failed")
    return 1 if bad else 0
