"""`hil fault`: inject or clear a fault in a running simulator through its control port (UDP JSON).

    hil fault --port PORT TARGET MODE [--index I] [--duration S] [--magnitude X]
    hil fault --port PORT esc silent --index 1 --duration 5
    hil fault --port PORT pressure bias --magnitude 5000     # +5000 Pa until cleared
    hil fault --port PORT pressure clear
    hil fault --port PORT all clear
    hil fault --port PORT status                            # list the active faults

Sends one JSON datagram to 127.0.0.1:PORT and prints the one-line JSON ack. Exit 0 when the simulator
accepted it, 1 when it refused it (the ack says why), 2 on bad options or no answer (simulator not running
with --control-port; `hil up` prints the port).
"""

from __future__ import annotations

import argparse
import json
import socket

from hil.commands.up import parser
from hil.errors import UserError
from vehicle_sim.faults.board import TARGET_MODES


def send_fault(port: int, request: dict, timeout_s: float = 2.0, tries: int = 3) -> dict:
    """Send ``request`` to the control port on 127.0.0.1 and return the decoded ack (TimeoutError if none).

    A spec that changes nothing twice (same target and mode) is safe to resend, so a lost datagram is
    retried up to ``tries`` times."""
    data = json.dumps(request).encode()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s / max(1, tries))
        for _ in range(max(1, tries)):
            s.sendto(data, ("127.0.0.1", int(port)))
            try:
                reply, _ = s.recvfrom(65535)
            except (TimeoutError, ConnectionRefusedError):
                continue
            return json.loads(reply.decode())
    raise TimeoutError(f"no answer from the simulator's control port 127.0.0.1:{port}")


def build_request(args: argparse.Namespace) -> dict:
    if args.target == "status":
        return {"type": "status"}
    req: dict = {"target": args.target, "mode": args.mode}
    if args.index is not None:
        req["index"] = args.index
    if args.duration is not None:
        req["duration_s"] = args.duration
    if args.magnitude is not None:
        req["magnitude"] = args.magnitude
    return req


def main(argv: list[str] | None = None) -> int:
    targets = ", ".join(f"{t} ({'|'.join(m)})" for t, m in TARGET_MODES.items())
    ap = parser("hil fault", "inject or clear a fault in a running simulator (its --control-port)")
    ap.add_argument("--port", type=int, required=True, help="the simulator's control port (hil up prints it)")
    ap.add_argument("target", help=f"fault target: {targets}; 'all' (with clear) or 'status'")
    ap.add_argument("mode", nargs="?", default=None, help="fault mode, or 'clear'")
    ap.add_argument("--index", type=int, default=None, help="esc/thruster: 0-based thruster position")
    ap.add_argument("--duration", type=float, default=None, help="sim seconds (default: until cleared)")
    ap.add_argument("--magnitude", type=float, default=None, help="spike/bias size, SI (rad/s, Pa, m)")
    args = ap.parse_args(argv)
    if not 1 <= args.port <= 65535:
        raise UserError(f"--port {args.port} is not a port (1..65535)")
    if args.target != "status" and args.mode is None:
        raise UserError(f"give a MODE for {args.target}, e.g. `hil fault --port {args.port} pressure freeze`")
    try:
        ack = send_fault(args.port, build_request(args))
    except (TimeoutError, OSError, ValueError) as e:
        raise UserError(f"{e}; is the simulator running with --control-port {args.port}?") from None
    print(json.dumps(ack), flush=True)
    return 0 if ack.get("ok") else 1
