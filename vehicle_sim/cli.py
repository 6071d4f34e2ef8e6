"""`vehicle-sim` / `python -m vehicle_sim`: run the simulated vehicle behind the HIL link and its ESC nodes.

Prints where it listens (HIL endpoint, CAN bus, ESC node ids), then a line with READY, then a status line
once per wall second (real time) or every --status-every sim seconds (lockstep). SIGTERM / SIGINT stop it
cleanly (sockets closed, truth log written), exit code 0. Bad arguments: one line with the fix, exit 2.

Faults (vehicle_sim.faults.board): ``--control-port PORT`` opens the live fault command port (UDP JSON on
127.0.0.1, vehicle_sim.faults.control_port; 0 = a free port, printed as ``control=udp:127.0.0.1:PORT`` on the
READY
line); ``--faults FILE.toml`` schedules the file's ``[[events]]`` fault tables (``at_s`` in sim seconds).
"""

from __future__ import annotations

import argparse
import errno
import gc
import json
import signal
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

import vehicles
from bridge.can import CanBusError
from bridge.mavlink.endpoint import parse_server_endpoint
from bridge.mavlink.transports.serial import SerialMissing
from common.cli_args import positive as _positive
from common.cli_args import whole as _whole
from common.kernel_census import KernelCensus, late_notice
from vehicle_sim import multicopter_sim as ms
from vehicle_sim.faces.board.face import BoardFace
from vehicle_sim.faces.board.options import parse_board_options
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.faces.gripper_node import GripperNode
from vehicle_sim.faces.px4_hil import HIL_PROFILES, HilServer
from vehicle_sim.faults.control_port import ControlPort
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.physics.events import EventError, FaultEvent, event_from_dict
from vehicle_sim.physics.wind import parse_wind_option
from vehicle_sim.records.truth_log import TruthLog
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import PIPELINE_MODES, SimulatorCore, SimulatorLoop
from vehicles.files import VehicleFileError
from vehicles.model import load_vehicle

DESCRIPTION = (
    "Simulated vehicle (underwater or multicopter): 6-DOF physics, sensors, PX4-style HIL link, "
    "DroneCAN ESC nodes (and the multicopter's gripper node)."
)


class _UsageError(Exception):
    """A bad argument: the message says what is wrong and how to fix it."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        raise _UsageError(f"{message} (see vehicle-sim --help)")


def build_parser() -> argparse.ArgumentParser:
    # long: one flat list of the options in --help order; a split would only scatter it
    ap = _Parser(prog="vehicle-sim", description=DESCRIPTION)
    ap.add_argument("--vehicle", default="bluerov2-heavy", help="bundled vehicle name or .toml path")
    ap.add_argument(
        "--bus",
        default="mcast:0",
        help="CAN bus for the ESC nodes: mcast:N, socketcan:IFACE, virtual:NAME, or 'none' (default mcast:0)",
    )
    ap.add_argument(
        "--hil", default="tcp:4560", help="HIL link: tcp:PORT (default), udp:PORT, serial:DEVICE:BAUD"
    )
    ap.add_argument(
        "--hil-profile",
        choices=HIL_PROFILES,
        default="full",
        help="HIL message set: full (default) or lean (only what PX4 HITL uses: fits 460800 baud)",
    )
    ap.add_argument("--hil-host", default="127.0.0.1", help="address to bind the HIL link (default loopback)")
    ap.add_argument(
        "--board",
        choices=("ardusub", "px4"),
        default=None,
        help="play a flight controller (its normal streams, a DVL, PWM outputs) on --board-link instead of "
        "the HIL link (vehicle_sim.faces.board)",
    )
    ap.add_argument("--board-link", default=None, help="--board: the link, e.g. tcp:5770 or serial:DEV:BAUD")
    ap.add_argument(
        "--board-option",
        action="append",
        default=None,
        help="--board: KEY=VALUE (repeatable): dvl=on|off, legacy=1, max_rate=HZ, drift_ppm=X, boot_s=S, "
        "rc_timeout=S (vehicle_sim.faces.board.options)",
    )
    ap.add_argument("--imu-rate", type=_positive("--imu-rate"), default=None, help="IMU Hz (250)")
    ap.add_argument("--pressure-rate", type=_positive("--pressure-rate"), default=None, help="Hz (50)")
    ap.add_argument("--navfix-rate", type=_positive("--navfix-rate"), default=None, help="fix Hz (10)")
    ap.add_argument("--physics-rate", type=_positive("--physics-rate"), default=1000.0, help="RK4 rate Hz")
    ap.add_argument("--lockstep", action="store_true", help="step only on the autopilot's answers")
    ap.add_argument(
        "--lockstep-every",
        type=_whole("--lockstep-every"),
        default=1,
        help="lockstep: wait for an answer only every N IMU steps (default 1 = every step, as PX4 expects); "
        "N = IMU rate / control rate (5 at 250/50 Hz) with our autopilot",
    )
    ap.add_argument(
        "--speed-factor",
        type=_positive("--speed-factor"),
        default=None,
        help="lockstep: at most X sim s per wall s, as PX4_SIM_SPEED_FACTOR (default: as fast as the "
        "autopilot answers); e.g. 2 when MAVSDK or a GCS must see short modes",
    )
    ap.add_argument(
        "--free-run",
        choices=("auto", "on", "off"),
        default="auto",
        help="lockstep start-up: auto (default: wait <= 10 s for the client's first answer, then step "
        "without waiting until it answers, as PX4 needs), on (from the first step), off (always wait)",
    )
    ap.add_argument(
        "--baro",
        choices=("water", "air"),
        default="water",
        help="HIL_SENSOR pressure: water (default: as the depth sensor reads it) or air (the air pressure at "
        "the same height, for PX4's EKF2; docs/px4.md)",
    )
    ap.add_argument(
        "--pipeline",
        choices=PIPELINE_MODES,
        default="auto",
        help="lockstep every N > 1: how the unwaited steps' sensors go out: split (held, sent at the last "
        "unwaited step, so the autopilot works on them while we step on), each (at once), one (all with the "
        "waited step: one write per period, for a pair on one CPU), auto (default: one when pinned to one "
        "CPU, else split), off (all with the waited step, the CAN not pipelined)",
    )
    ap.add_argument(
        "--stats-warmup",
        type=float,
        default=0.0,
        help="real time: start the lateness/latency statistics S wall seconds after the client connected",
    )
    ap.add_argument(
        "--esc-status-rate",
        type=_positive("--esc-status-rate"),
        default=20.0,
        help="esc.Status rate per ESC, Hz, 10..1000 (default 20; on the sim clock, so lockstep runs may "
        "lower it to 10 to save CAN decoding)",
    )
    ap.add_argument(
        "--stats-file",
        default=None,
        help="at exit write timing figures as JSON to FILE (real-time factor; in real time also step "
        "lateness and sensor-to-command latency)",
    )
    ap.add_argument(
        "--wind",
        default="file",
        help="multicopter wind: file (the vehicle file's [wind], default), none, paper, paper@T0 (the "
        "paper's "
        "Omega_air with its t = 0 at sim time T0 s), dryden, const:N,E,D (m/s NED)",
    )
    ap.add_argument(
        "--gripper-node",
        type=int,
        default=30,
        help="multicopter: DroneCAN node id of the gripper (default 30)",
    )
    ap.add_argument("--seed", type=int, default=0, help="sensor noise seed (default 0)")
    ap.add_argument(
        "--actuators",
        choices=["auto", "can", "mavlink"],
        default="auto",
        help="thruster command source (auto: CAN when fresh, else HIL_ACTUATOR_CONTROLS)",
    )
    ap.add_argument("--duration", type=_positive("--duration"), default=None, help="sim s to run")
    ap.add_argument(
        "--control-port",
        type=int,
        default=None,
        help="live fault command port, UDP JSON on 127.0.0.1 (0 = pick a free one); see `hil fault`",
    )
    ap.add_argument(
        "--faults",
        default=None,
        help="TOML file whose [[events]] fault tables (type = 'fault', at_s sim s) are scheduled",
    )
    ap.add_argument("--truth-log", default=None, help="write t, eta, nu, thruster forces to FILE.npz or .csv")
    ap.add_argument(
        "--status-every",
        type=_positive("--status-every"),
        default=1.0,
        help="status line period: wall s in real time, sim s in lockstep (default 1)",
    )
    return ap


@dataclass
class _VehicleParts:
    """What the simulator loop needs of one vehicle kind (underwater or multicopter)."""

    name: str
    plant: object
    cfg: object
    escs: list  # (esc_index, node_id, name)
    f_max: np.ndarray
    power: object | None = None
    truth_columns: tuple[str, ...] = ()
    label: str = "thrusters"
    payloads: list = field(default_factory=list)


def _underwater_parts(args: argparse.Namespace) -> _VehicleParts:

    try:
        vehicle = load_vehicle(args.vehicle)
    except VehicleFileError as e:
        raise _UsageError(f"--vehicle: {e}") from None
    if not vehicle.thrusters:
        raise _UsageError(f"--vehicle: {vehicle.name} has no thrusters; add [[thrusters]] to its file")
    if args.wind != "file":
        raise _UsageError(f"--wind: {vehicle.name} is an underwater vehicle; --wind applies to multicopters")
    cfg, ignored = SensorConfig.from_dict(vehicle.sensors, rho_kg_m3=vehicle.rho_kg_m3, g=vehicle.g)
    if ignored:
        print(
            f"vehicle-sim: note: sensor keys not used from {vehicle.name}: {', '.join(ignored)}", flush=True
        )
    _check_physics_rate(args, cfg)
    try:
        plant = Plant(vehicle, physics_rate_hz=args.physics_rate)
    except ValueError as e:
        raise _UsageError(f"--physics-rate: {e}") from None
    # warm-up before READY: the first call compiles (or loads) the numba kernel, which can take seconds
    plant.advance(plant.dt)
    plant.specific_force_body()
    plant.reset()
    escs = [(t.esc_index, t.node_id, t.name) for t in vehicle.thrusters]
    f_max = np.array([t.max_forward_n for t in vehicle.thrusters], dtype=float)
    return _VehicleParts(vehicle.name, plant, cfg, escs, f_max)


def _multicopter_parts(args: argparse.Namespace) -> _VehicleParts:

    try:
        model = ms.load(args.vehicle)
        wind = parse_wind_option(args.wind)
        if wind is None:
            wind = ms.file_wind_table(args.vehicle)
        ms.wind_from_table(wind, f"{args.vehicle} [wind]")
    except VehicleFileError as e:
        raise _UsageError(f"--vehicle: {e}") from None
    except ValueError as e:
        raise _UsageError(str(e)) from None
    cfg, ignored = ms.air_sensor_config(model)
    if ignored:
        print(f"vehicle-sim: note: sensor keys not used from {model.name}: {', '.join(ignored)}", flush=True)
    _check_physics_rate(args, cfg)
    try:
        plant = ms.build_plant(model, args.physics_rate, wind)
    except ValueError as e:
        raise _UsageError(f"--physics-rate: {e}") from None
    return _VehicleParts(
        model.name,
        plant,
        cfg,
        ms.rotor_escs(model),
        ms.rotor_fmax(model),
        power=ms.QUAD_POWER,
        truth_columns=("mass_kg",),
        label="rotors",
        payloads=[f"{p.name}={p.mass_kg:g}kg" for p in model.payloads],
    )


def _check_physics_rate(args: argparse.Namespace, cfg) -> None:
    cfg_rates = cfg.with_rates(args.imu_rate, args.pressure_rate, args.navfix_rate)
    if args.physics_rate < cfg_rates.imu.rate_hz:
        raise _UsageError(
            f"--physics-rate {args.physics_rate:g} is below the IMU rate {cfg_rates.imu.rate_hz:g}; "
            "raise it (default 1000)"
        )


def _build(args: argparse.Namespace):
    """Create plant, sensors, HIL server, ESC bank (and gripper) and loop. Raises _UsageError with a fix."""
    if args.speed_factor is not None and not args.lockstep:
        raise _UsageError(
            f"--speed-factor {args.speed_factor:g} needs --lockstep (a real-time run goes at 1x); "
            "add --lockstep"
        )
    try:
        multicopter = vehicles.kind(args.vehicle) == "multicopter"
    except VehicleFileError as e:
        raise _UsageError(f"--vehicle: {e}") from None
    parts = _multicopter_parts(args) if multicopter else _underwater_parts(args)
    try:
        endpoint = parse_server_endpoint(args.hil, args.hil_host)
    except ValueError as e:
        raise _UsageError(f"--hil: {e}") from None
    cfg = parts.cfg.with_rates(args.imu_rate, args.pressure_rate, args.navfix_rate)
    n = len(parts.escs)
    truth_log = None
    if args.truth_log:
        try:
            truth_log = TruthLog(args.truth_log, extra_columns=parts.truth_columns)
        except ValueError as e:
            raise _UsageError(f"--truth-log: {e}") from None
    scheduled = _load_faults(args.faults, n) if args.faults else []
    core = SimulatorCore(parts.plant, SensorSuite(cfg, seed=args.seed), n, fault_seed=args.seed)
    for at_s, spec in scheduled:
        core.faults.schedule(spec, at_s)
    hil = _open_board(args, n) if args.board else _open_hil(endpoint, n, cfg, args.hil_profile, args.baro)
    resources: list = [hil]
    esc, nodes = _open_can(args, parts, multicopter, resources)
    control = _open_control_port(args, resources)
    loop = SimulatorLoop(
        core,
        hil=hil,
        esc=esc,
        actuators=args.actuators,
        lockstep=args.lockstep,
        status_every_s=args.status_every,
        truth_log=truth_log,
        out=lambda s: print(s, flush=True),
        f_max_n=parts.f_max,
        lockstep_every=args.lockstep_every,
        pipeline=args.pipeline,
        speed=args.speed_factor or 0.0,
        free_run=args.free_run,
        timing_warmup_s=max(0.0, args.stats_warmup),
        power=parts.power,
        nodes=tuple(nodes),
        control=control,
    )
    return parts, endpoint, hil, esc, loop, truth_log, cfg


def _open_hil(endpoint, n: int, cfg, profile: str = "full", baro: str = "water") -> HilServer:
    """The HIL server bound to ``endpoint``; _UsageError with a fix when the port is taken or not bindable."""
    try:
        return HilServer(endpoint, n, cfg.pressure, profile=profile, baro=baro)
    except SerialMissing as e:
        raise _UsageError(f"--hil: {e}") from None
    except OSError as e:
        if endpoint.kind == "serial":
            why = e.strerror or e
            fix = "check the cable and the name (/dev/ttyACM*, /dev/ttyUSB*)"
            raise _UsageError(f"--hil: {why}; {fix}") from None
        if e.errno == errno.EADDRINUSE:
            raise _UsageError(
                f"--hil: {endpoint.kind} port {endpoint.port} on {endpoint.host} is already in use "
                "(another vehicle-sim or PX4 SITL?); stop it or pick another, e.g. "
                f"--hil {endpoint.kind}:{endpoint.port + 1}"
            ) from None
        raise _UsageError(
            f"--hil: cannot bind {endpoint.host}:{endpoint.port} ({e.strerror}); "
            "use --hil-host 127.0.0.1 and a free port"
        ) from None


def _open_board(args: argparse.Namespace, n: int) -> BoardFace:
    """The BoardFace of --board on --board-link (real time, an underwater vehicle); _UsageError with a fix."""
    if args.lockstep:
        raise _UsageError("--board plays a flight controller in real time; drop --lockstep")
    if not args.board_link:
        raise _UsageError(
            "--board needs --board-link, e.g. --board-link tcp:5770 or serial:/dev/ttyS1:115200"
        )
    try:
        opts = parse_board_options(args.board_option)
        link = parse_server_endpoint(args.board_link, args.hil_host)
        vehicle = load_vehicle(args.vehicle)
        return BoardFace(link, args.board, [t.pwm for t in vehicle.thrusters][:n], **opts)
    except VehicleFileError as e:
        raise _UsageError(f"--board: {e} (the board face flies underwater vehicles)") from None
    except (ValueError, OSError) as e:
        raise _UsageError(f"--board-link: {e}") from None


def _close_all(resources: list) -> None:
    for r in resources:
        r.close()


def _open_can(args: argparse.Namespace, parts: _VehicleParts, multicopter: bool, resources: list):
    """(esc, nodes): the ESC bank on --bus (None for 'none') and, for a multicopter, its gripper node; each
    opened one is appended to ``resources``. On a bad option every resource is closed and _UsageError
    raised."""
    if not 10.0 <= args.esc_status_rate <= 1000.0:
        _close_all(resources)
        raise _UsageError(f"--esc-status-rate {args.esc_status_rate:g} is outside 10..1000 Hz; use e.g. 20")
    esc = None
    nodes: list = []
    if args.bus.strip().lower() != "none":
        try:
            esc = EscBank(args.bus, parts.escs, status_rate_hz=args.esc_status_rate)
        except (CanBusError, ValueError, OSError) as e:
            _close_all(resources)
            raise _UsageError(f"--bus: {e}; use mcast:N (N 0..255), socketcan:IFACE, or none") from None
        resources.append(esc)
        if multicopter:
            plant = parts.plant

            def release() -> str:
                p = plant.release_payload()
                return f"{p.name} {p.mass_kg:g} kg (mass now {plant.mass_kg:g} kg)"

            gripper = GripperNode(
                esc.bus,
                release,
                node_id=args.gripper_node,
                warn=lambda s: print(f"vehicle-sim: warning: {s}", flush=True),
            )
            nodes.append(gripper)
            resources.append(gripper)
    if args.actuators == "can" and esc is None:
        _close_all(resources)
        raise _UsageError("--actuators can needs a CAN bus; give --bus mcast:N or use --actuators mavlink")
    return esc, nodes


def _open_control_port(args: argparse.Namespace, resources: list) -> ControlPort | None:
    """The live fault command port of --control-port (None without it); on a bad port every resource is
    closed and _UsageError raised."""
    if args.control_port is None:
        return None
    if not 0 <= args.control_port <= 65535:
        _close_all(resources)
        raise _UsageError(f"--control-port {args.control_port} is not a port (0..65535; 0 = a free one)")
    try:
        return ControlPort(args.control_port)
    except OSError as e:
        _close_all(resources)
        raise _UsageError(
            f"--control-port: cannot bind UDP 127.0.0.1:{args.control_port} ({e.strerror}); "
            "pick another port or 0 for a free one"
        ) from None


def _load_faults(path: str, n_thrusters: int) -> list:
    """(at_s, FaultSpec) of every fault table in ``path``'s [[events]]; _UsageError naming the problem."""

    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as e:
        raise _UsageError(f"--faults: cannot read {path} ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise _UsageError(f"--faults: {path} is not valid TOML ({e})") from None
    items = data.get("events", [])
    if not isinstance(items, list):
        raise _UsageError(f"--faults: {path}: events must be an array of tables ([[events]])")
    out = []
    for d in items:
        try:
            ev = event_from_dict(d)
        except EventError as e:
            raise _UsageError(f"--faults: {path}: {e}") from None
        if not isinstance(ev, FaultEvent) or ev.trigger.at_time_s is None:
            raise _UsageError(f"--faults: {path}: event {ev.name!r} must be a fault with at_s")
        idx = ev.spec.index
        if idx is not None and idx >= n_thrusters:
            raise _UsageError(
                f"--faults: {path}: event {ev.name!r}: index {idx} out of range "
                f"(thrusters 0..{n_thrusters - 1})"
            )
        out.append((ev.trigger.at_time_s, ev.spec))
    return out


def _mode(args: argparse.Namespace) -> str:
    if not args.lockstep:
        return "real time"
    return "lockstep" if args.lockstep_every == 1 else f"lockstep every {args.lockstep_every} steps"


def _write_stats(path: str, loop, late_kernels: list[str]) -> int:
    """Write loop.timing_stats() and the kernels taken on after READY as JSON; returns the exit code (1 when
    it cannot be written)."""
    try:
        with open(path, "w", encoding="utf-8") as f:
            json.dump({**loop.timing_stats(), "late_kernels": late_kernels}, f, indent=1, allow_nan=True)
        return 0
    except OSError as e:
        print(f"vehicle-sim: error: cannot write stats file {path}: {e.strerror}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        parts, endpoint, hil, esc, loop, truth_log, cfg = _build(args)
    except _UsageError as e:
        print(f"vehicle-sim: error: {e}", file=sys.stderr, flush=True)
        return 2

    def on_signal(signum, frame):
        loop.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    host, port = hil.address
    if args.board:
        endpoint = hil.endpoint
        print(f"vehicle-sim: board {args.board} on {endpoint}", flush=True)
    print(
        f"vehicle-sim: vehicle {parts.name} ({len(parts.escs)} {parts.label}), "
        f"physics {args.physics_rate:g} Hz, IMU {cfg.imu.rate_hz:g} Hz, "
        f"pressure {cfg.pressure.rate_hz:g} Hz, "
        f"navfix {cfg.navfix.rate_hz:g} Hz, seed {args.seed}",
        flush=True,
    )
    print(
        f"vehicle-sim: HIL {endpoint.kind} listening on {host}:{port} "
        f"({_mode(args)}, actuators {args.actuators})",
        flush=True,
    )
    if esc is not None:
        pairs = ", ".join(f"{name}=esc{i}/node{nid}" for i, nid, name in parts.escs)
        print(f"vehicle-sim: CAN bus {args.bus}: ESC nodes {pairs}", flush=True)
        for node in loop.nodes:
            print(
                f"vehicle-sim: CAN bus {args.bus}: gripper node{node.port.node_id} "
                f"actuator {node.actuator_id} "
                f"payloads {', '.join(parts.payloads) or 'none'}",
                flush=True,
            )
    else:
        print("vehicle-sim: CAN disabled (--bus none)", flush=True)
    ctl = f" control=udp:127.0.0.1:{loop.control.port}" if loop.control is not None else ""
    print(f"vehicle-sim: READY hil={endpoint.kind}:{host}:{port} bus={args.bus}{ctl}", flush=True)
    census = KernelCensus()  # every kernel the loop calls is warm by now: late() names a miss
    rc = 0
    gc.collect()
    gc.freeze()  # startup objects (numba, dronecan DSDL tables) leave the GC's scans: shorter pauses
    try:
        loop.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        late = census.late()
        if line := late_notice("vehicle-sim", late):
            print(line, flush=True)
        if args.stats_file:
            rc = _write_stats(args.stats_file, loop, late)
        hil.close()
        for node in loop.nodes:
            node.close()
        if esc is not None:
            esc.close()
        if loop.control is not None:
            loop.control.close()
        if truth_log is not None:
            try:
                truth_log.close()
                print(f"vehicle-sim: truth log {args.truth_log} ({len(truth_log)} rows)", flush=True)
            except OSError as e:
                print(
                    f"vehicle-sim: error: cannot write truth log {args.truth_log}: {e.strerror}",
                    file=sys.stderr,
                    flush=True,
                )
                rc = 1
    print("vehicle-sim: stopped", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
