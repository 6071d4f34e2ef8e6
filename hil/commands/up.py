"""`hil up`: start vehicle_sim and the autopilot, supervised, print the endpoints and a live status line.

Ctrl-C, SIGTERM or SIGHUP stop both children (whole process groups, so no helper process is left behind)
and exit 0. A crashed child is restarted with backoff a few times, then `hil up` gives up loudly (exit 1).
Bad options (unknown vehicle or controller, HIL port in use) give one line and exit 2 before anything runs.

The option set and `config_from_args` are shared with `hil demo` and `hil mission --start`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import vehicles
from autopilot.control.registry import available_controllers
from hil.errors import UserError
from hil.run import px4
from hil.run.ardusub import up_main
from hil.run.cpu import pick_cpu
from hil.run.signals import Stopped, stop_signals
from hil.run.stack import StackConfig, StackError, free_udp_port, port_in_use
from hil.run.supervisor import Supervisor
from vehicles.files import VehicleFileError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        raise UserError(f"{message} (see hil {self.prog.split()[-1]} --help)")


def parser(prog: str, description: str) -> argparse.ArgumentParser:
    return _Parser(prog=prog, description=description)


def add_stack_options(ap: argparse.ArgumentParser, lockstep_default: bool = False) -> None:
    """Options that choose what runs and where (all ports loopback)."""
    g = ap.add_argument_group("stack")
    g.add_argument("--vehicle", default="bluerov2-heavy", help="vehicle name or .toml file")
    g.add_argument("--controller", default="pid", help="controller (see `hil-autopilot --help`), default pid")
    g.add_argument("--personality", choices=["px4", "ardusub"], default="px4", help="MAVLink dialect")
    g.add_argument("--hil-port", type=int, default=4560, help="simulator HIL TCP port (default 4560)")
    g.add_argument("--gcs-port", type=int, default=14550, help="GCS (QGroundControl) UDP port (14550)")
    g.add_argument("--api-port", type=int, default=14540, help="MAVSDK / API UDP port (14540)")
    g.add_argument(
        "--bus",
        default="mcast:0",
        help="thruster CAN bus: mcast:N, socketcan:IFACE or pythoncan:INTERFACE:CHANNEL[@BITRATE] (mcast:0)",
    )
    ls = g.add_mutually_exclusive_group()
    ls.add_argument(
        "--lockstep", dest="lockstep", action="store_true", default=lockstep_default, help="lockstep time"
    )
    ls.add_argument("--real-time", dest="lockstep", action="store_false", help="real time (wall clock)")
    g.add_argument(
        "--speed-factor",
        type=float,
        default=None,
        help="lockstep: at most X sim s per wall s (PX4_SIM_SPEED_FACTOR; default: as fast as it runs)",
    )
    g.add_argument("--seed", type=int, default=0, help="sensor noise seed (default 0)")
    g.add_argument("--params", default=None, help="autopilot parameter file (default: per-user state file)")
    g.add_argument("--truth-log", default=None, help="simulator truth log FILE.npz or .csv (written at stop)")
    g.add_argument("--max-restarts", type=int, default=3, help="restarts per crashed child before giving up")
    g.add_argument(
        "--control-port",
        type=int,
        default=0,
        help="simulator's fault command port for `hil fault` (UDP; default 0 = a free one, printed)",
    )


def config_from_args(args: argparse.Namespace) -> StackConfig:
    """Validate names and ports (UserError with the fix) and build the StackConfig."""

    for name in ("hil_port", "gcs_port", "api_port"):
        v = getattr(args, name)
        if not 1 <= v <= 65535:
            raise UserError(f"--{name.replace('_', '-')} {v} is not a port (1..65535)")
    if len({args.hil_port, args.gcs_port, args.api_port}) < 3:
        raise UserError("--hil-port, --gcs-port and --api-port must be three different ports")

    if args.controller not in available_controllers():
        raise UserError(
            f"unknown controller {args.controller!r}; use --controller with one of: "
            f"{', '.join(available_controllers())}"
        )

    try:
        vehicles.load(args.vehicle)
    except VehicleFileError as e:
        raise UserError(f"--vehicle: {str(e).splitlines()[0]}") from None
    if not (args.bus.startswith(("mcast:", "socketcan:", "pythoncan:")) or args.bus == "none"):
        raise UserError(
            f"--bus {args.bus!r}: use mcast:N (0..255), socketcan:IFACE or "
            "pythoncan:INTERFACE:CHANNEL[@BITRATE] (see `hil doctor`, docs/can.md)"
        )
    if port_in_use(args.hil_port):
        raise UserError(
            f"HIL port {args.hil_port} (TCP) is in use: another `hil up` or simulator runs; stop it "
            f"or pick a free port with --hil-port {args.hil_port + 1}"
        )
    speed = getattr(args, "speed_factor", None)
    if speed is not None:
        if not (math.isfinite(speed) and speed > 0):
            raise UserError(
                f"--speed-factor {speed:g} must be a number > 0 (sim s per wall s), e.g. --speed-factor 2"
            )
        if not args.lockstep:
            raise UserError(
                f"--speed-factor {speed:g} needs --lockstep (a real-time run goes at 1x); add --lockstep"
            )
    control_port = getattr(args, "control_port", None)
    if control_port == 0:
        control_port = free_udp_port()
    elif control_port is not None and not 1 <= control_port <= 65535:
        raise UserError(f"--control-port {control_port} is not a port (1..65535, or 0 for a free one)")
    return StackConfig(
        control_port=control_port,
        vehicle=args.vehicle,
        controller=args.controller,
        personality=args.personality,
        hil_port=args.hil_port,
        gcs_ports=[args.gcs_port, args.api_port],
        bus=args.bus,
        lockstep=args.lockstep,
        seed=args.seed,
        param_file=args.params,
        truth_log=args.truth_log,
        status_every=1.0,
        speed_factor=speed or 0.0,
        gcs_clock="sim" if args.lockstep else "wall",  # lockstep: a MAVSDK mission at full speed (PX4 SITL's)
        # faster than real time, the lockstep pair on one CPU (hil.run.cpu; `hil bench --lockstep-cpu`)
        cpu=pick_cpu() if args.lockstep and (speed is None or speed > 1.0) else None,
    )


def _time_mode(cfg: StackConfig) -> str:
    if not cfg.lockstep:
        return "real time"
    mode = f"lockstep, at most {cfg.speed_factor:g}x real time" if cfg.speed_factor > 0 else "lockstep"
    mode += ", GCS face on sim time" if cfg.gcs_clock == "sim" else ""
    return mode + (f", both processes on CPU {cfg.cpu}" if cfg.cpu is not None else "")


def endpoints_text(cfg: StackConfig) -> str:
    gcs, api = cfg.gcs_ports[0], cfg.gcs_ports[1]
    bus = cfg.bus
    if bus.startswith("mcast:"):
        bus += f" (CAN over UDP multicast 239.65.82.{bus.split(':')[1]}:57732, loopback only)"
    lines = [
        f"  vehicle    {cfg.vehicle}, controller {cfg.controller}, personality {cfg.personality}, "
        + _time_mode(cfg),
        f"  HIL        tcp:127.0.0.1:{cfg.hil_port} (simulator listens, autopilot connects)",
        f"  CAN bus    {bus}",
        f"  GCS        udp:127.0.0.1:{gcs} (QGroundControl listens here)",
        f"  MAVSDK     udp:127.0.0.1:{api} (connect with udpin://0.0.0.0:{api})",
    ]
    if (port := cfg.control_port) is not None:
        lines.append(f"  faults     udp:127.0.0.1:{port} (hil fault --port {port} TARGET MODE)")
    return "\n".join(lines)


def start_supervised(sup: Supervisor) -> Supervisor:
    """Start both children of `sup`; a child that fails to start becomes a UserError with its own line.
    Create `sup` before calling, so a signal during the start still finds it to stop (no orphans)."""

    try:
        sup.start()
    except StackError as e:
        raise UserError(str(e)) from None
    return sup


def main(argv: list[str] | None = None) -> int:
    ap = parser("hil up", "start vehicle_sim + autopilot, supervised, with a live status line")
    add_stack_options(ap)
    ap.add_argument("--status-every", type=float, default=1.0, help="status line period, wall s (1)")
    ap.add_argument("--duration", type=float, default=None, help="stop after S wall seconds (default: never)")
    g = ap.add_argument_group("ArduSub SITL (hil/run/ardusub.py, docs/ardusub.md)")
    g.add_argument(
        "--autopilot",
        choices=["hil", "ardusub-sitl", "px4-sitl"],
        default="hil",
        help="our autopilot, ArduSub SITL or PX4 SITL",
    )
    g.add_argument("--ardusub", default=None, help="ArduSub SITL binary (default $ARDUSUB_BIN)")
    g.add_argument("--ardusub-can", action="store_true", help="ArduSub drives our ESC nodes over DroneCAN")
    g.add_argument("--ardusub-instance", type=int, default=0, help="SITL instance N: TCP 5760+10N (0)")
    g = ap.add_argument_group("PX4 SITL (hil/run/px4.py, docs/px4.md)")
    g.add_argument("--px4", default=None, help="PX4 SITL binary build/px4_sitl_default/bin/px4 ($PX4_BIN)")
    g.add_argument("--px4-instance", type=int, default=None, help="PX4 instance 1..9 (default: a free one)")
    args = ap.parse_args(argv)
    if args.autopilot == "ardusub-sitl":
        return up_main(args)
    if args.autopilot == "px4-sitl":
        return px4.up_main(args)
    cfg = config_from_args(args)
    tty = sys.stdout.isatty()

    def note(text: str) -> None:
        print(("\r\033[K" if tty else "") + text, flush=True)

    sup: Supervisor | None = None
    rc = 0
    with stop_signals():
        try:
            print(f"hil up: starting (Ctrl-C stops everything)\n{endpoints_text(cfg)}", flush=True)
            sup = Supervisor(cfg, max_restarts=args.max_restarts, out=note)
            start_supervised(sup)
            pids = sup.pids()
            print(f"hil up: READY (vehicle-sim pid {pids[0]}, autopilot pid {pids[1]})", flush=True)
            t0 = next_status = time.monotonic()
            while True:
                now = time.monotonic()
                sup.poll(now)
                if sup.failed:
                    rc = 1
                    break
                if now >= next_status:
                    next_status = now + args.status_every
                    line = "status " + sup.board.line()
                    print(f"\r\033[K{line}" if tty else line, end="" if tty else "\n", flush=True)
                if args.duration is not None and now - t0 >= args.duration:
                    break
                time.sleep(0.1)
        except Stopped as s:
            note(f"hil up: {s}: stopping")
        finally:
            if sup is not None:
                sup.stop()
    print(("\n" if tty else "") + "hil up: stopped", flush=True)
    return rc
