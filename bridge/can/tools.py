"""Small CAN bus tools (also the second-process client of the integration tests).

python -m bridge.can.tools monitor --bus mcast:1 [--duration 5]        # print frames
python -m bridge.can.tools send --bus mcast:1 --id 0x1404060a --data 0102c0 [--std]
python -m bridge.can.tools esc --bus mcast:1 --cmd 0.5,-0.2 [--rate 50] [--duration 5] [--node-id 100]
    # publish RawCommand at --rate Hz, print each esc.Status as "status esc=I node=N rpm=R ..."
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from bridge.can import open_bus
from bridge.dronecan.port import DroneCanPort, EscStatusListener, RawCommandPublisher


def _monitor(args: argparse.Namespace) -> int:
    bus = open_bus(args.bus)
    d = bus.driver()
    print(f"monitoring {args.bus}", flush=True)
    t_end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    try:
        while time.monotonic() < t_end:
            f = d.receive(0.2)
            if f is not None:
                print(
                    f"{'X' if f.extended else 'S'} {f.id:08x} [{len(f.data)}] {bytes(f.data).hex()}",
                    flush=True,
                )
    except KeyboardInterrupt:
        pass
    print(f"counters {bus.counters}", flush=True)
    bus.close()
    return 0


def _send(args: argparse.Namespace) -> int:
    bus = open_bus(args.bus)
    bus.driver().send(int(args.id, 0), bytes.fromhex(args.data), extended=not args.std)
    print("sent", flush=True)
    bus.close()
    return 0


def _esc(args: argparse.Namespace) -> int:
    cmds = [float(c) for c in args.cmd.split(",")] if args.cmd else []
    port = DroneCanPort(args.bus, node_id=args.node_id, name="org.hilstack.can-tool")
    pub, listener = RawCommandPublisher(port), EscStatusListener(port)
    seen = 0
    print(f"esc client on {args.bus} sending {cmds}", flush=True)
    t_end = time.monotonic() + args.duration
    next_pub = time.monotonic()
    try:
        while (now := time.monotonic()) < t_end:
            if cmds and now >= next_pub:
                pub.publish(cmds)
                next_pub += 1.0 / args.rate
            port.poll(now)
            if listener.count != seen:
                seen = listener.count
                for s in sorted(listener.latest.values(), key=lambda s: s.esc_index):
                    print(
                        f"status esc={s.esc_index} node={s.node_id} rpm={s.rpm} V={s.voltage:.2f} "
                        f"A={s.current:.2f} T={s.temperature_k:.1f}",
                        flush=True,
                    )
            port.bus.wait(max(0.0, min(0.02, next_pub - time.monotonic())))
    except KeyboardInterrupt:
        pass
    print(f"sent {pub.sent} RawCommands; counters {port.counters}", flush=True)
    port.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bridge.can.tools")
    sub = ap.add_subparsers(dest="cmd_name", required=True)
    m = sub.add_parser("monitor")
    m.add_argument("--bus", required=True)
    m.add_argument("--duration", type=float, default=0.0)
    s = sub.add_parser("send")
    s.add_argument("--bus", required=True)
    s.add_argument("--id", required=True)
    s.add_argument("--data", default="")
    s.add_argument("--std", action="store_true", help="11-bit id")
    e = sub.add_parser("esc")
    e.add_argument("--bus", required=True)
    e.add_argument("--cmd", default="", help="normalised commands, comma separated")
    e.add_argument("--rate", type=float, default=50.0)
    e.add_argument("--duration", type=float, default=5.0)
    e.add_argument("--node-id", type=int, default=100)
    args = ap.parse_args(argv)
    return {"monitor": _monitor, "send": _send, "esc": _esc}[args.cmd_name](args)


if __name__ == "__main__":
    sys.exit(main())
