"""Small CAN bus tools (also the second-process client of the integration tests).

python -m bridge.can.tools monitor --bus mcast:1 [--duration 5]        # print frames
python -m bridge.can.tools send --bus mcast:1 --id 0x1404060a --data 0102c0 [--std]
python -m bridge.can.tools esc --bus mcast:1 --cmd 0.5,-0.2 [--rate 50] [--duration 5] [--node-id 100]
    # publish RawCommand at --rate Hz, print each esc.Status as "status esc=I node=N rpm=R ..."
python -m bridge.can.tools load --bus mcast:1 [--duration 10] [--bitrate 1000000]
    # count the frames on the bus per DroneCAN type and what they cost at --bitrate (bridge.can.load)
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import dronecan

from bridge.can import open_bus
from bridge.can.load import bus_load, frame_bits
from bridge.dronecan.port import SRV, DroneCanPort, EscStatusListener, RawCommandPublisher, id_fields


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


def _type_name(frame) -> str:
    """The DroneCAN data type of a frame (from its CAN id), e.g. 'uavcan.equipment.esc.RawCommand'."""
    if not frame.extended:
        return "11-bit id"
    kind, type_id, _src, _dest = id_fields(frame.id)
    t = dronecan.DATATYPES.get((type_id, kind))
    return (t.full_name if t is not None else f"type {type_id}") + (" (service)" if kind == SRV else "")


def _load(args: argparse.Namespace) -> int:
    bus = open_bus(args.bus)
    d = bus.driver()
    frames = []
    t0 = time.monotonic()
    t_end = t0 + args.duration
    while (now := time.monotonic()) < t_end:
        bus.wait(min(0.05, t_end - now))
        frames += d.receive_all()
    seconds = time.monotonic() - t0
    bus.close()
    total = bus_load(frames, seconds, args.bitrate)
    print(f"{len(frames)} frames in {seconds:.2f} s on {args.bus}; at {args.bitrate} bit/s:")
    by_type: dict[str, list] = {}
    for f in frames:
        by_type.setdefault(_type_name(f), []).append(f)
    for name, fs in sorted(by_type.items(), key=lambda kv: -len(kv[1])):
        part = bus_load(fs, seconds, args.bitrate)
        mean = sum(map(frame_bits, fs)) / len(fs)
        print(
            f"  {name:45s} {part.frames_per_s:8.1f} frames/s  {mean:6.1f} bits/frame  "
            f"{part.bits_per_s / 1000:8.1f} kbit/s  {100 * part.fraction:5.2f} %"
        )
    print(
        f"  {'total':45s} {total.frames_per_s:8.1f} frames/s  {'':16s} "
        f"{total.bits_per_s / 1000:8.1f} kbit/s  {100 * total.fraction:5.2f} %"
    )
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
    lo = sub.add_parser("load")
    lo.add_argument("--bus", required=True)
    lo.add_argument("--duration", type=float, default=10.0)
    lo.add_argument("--bitrate", type=int, default=1_000_000)
    args = ap.parse_args(argv)
    return {"monitor": _monitor, "send": _send, "esc": _esc, "load": _load}[args.cmd_name](args)


if __name__ == "__main__":
    sys.exit(main())
