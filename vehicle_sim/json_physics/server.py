"""vehicle_sim as ArduPilot SITL's physics over the JSON interface (docs/ardusub.md).

    python -m vehicle_sim.json_physics --vehicle bluerov2-heavy --port 9002 [--bus mcast:N] [--can-motors 1-8]
    python -m vehicle_sim.json_physics --port 0 --bench 4000 [--bench-rate 1200] [--bus mcast:N]  # frames/s

ArduSub SITL (``--model JSON:127.0.0.1``) sends servo packets to UDP ``--port``; each new frame steps the
Fossen plant (vehicle_sim.physics.dynamics.Plant) by 1 / frame_rate and answers with the true state
(vehicle_sim.faces.ardupilot_json; SITL adds its own sensor noise). Thruster commands come from the servo pwm
through the vehicle file's [ardusub] motor map, or, for the motors given by ``--can-motors`` and while
their ESC bank has received an esc.RawCommand within ``--can-timeout`` s of sim time, from DroneCAN
(ArduSub's CAN ESC output) through our simulated ESC nodes, which report rpm/V/A/temperature back.

Speed: each frame is one compiled call (vehicle_sim.json_physics.frame.FastJsonServer; two with ESC nodes,
which are polled between them), proven byte for byte against the plain general path kept in
tests/vehicle_sim/json_physics/general_path.py: ArduSub's frames per sim s are what limits the pair's speed,
so the per-frame cost is the figure that matters (docs/ardusub.md).

Time: the plant integrates at a fixed rate; by default the smallest multiple of the first frame_rate that
is >= 1000 Hz (1200 Hz for SIM_RATE_HZ 400), so every frame is a whole number of RK4 substeps and the
timestamp SITL reads is exactly the physics time. The plant's numba kernel is compiled before READY.
"""

from __future__ import annotations

import argparse
import gc
import math
import signal
import socket
import sys
import time
from collections.abc import Sequence

import numpy as np

from bridge.can import CanBusError
from bridge.dronecan.port import RawCommandPublisher
from common.frames import quat_rot9, quat_unit4
from common.kernel_census import KernelCensus, late_notice
from vehicle_sim.faces.ardupilot_json import DEFAULT_PORT, JsonState, PwmMapping, decode_state, encode_servo
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.json_physics.frame import FastJsonServer, make_server
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.records.truth_log import TruthLog
from vehicle_sim.simulator import PowerModel, esc_telemetry
from vehicles.files import VehicleFileError
from vehicles.model import VehicleModel, load_vehicle

MIN_PHYSICS_RATE_HZ = 1000.0


def auto_physics_rate(frame_rate_hz: float, minimum_hz: float = MIN_PHYSICS_RATE_HZ) -> float:
    """Smallest whole multiple of frame_rate_hz that is >= minimum_hz (Hz)."""
    if not (math.isfinite(frame_rate_hz) and frame_rate_hz > 0):
        raise ValueError(f"frame rate must be positive, got {frame_rate_hz}")
    return frame_rate_hz * max(1, math.ceil(minimum_hz / frame_rate_hz - 1e-9))


class PlantPhysics:
    """What FastJsonServer steps: a dynamics.Plant with its start state, frame time and optional ESC bank.

    start_ned: initial position (NED m from home; home is at the surface, z = depth), heading psi0 (rad).
    physics_rate_hz: None = auto_physics_rate(first frame rate after each reset).
    esc: optional EscBank hosting the thrusters ``can_thrusters`` (its ESC order); they follow its commands
    while a RawCommand came within ``can_timeout_s`` of sim time. The per-frame work is FastJsonServer's
    kernel (json_physics.frame); here are the rare events (reset, the physics rate, the state after a reset)
    and the ESC telemetry.
    """

    def __init__(
        self,
        vehicle: VehicleModel,
        mapping: PwmMapping,
        physics_rate_hz: float | None = None,
        start_ned: Sequence[float] = (0.0, 0.0, 0.0),
        psi0: float = 0.0,
        esc=None,
        can_thrusters: Sequence[int] = (),
        can_timeout_s: float = 0.5,
    ) -> None:
        self.vehicle = vehicle
        self.mapping = mapping
        self.fixed_rate = physics_rate_hz
        self.eta0 = np.array([*map(float, start_ned), 0.0, 0.0, float(psi0)])
        if self.eta0.shape != (6,) or not np.all(np.isfinite(self.eta0)):
            raise ValueError(f"start position must be 3 finite numbers, got {start_ned}")
        n = len(vehicle.thrusters)
        self.esc = esc
        self.can_thrusters = tuple(int(i) for i in can_thrusters) if esc is not None else ()
        if any(not 0 <= i < n for i in self.can_thrusters) or len(set(self.can_thrusters)) != len(
            self.can_thrusters
        ):
            raise ValueError(f"CAN thruster indices must be unique in 0..{n - 1}, got {self.can_thrusters}")
        if not (math.isfinite(can_timeout_s) and can_timeout_s >= 0):
            raise ValueError(f"CAN timeout must be a finite number of s >= 0, got {can_timeout_s}")
        self.can_timeout_s = float(can_timeout_s)
        self.power = PowerModel()
        self._fmax = np.array([t.max_forward_n for t in vehicle.thrusters], dtype=float)
        self.plant = Plant(vehicle, physics_rate_hz=physics_rate_hz or MIN_PHYSICS_RATE_HZ)
        self._rate_pending = physics_rate_hz is None
        self.resets = 0
        self.can_frames = 0  # frames in which a CAN ESC command (not the pwm) drove a thruster
        self.t_frame = 0.0  # sum of the frame steps SITL asked for (s): the timestamp we report
        self.truth: TruthLog | None = None  # set by the caller; rows every truth_every_s of sim time
        self.truth_every_s = 0.02
        self._next_truth = 0.0
        self.plant.reset(self.eta0)

    def warm_up(self) -> None:
        """Compile the numba kernel now (seconds on the first run), then reset."""
        self.plant.advance(self.plant.dt)
        self.plant.specific_force_body()
        self.plant.reset(self.eta0)

    @property
    def t(self) -> float:
        return self.plant.t

    def reset(self) -> None:
        self.resets += 1
        self._rate_pending = self.fixed_rate is None
        self.plant.reset(self.eta0)
        self.t_frame = 0.0
        self._next_truth = 0.0

    def prepare_rate(self, dt_s: float) -> None:
        """Fix the physics rate from the first frame's step dt_s (auto_physics_rate), if it is pending."""
        if self._rate_pending:
            rate = auto_physics_rate(1.0 / dt_s)
            if rate != self.plant.physics_rate_hz:
                self.plant = Plant(self.vehicle, physics_rate_hz=rate)
                self.plant.reset(self.eta0)
            self._rate_pending = False

    def telemetry(self, forces: np.ndarray, states: np.ndarray, c: np.ndarray) -> None:
        """The bank's ESCs' next esc.Status figures (rpm, V, A, K, %) from the plant's thruster forces (N),
        lagged states and commands c after a frame (vehicle_sim.simulator.esc_telemetry, the simulator's
        own law)."""
        tel = esc_telemetry(forces, states, c, self.power, self._fmax)
        for k, i in enumerate(self.can_thrusters):
            self.esc.set_telemetry(k, *tel[i])

    def state(self) -> JsonState:
        p = self.plant
        nu = p.nu()
        if not (np.all(np.isfinite(nu)) and np.all(np.isfinite(p.x))):
            raise ValueError("plant state is not finite")
        return JsonState(
            timestamp=self.t_frame,
            gyro=nu[3:6],
            accel_body=p.specific_force_body(),
            position=p.x[0:3],
            velocity=ned_velocity(p.quaternion(), nu[0:3]),
            quaternion=p.quaternion(),
        )


def ned_velocity(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """R(q / |q|) v_body (NED m/s), summed row by row in index order: the numbers json_physics.frame's kernel
    computes (numpy's matmul may sum in another order and differ in the last bit)."""
    r = quat_rot9(*quat_unit4(*(float(x) for x in q)))
    u, v, w = (float(x) for x in v_body)
    return np.array([r[3 * i] * u + r[3 * i + 1] * v + r[3 * i + 2] * w for i in range(3)])


# --------------------------------------------------------------------------------------------- process
def parse_motors(text: str, n_motors: int) -> list[int]:
    """'1-4,7' -> [1, 2, 3, 4, 7] (ArduSub motor numbers, 1-based); 'all' -> 1..n_motors; '' -> []."""
    text = text.strip().lower()
    if text in ("", "none"):
        return []
    if text == "all":
        return list(range(1, n_motors + 1))
    out: list[int] = []
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise ValueError(f"bad motor list {text!r}: use e.g. 1-8 or 1,2,5") from None
        out.extend(range(lo, hi + 1))
    if len(set(out)) != len(out) or any(not 1 <= m <= n_motors for m in out):
        raise ValueError(f"motor numbers must be unique in 1..{n_motors}, got {out}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m vehicle_sim.json_physics", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--vehicle", default="bluerov2-heavy", help="vehicle name or .toml path (needs [ardusub])")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"UDP port (default {DEFAULT_PORT}; 0 = any)"
    )
    p.add_argument(
        "--bus", default="none", help="CAN bus for the ESC nodes: mcast:N, socketcan:IFACE or none"
    )
    p.add_argument("--can-motors", default="all", help="ArduSub motors driven over CAN when --bus is set")
    p.add_argument("--can-timeout", type=float, default=0.5, help="CAN command freshness, s of sim time")
    p.add_argument("--physics-rate", type=float, default=0.0, help="RK4 rate, Hz (0 = auto from frame rate)")
    p.add_argument("--start-depth", type=float, default=0.0, help="initial depth, m (home is the surface)")
    p.add_argument(
        "--truth-log", default=None, help="write t, eta, nu, thruster forces to FILE.npz/.csv at stop"
    )
    p.add_argument("--truth-every", type=float, default=0.02, help="truth log period, s of sim time (0.02)")
    p.add_argument("--status-every", type=float, default=5.0, help="status line period, s wall (0 = off)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many wall seconds (0 = run)")
    p.add_argument("--bench", type=int, default=0, help="time N frames from an in-process client")
    p.add_argument("--bench-rate", type=int, default=400, help="--bench frame rate, Hz (ArduSub SITL: 1200)")
    return p


def bench(physics: PlantPhysics, server: FastJsonServer, frames: int, rate: int = 400, bus: str = "") -> str:
    """Time ``frames`` lockstep round trips (servo packet -> step -> JSON) over loopback in this process.

    With an ESC bank on ``bus`` the client plays ArduSub with DroneCAN ESCs too: one esc.RawCommand (node
    10, ArduPilot's) before each servo packet, 0.25 on the vertical thrusters, which then drive the dive."""
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.bind(("127.0.0.1", 0))
    cli.settimeout(2.0)
    addr = ("127.0.0.1", server.address[1])
    pwm = [1500] * 4 + [1600] * 4 + [1500] * 8
    raw = RawCommandPublisher(bus, node_id=10, name="json_physics.bench") if physics.esc is not None else None
    cmds = [0.0] * 4 + [0.25] * 4
    lat = np.zeros(frames)
    try:
        t0 = time.perf_counter()
        reply = b""
        for k in range(frames):
            a = time.perf_counter()
            if raw is not None:
                raw.publish(cmds)
            cli.sendto(encode_servo(rate, k + 1, pwm), addr)
            server.poll(1.0)
            reply = cli.recv(65536)
            lat[k] = time.perf_counter() - a
        wall = time.perf_counter() - t0
    finally:
        cli.close()
        if raw is not None:
            raw.close()
    s = decode_state(reply)
    can = f", {physics.can_frames} driven over CAN" if raw is not None else ""
    return (
        f"json-sim bench: {frames} frames at {rate} Hz ({frames / rate:g} s sim) in {wall:.3f} s wall: "
        f"{frames / wall:.0f} frames/s ({frames / rate / wall:.1f}x real time), round trip median "
        f"{np.median(lat) * 1e6:.0f} us, p99 {np.percentile(lat, 99) * 1e6:.0f} us; "
        f"depth {s.position[2]:.3f} m after the 1600 us dive{can}"
    )


def _fail(msg: str) -> int:
    print(f"json-sim: error: {msg}", file=sys.stderr, flush=True)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        vehicle = load_vehicle(args.vehicle)
        mapping = PwmMapping.from_vehicle(vehicle)
    except (VehicleFileError, ValueError) as e:
        return _fail(f"--vehicle: {e}")
    if args.physics_rate < 0 or not math.isfinite(args.physics_rate):
        return _fail(f"--physics-rate {args.physics_rate} must be >= 0 (0 = auto)")
    if not 1 <= args.bench_rate <= 65535:
        return _fail(f"--bench-rate {args.bench_rate} must be 1..65535 Hz (a uint16 frame_rate)")
    if not math.isfinite(args.start_depth):
        return _fail("--start-depth must be finite")
    esc = None
    can_thr: list[int] = []
    if args.bus.strip().lower() != "none":
        try:
            motors = parse_motors(args.can_motors, len(mapping.motors))
        except ValueError as e:
            return _fail(f"--can-motors: {e}")
        by_motor = {m.motor: m.thruster for m in mapping.motors}
        can_thr = [by_motor[m] for m in motors if m in by_motor]
        if can_thr:
            ths = vehicle.thrusters
            try:
                esc = EscBank(args.bus, [(ths[i].esc_index, ths[i].node_id, ths[i].name) for i in can_thr])
            except (CanBusError, ValueError, OSError) as e:
                return _fail(f"--bus: {e}; use mcast:N, socketcan:IFACE or none")
    try:
        physics = PlantPhysics(
            vehicle,
            mapping,
            physics_rate_hz=args.physics_rate or None,
            start_ned=(0.0, 0.0, args.start_depth),
            esc=esc,
            can_thrusters=can_thr,
            can_timeout_s=args.can_timeout,
        )
        physics.warm_up()
        if args.truth_log:
            physics.truth = TruthLog(args.truth_log)
            physics.truth_every_s = max(0.0, args.truth_every)
        server = make_server(physics, args.host, args.port)
    except OSError as e:
        if esc is not None:
            esc.close()
        return _fail(f"--port: cannot bind {args.host}:{args.port} ({e.strerror}); pick a free port")
    except ValueError as e:
        if esc is not None:
            esc.close()
        return _fail(str(e))

    if args.bench > 0:
        try:
            print(bench(physics, server, args.bench, rate=args.bench_rate, bus=args.bus), flush=True)
        finally:
            server.close()
            if esc is not None:
                esc.close()
        return 0
    return _serve(args, vehicle, mapping, physics, server, esc, can_thr)


def _serve(
    args, vehicle, mapping, physics: PlantPhysics, server: FastJsonServer, esc, can_thr: list[int]
) -> int:
    """Announce READY, answer SITL until SIGTERM / SIGINT or --duration, then close everything; returns 0."""
    stop = []
    old = {s: signal.signal(s, lambda *_: stop.append(1)) for s in (signal.SIGTERM, signal.SIGINT)}
    host, port = server.address
    motors_txt = ", ".join(
        f"m{m.motor}=servo{m.servo}->{vehicle.thrusters[m.thruster].name}" for m in mapping.motors
    )
    print(f"json-sim: vehicle {vehicle.name}, motors {motors_txt}", flush=True)
    if esc is not None:
        names = ", ".join(vehicle.thrusters[i].name for i in can_thr)
        print(f"json-sim: CAN bus {args.bus}: ESC nodes for {names} (others follow pwm)", flush=True)
    print(f"json-sim: READY json=udp:{host}:{port} bus={args.bus}", flush=True)
    census = KernelCensus()  # every kernel the frames call is warm by now: late() names a miss
    gc.collect()
    gc.freeze()
    speed = _Speed()
    speed(physics.t)
    t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
    next_status = time.monotonic() + args.status_every if args.status_every > 0 else math.inf
    try:
        while not stop and time.monotonic() < t_end:
            server.serve(1000)  # at most ~0.1 s of frames, or 0.05 s without one, between checks
            if esc is not None:
                esc.poll(physics.t)  # keep the nodes alive (NodeStatus, GetNodeInfo) between frames
            now = time.monotonic()
            if now >= next_status:
                next_status = now + args.status_every
                print(_status(server, physics, speed), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        print(_status(server, physics), flush=True)
        if line := late_notice("json-sim", census.late()):
            print(line, flush=True)
        server.close()
        if esc is not None:
            esc.close()
        if physics.truth is not None:
            physics.truth.close()
            print(f"json-sim: truth log {args.truth_log} ({len(physics.truth)} rows)", flush=True)
    print("json-sim: stopped", flush=True)
    return 0


class _Speed:
    """Sim s per wall s since the previous status line (the lockstep pair's achieved speed)."""

    def __init__(self) -> None:
        self.last: tuple[float, float] | None = None

    def __call__(self, t_sim: float) -> str:
        now = time.monotonic()
        last, self.last = self.last, (now, t_sim)
        if last is None or now - last[0] <= 0:
            return ""
        return f" speed={(t_sim - last[1]) / (now - last[0]):.1f}x"


def _status(server: FastJsonServer, physics: PlantPhysics, speed=None) -> str:
    z = float(physics.plant.x[2])
    c = dict(server.counters, lost_frames=server.lost_frames, no_pulse=physics.mapping.no_pulse)
    if physics.esc is not None:
        c.update(can_frames=physics.can_frames, can_raw_commands=physics.esc.raw_command_count)
    text = " ".join(f"{k}={v}" for k, v in c.items())
    sp = speed(physics.t) if speed is not None else ""
    return f"json-sim: t={physics.t:.3f}s{sp} depth={z:.3f}m rate={server.frame_rate} {text}"


if __name__ == "__main__":
    sys.exit(main())
