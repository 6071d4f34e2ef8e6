"""Benchmark of the simulator side of the HIL link: prints figures, asserts nothing.

    python -m vehicle_sim.bench_link [--steps 2500]

1. in-process core: us per tick for sense() (truth + due sensors) and advance() (4 ms of RK4 at 1 kHz);
2. lockstep over loopback TCP: a pymavlink client in this process answers every HIL_SENSOR at once;
   steps per wall second and the lockstep real-time factor (sim s per wall s).
"""

from __future__ import annotations

import argparse
import socket
import threading
import time

import numpy as np

from bridge.mavlink import hil_contract as ls
from bridge.mavlink.codec import MavCodec, mavlink2
from bridge.mavlink.endpoint import Endpoint
from vehicle_sim.faces.px4_hil import HilServer
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop
from vehicles.model import load_vehicle


def _core(vehicle: str) -> SimulatorCore:
    veh = load_vehicle(vehicle)
    return SimulatorCore(Plant(veh), SensorSuite(SensorConfig(), seed=0), len(veh.thrusters))


def bench_core(vehicle: str, n: int) -> None:
    core = _core(vehicle)
    c = np.zeros(core.n)
    for _ in range(50):  # warm-up (numba compile / cache load)
        core.sense()
        core.set_commands(c)
        core.advance()
    t0 = time.perf_counter()
    for _ in range(n):
        core.sense()
    t1 = time.perf_counter()
    for _ in range(n):
        core.set_commands(c)
        core.advance()
    t2 = time.perf_counter()
    s_us, a_us = (t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6
    print(
        f"core: sense {s_us:.0f} us/tick, advance {a_us:.0f} us/tick -> "
        f"{1e6 / (s_us + a_us) * core.period_s:.0f}x real time without I/O"
    )


def bench_lockstep(vehicle: str, n: int) -> None:
    core = _core(vehicle)
    hil = HilServer(Endpoint("tcp", "127.0.0.1", 0), core.n)
    port = hil.address[1]
    loop = SimulatorLoop(core, hil=hil, lockstep=True, actuators="mavlink", out=lambda s: None)
    th = threading.Thread(target=loop.run, kwargs={"duration_s": n * core.period_s}, daemon=True)
    th.start()
    sock = socket.create_connection(("127.0.0.1", port))
    codec = MavCodec(1, 1)
    steps = 0
    t0 = time.perf_counter()
    while steps < n:
        data = sock.recv(65536)
        if not data:
            break
        for m in codec.decode(data):
            if m.get_type() == "HIL_SENSOR":
                ctl = mavlink2.MAVLink_hil_actuator_controls_message(m.time_usec, [0.1] * 16, 0, ls.LOCKSTEP)
                sock.send(codec.encode(ctl))
                steps += 1
    wall = time.perf_counter() - t0
    th.join(5)
    sock.close()
    hil.close()
    print(
        f"lockstep over TCP: {steps} steps in {wall:.2f} s = {steps / wall:.0f} steps/s, "
        f"{steps * core.period_s / wall:.1f}x real time"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2500)
    ap.add_argument("--vehicle", default="bluerov2-heavy")
    a = ap.parse_args()
    bench_core(a.vehicle, a.steps)
    bench_lockstep(a.vehicle, a.steps)


if __name__ == "__main__":
    main()
