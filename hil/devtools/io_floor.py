"""The I/O floor of the two-process lockstep pair: its wire traffic per control step, with no work between.

    python -m hil.devtools.io_floor [--steps 4000] [--hil-writes 2] [--status-frames 5] [--command-frames 3]
                                    [--gcs-datagrams 1] [--cpu one|any] [--sweep]

Two processes play the simulator and the autopilot of `hil bench --only lockstep` at `--lockstep-every 5`,
each control step (20 ms of sim time) exchanging what the real pair exchanges (docs/benchmarks.md, "System
calls per control step"): the simulator writes the HIL link's TCP stream ``--hil-writes`` times (the four
unwaited HIL_SENSOR ticks, then the waited one: 420 bytes in all) and sends ``--status-frames`` CAN frames
(esc.Status of 8 ESCs at 10 Hz, 3 frames each, and NodeStatus: ~5 per step), then waits for the answer; the
autopilot reads until the step's bytes are in, sends ``--command-frames`` CAN frames (one RawCommand of 8
ESCs: 3 frames) and ``--gcs-datagrams`` UDP datagrams (its GCS telemetry, ~1.3 per step) and answers
(HIL_ACTUATOR_CONTROLS, 93 bytes). The CAN frames go through the project's own bus (bridge.can.McastBus: the
same sockets, kernel filter and batched reads as the stack), so the floor is the kernel's cost plus the bus
layer's, no DroneCAN, MAVLink or physics.

What it answers: how fast the pair could go if every Python layer above the sockets cost nothing, and what
each part of the traffic costs (``--sweep``: the pattern, then with one change each). ArduSub SITL, one
process, runs ~86x with ~12 ms CPU per sim s on this machine; a target above this floor needs less traffic
per step, not only faster code.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

from bridge.can.mcast import McastBus

CONTROL_STEP_S = 0.02  # the 50 Hz control grid of `hil bench --only lockstep`
HIL_BYTES = (320, 100)  # the unwaited ticks' write, the waited tick's write (5 HIL_SENSOR + a slow message)
ANSWER_BYTES = 93  # HIL_ACTUATOR_CONTROLS v2 on the wire
CAN_DATA = bytes(8)  # a full classic frame
FLOOR_BUS = 251  # the probe's mcast bus: outside the tests' 20-250 (tests/conftest.py) and SITL's 0
_READY = b"R"


@dataclass(frozen=True)
class Traffic:
    """One control step's wire traffic, each way."""

    hil_writes: int = 2
    status_frames: int = 5
    command_frames: int = 3
    gcs_datagrams: int = 1

    def label(self) -> str:
        return (
            f"{self.hil_writes} HIL writes, {self.status_frames} + {self.command_frames} CAN frames, "
            f"{self.gcs_datagrams} GCS datagrams"
        )


@dataclass(frozen=True)
class Floor:
    """What one probe run measured."""

    traffic: Traffic
    steps: int
    speed: float  # sim s per wall s at CONTROL_STEP_S per step
    sim_us: float  # CPU per step of each side (user + system)
    ap_us: float
    status_seen: int  # CAN frames each side read: the traffic was what it says
    commands_seen: int


def _simulator(t: Traffic, steps: int, conn: socket.socket, bus: McastBus) -> tuple[float, float, int]:
    """The simulator's side: per step its writes and status frames, the wait, the answer, the commands."""
    unwaited, waited = (bytes(HIL_BYTES[0]), bytes(HIL_BYTES[1]))
    whole = unwaited + waited
    status = [(0x1000 + i, CAN_DATA) for i in range(t.status_frames)]
    seen = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        if t.hil_writes >= 2:
            conn.send(unwaited)
        if status:
            bus.transmit_frames(status, True)
        conn.send(waited if t.hil_writes >= 2 else whole)
        got = 0
        while got < ANSWER_BYTES:
            select.select([conn], [], [])
            got += len(conn.recv(4096))
        seen += bus.pump()
    return time.perf_counter() - t0, time.process_time() - c0, seen


def _autopilot(
    t: Traffic, steps: int, conn: socket.socket, bus: McastBus, gcs_port: int
) -> tuple[float, int]:
    """The autopilot's side: wake on the link or the bus, read until the step is in, command, answer."""
    commands = [(0x2000 + i, CAN_DATA) for i in range(t.command_frames)]
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.setblocking(False)
    telemetry, answer, need = bytes(40), bytes(ANSWER_BYTES), sum(HIL_BYTES)
    watch = [conn, bus.fileno()]
    seen = 0
    c0 = time.process_time()
    for _ in range(steps):
        got = 0
        while got < need:
            ready, _, _ = select.select(watch, [], [])
            if conn in ready:
                got += len(conn.recv(4096))
            seen += bus.pump()
        if commands:
            bus.transmit_frames(commands, True)
        for _ in range(t.gcs_datagrams):
            gcs.sendto(telemetry, ("127.0.0.1", gcs_port))
        conn.send(answer)
    seen += bus.pump()
    return time.process_time() - c0, seen


def _link() -> tuple[socket.socket, socket.socket]:
    """A connected loopback TCP pair with TCP_NODELAY, as the HIL link runs."""
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    conn, _ = server.accept()
    server.close()
    for s in (client, conn):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return conn, client


def measure(traffic: Traffic, steps: int = 4000, same_cpu: bool = True, bus_number: int = FLOOR_BUS) -> Floor:
    """One probe run: the autopilot side in a forked child, the simulator side here (Linux)."""
    sim_end, ap_end = _link()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the GCS: nobody reads it, the kernel drops
    sink.bind(("127.0.0.1", 0))
    report_r, report_w = os.pipe()
    cpu = min(os.sched_getaffinity(0))
    pid = os.fork()
    if pid == 0:  # the autopilot
        code = 1
        try:
            sim_end.close()
            if same_cpu:
                os.sched_setaffinity(0, {cpu})
            bus = McastBus(bus_number)
            ap_end.send(_READY)
            ap_cpu, seen = _autopilot(traffic, steps, ap_end, bus, sink.getsockname()[1])
            os.write(report_w, f"{ap_cpu} {seen}".encode())
            code = 0
        finally:
            os._exit(code)
    os.close(report_w)
    ap_end.close()
    mask = os.sched_getaffinity(0)
    try:
        if same_cpu:
            os.sched_setaffinity(0, {cpu})
        bus = McastBus(bus_number)
        sim_end.recv(1)  # the autopilot's bus is open: no frame is lost to a late join
        wall, sim_cpu, commands_seen = _simulator(traffic, steps, sim_end, bus)
        bus.close()
    finally:
        os.sched_setaffinity(0, mask)
        _, status = os.waitpid(pid, 0)
    ap_cpu, status_seen = os.read(report_r, 100).split()
    os.close(report_r)
    sink.close()
    sim_end.close()
    if status != 0:
        raise RuntimeError(f"io_floor: the autopilot side failed (wait status {status})")
    return Floor(
        traffic,
        steps,
        steps * CONTROL_STEP_S / wall,
        sim_cpu / steps * 1e6,
        float(ap_cpu) / steps * 1e6,
        int(status_seen),
        commands_seen,
    )


def sweep(base: Traffic) -> list[Traffic]:
    """The pattern, then with one change each: one HIL write, no status frames, no commands, no GCS."""
    changes = [
        replace(base, hil_writes=1),
        replace(base, status_frames=0),
        replace(base, command_frames=0),
        replace(base, gcs_datagrams=0),
        Traffic(1, 0, 0, 0),
    ]
    return [base, *(c for c in changes if c != base)]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hil.devtools.io_floor", description=__doc__.split("\n\n")[0])
    d = Traffic()
    p.add_argument("--steps", type=int, default=4000, help="control steps per run (default 4000)")
    p.add_argument("--hil-writes", type=int, choices=(1, 2), default=d.hil_writes)
    p.add_argument("--status-frames", type=int, default=d.status_frames, help="CAN frames out per step")
    p.add_argument("--command-frames", type=int, default=d.command_frames, help="CAN frames in per step")
    p.add_argument("--gcs-datagrams", type=int, default=d.gcs_datagrams)
    p.add_argument("--cpu", choices=("one", "any"), default="one", help="both sides on one CPU (default)")
    p.add_argument("--sweep", action="store_true", help="also each one-part change of the pattern")
    p.add_argument("--repeat", type=int, default=3, help="runs per pattern; the median is printed")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if min(a.steps, a.repeat, 1 + a.status_frames, 1 + a.command_frames, 1 + a.gcs_datagrams) < 1:
        print("io_floor: --steps and --repeat must be >= 1, frame and datagram counts >= 0", file=sys.stderr)
        return 2
    base = Traffic(a.hil_writes, a.status_frames, a.command_frames, a.gcs_datagrams)
    for traffic in sweep(base) if a.sweep else [base]:
        runs = sorted(
            (measure(traffic, a.steps, a.cpu == "one") for _ in range(a.repeat)), key=lambda f: f.speed
        )
        f = runs[len(runs) // 2]
        print(
            f"{traffic.label()}: {f.speed:.1f}x (runs {', '.join(f'{r.speed:.1f}' for r in runs)}); "
            "CPU per step "
            f"simulator {f.sim_us:.1f} + autopilot {f.ap_us:.1f} us = "
            f"{(f.sim_us + f.ap_us) * 1e-3 / CONTROL_STEP_S:.2f} ms per sim s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
