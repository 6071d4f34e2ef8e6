"""`hil-autopilot` (also `hil autopilot`, `python -m autopilot`): run the autopilot process."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from autopilot.app import AppConfig, AutopilotApp
from autopilot.control.registry import available_controllers
from bridge.can import CanBusError
from common.cli_args import whole as _whole


def default_param_file(vehicle: str) -> str:
    """Where the parameters of a vehicle are kept between runs (~/.local/state/hil-stack)."""
    base = Path.home() / ".local" / "state" / "hil-stack"
    return str(base / f"autopilot-{vehicle}.params.json")


def install_signal_handlers(app: AutopilotApp) -> None:
    """SIGTERM and SIGINT stop the loop cleanly (timing report, sockets closed)."""
    signal.signal(signal.SIGTERM, app.request_stop)
    signal.signal(signal.SIGINT, app.request_stop)


GCS_CLOCK_HELP = (
    "lockstep: the GCS face's streams, heartbeats and GCS-loss timeout on the wall clock (default) "
    "or on sim time as PX4 SITL in lockstep (a MAVSDK mission at full lockstep speed; docs/gcs-clock.md)"
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hil-autopilot", description="hil-stack autopilot (MAVLink vehicle + HIL client)"
    )
    p.add_argument(
        "--vehicle", default="bluerov2-heavy", help="vehicle file name or path (default bluerov2-heavy)"
    )
    p.add_argument(
        "--hil",
        default="tcp:127.0.0.1:4560",
        help="simulator HIL endpoint tcp:HOST:PORT, udp:HOST:PORT or serial:DEVICE:BAUD",
    )
    p.add_argument(
        "--bus",
        default="mcast:0",
        help="thruster CAN bus: mcast:N, socketcan:IFACE, pythoncan:INTERFACE:CHANNEL[@BITRATE] "
        "(docs/can.md), or none",
    )
    p.add_argument(
        "--output",
        "--thrusters",
        dest="output",
        choices=["can", "mavlink", "pwm"],
        default="can",
        help="thruster command path: DroneCAN RawCommand (default), HIL_ACTUATOR_CONTROLS, or pwm: the "
        "flight controller's outputs (ArduSub RC_CHANNELS_OVERRIDE, PX4 DO_SET_ACTUATOR; with --sensors fc:)",
    )
    p.add_argument(
        "--sensors",
        default="hil",
        help="sensor source: hil (the simulator's HIL link, --hil; default) or "
        "fc:LINK[,profile=ardusub|px4][,imu=SCALED_IMU2][,baro=2][,nav=dvl|board][,attitude=filter|board]: a "
        "flight controller's streams, e.g. fc:serial:/dev/ttyACM0:115200,profile=ardusub (docs/hardware.md)",
    )
    p.add_argument("--lockstep", action="store_true", help="take time from HIL_SENSOR and answer every step")
    p.add_argument(
        "--rate", type=float, default=None, help="control loop rate, Hz (default 50; 250 for a multicopter)"
    )
    p.add_argument(
        "--controller", default=None, help="controller (CTRL_TYPE): default pid; quad_pid for a multicopter"
    )
    p.add_argument("--personality", choices=["px4", "ardusub"], default="px4")
    p.add_argument(
        "--gcs",
        action="append",
        default=None,
        help="GCS endpoint (repeatable): udpout:HOST:PORT, udpin:HOST:PORT or serial:DEVICE:BAUD "
        "(default udpout:127.0.0.1:14550 and udpout:127.0.0.1:14540)",
    )
    p.add_argument("--params", default=None, help="parameter file (default ~/.local/state/hil-stack/...)")
    p.add_argument("--node-id", type=int, default=10, help="DroneCAN node id of the autopilot (default 10)")
    p.add_argument("--status-every", type=float, default=0.0, help="print a status line every S wall seconds")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument(
        "--lockstep-every",
        type=_whole("--lockstep-every"),
        default=1,
        help="lockstep: the simulator waits only every N IMU steps (vehicle-sim --lockstep-every N); "
        "answer control steps only (default 1 = answer every HIL_SENSOR, the PX4 protocol)",
    )
    p.add_argument(
        "--stats-file", default=None, help="at exit write the loop's timing figures (JSON) to this file"
    )
    p.add_argument(
        "--signing-key-file",
        default=None,
        help="MAVLink 2 signing key file: 32 bytes as hex or base64, or a passphrase (sha256, as MAVProxy); "
        "with a key, unsigned commands, mission and parameter writes are refused",
    )
    p.add_argument("--gcs-clock", choices=["wall", "sim"], default="wall", help=GCS_CLOCK_HELP)
    p.add_argument(
        "--no-phase-lock",
        action="store_true",
        help="real time: tick on the free-running clock, not locked just after HIL_SENSOR arrivals",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    controller = args.controller
    if controller is not None and controller not in available_controllers():
        print(
            f"hil-autopilot: unknown controller {controller!r}; known: {', '.join(available_controllers())}",
            file=sys.stderr,
        )
        return 2
    if not (1 <= args.node_id <= 127):
        print("hil-autopilot: --node-id must be 1..127", file=sys.stderr)
        return 2
    if args.rate is not None and not (args.rate > 0 and args.rate <= 1000):
        print("hil-autopilot: --rate must be in (0, 1000] Hz", file=sys.stderr)
        return 2
    if args.gcs_clock == "sim" and not args.lockstep:
        print("hil-autopilot: --gcs-clock sim needs --lockstep (in real time the two agree)", file=sys.stderr)
        return 2
    cfg = AppConfig(
        vehicle=args.vehicle,
        hil=args.hil,
        bus=args.bus,
        output=args.output,
        sensors=args.sensors,
        lockstep=args.lockstep,
        loop_rate_hz=args.rate,
        controller=controller,
        personality=args.personality,
        gcs=args.gcs or ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"],
        param_file=args.params or default_param_file(args.vehicle),
        node_id=args.node_id,
        status_every_s=args.status_every,
        duration_s=args.duration,
        phase_lock=not args.no_phase_lock,
        lockstep_every=args.lockstep_every,
        stats_file=args.stats_file,
        signing_key_file=args.signing_key_file,
        gcs_clock=args.gcs_clock,
    )
    try:
        app = AutopilotApp(cfg)
    except (ValueError, OSError, RuntimeError, CanBusError) as exc:  # CanBusError: --bus cannot be opened
        print(f"hil-autopilot: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    install_signal_handlers(app)
    try:
        return app.run()
    except RuntimeError as exc:  # HilLinkError and friends: one line
        print(f"hil-autopilot: {exc}", file=sys.stderr)
        app.close()
        return 1


if __name__ == "__main__":
    sys.exit(main())
