"""ArduSub SITL on vehicle_sim's physics: find the binary, write its parameters, start both processes.

ArduPilot's ``ardusub`` SITL binary (built with ArduPilot's own instructions, see docs/ardusub.md; this
project contains no ArduPilot code) runs with ``--model JSON`` and sends its servo outputs to
``python -m vehicle_sim.json_physics``, which steps our Fossen BlueROV2 Heavy in lockstep and answers with the
true state. ``ArduSubStack`` starts both as managed processes (own process groups, always stopped):

- frame VECTORED_6DOF (FRAME_CONFIG 2), motors 1..8 on SERVO1..8, 1100..1900 us (our ``[ardusub]`` table);
- home at sea level (``--home LAT,LON,0,HDG``): ArduSub's depth is its simulated barometer's;
- defaults: ArduPilot's ``Tools/autotest/default_params/sub-6dof.parm`` when the binary sits in an
  ArduPilot build tree, then our overlay (``param_lines``); parameters persist in ``workdir/eeprom.bin``;
- optionally the DroneCAN ESC parameters (``can=True``): CAN_P1_DRIVER 1, CAN_D1_PROTOCOL 1 (DroneCAN),
  SIM_CAN_TYPE1 1 (multicast bus ``mcast:0``), CAN_D1_UC_ESC_BM / _RV = all motors, reversible. Set
  over MAVLink these need two reboots (CAN_D1_UC_* only exist once the driver runs); from a defaults file
  one boot is enough (ArduPilot applies the file's defaults to a parameter subtree when it is created;
  measured: ESC telemetry on the first boot). Our ESC nodes (json_physics ``--bus mcast:0``) take ArduSub's
  esc.RawCommand and answer with esc.Status.

SITL listens on TCP ``5760 + 10 * instance`` (and 5762, 5763, UDP 5501 + ...) on all interfaces: tests run
it in a private network namespace (``netns_argv``).
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from hil.errors import UserError
from hil.run.cpu import pick_cpu, pin_to_cpu
from hil.run.firmware import FirmwareStack, supervise
from hil.run.process import ManagedProcess
from hil.run.stack import StackError, port_in_use

ENV_BIN = "ARDUSUB_BIN"
DEFAULT_HOME = (47.397742, 8.545594, 0.0, 0.0)  # lat, lon (deg), altitude 0 m = the surface, heading (deg)
SUB_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7, "SURFACE": 9}
SUB_MODES.update({"POSHOLD": 16, "MANUAL": 19})
# Faster than real time, SITL's physics frames at ArduSub's own 400 Hz loop (SCHED_LOOP_RATE) instead of
# SIM_RATE_HZ's 1200: the pair's speed is set by the per-frame cost of both processes (a UDP round trip each
# frame), and ArduSub changes its servo outputs only once per loop, so the two extra frames of each loop
# held the same pwm. Our plant still integrates at 1200 Hz (3 RK4 substeps per frame). Measured in one
# sitting (docs/ardusub.md): 28-52x instead of 14-22x; the auto mission at 10x tracked to RMSE 0.137 m
# (1200 Hz: 0.136 m), ALT_HOLD at 1x held within 0.022 m (1200 Hz: 0.017 m).
FAST_FRAME_RATE_HZ = 400.0
# Above real time both processes run on one CPU (ArduSubConfig.cpu): the pair is strict lockstep (one always
# waits for the other), so a second CPU buys no parallelism, only a cross-CPU wake-up per datagram (an
# inter-processor interrupt and an idle vCPU woken on this VM; finish_task_switch was 23-32 % of both
# processes' samples in `perf record`). Measured in one sitting at 400 Hz frames: 38.8 -> 45.8x and 29.8 ->
# 40.4x, with less CPU per sim s on both sides (json_physics 9.0 -> 7.6 ms, ArduSub 15.4 -> 13.0 ms).
CAN_BUS = "mcast:0"  # SIM_CAN_TYPE1 = 1: ArduPilot SITL's CAN 1 is multicast bus 0 (239.65.82.0:57732)


class ArduSubError(StackError):
    """ArduSub SITL cannot run (one line: what and how to fix)."""


def find_binary(path: str | None = None) -> Path:
    """The ArduSub SITL binary: ``path``, else $ARDUSUB_BIN. Raises ArduSubError saying how to get one."""
    text = path or os.environ.get(ENV_BIN, "")
    if not text:
        raise ArduSubError(
            f"no ArduSub SITL binary: pass --ardusub PATH or set {ENV_BIN} (build it with ArduPilot's "
            "`./waf configure --board sitl && ./waf sub`, see docs/ardusub.md)"
        )
    p = Path(text).expanduser()
    if not (p.is_file() and os.access(p, os.X_OK)):
        raise ArduSubError(f"ArduSub SITL binary {str(p)!r} is not an executable file (see docs/ardusub.md)")
    return p.resolve()


def ardupilot_defaults(binary: Path) -> Path | None:
    """ArduPilot's sub-6dof.parm if ``binary`` is ``<ardupilot>/build/sitl/bin/ardusub``, else None."""
    for root in binary.parents:
        f = root / "Tools" / "autotest" / "default_params" / "sub-6dof.parm"
        if f.is_file():
            return f
    return None


def param_lines(can: bool = False, quiet_sensors: bool = False, extra: dict[str, float] | None = None) -> str:
    """Our parameter overlay (ArduPilot .parm text) for the BlueROV2 Heavy on vehicle_sim.

    can: DroneCAN ESCs for all 8 motors (reversible); quiet_sensors: no SITL sensor noise (comparisons).
    """
    p: dict[str, float] = {"FRAME_CONFIG": 2, "MOT_PWM_MIN": 1100, "MOT_PWM_MAX": 1900}
    for n in range(1, 9):
        p.update({f"SERVO{n}_FUNCTION": 32 + n, f"SERVO{n}_MIN": 1100, f"SERVO{n}_MAX": 1900})
        p.update({f"SERVO{n}_TRIM": 1500, f"MOT_{n}_DIRECTION": 1})
    p["BARO_SPEC_GRAV"] = 1.0
    if quiet_sensors:
        p.update({"SIM_ACC1_RND": 0, "SIM_ACC2_RND": 0, "SIM_GYR1_RND": 0, "SIM_GYR2_RND": 0})
        p.update({"SIM_BARO_RND": 0, "SIM_MAG_RND": 0})
    if can:
        p.update({"CAN_P1_DRIVER": 1, "CAN_D1_PROTOCOL": 1, "SIM_CAN_TYPE1": 1})
        p.update({"CAN_D1_UC_ESC_BM": 255, "CAN_D1_UC_ESC_RV": 255})
    p.update(extra or {})
    return "".join(f"{k} {v:g}\n" for k, v in p.items())


def netns_available() -> bool:
    """True when ``unshare -rn`` (an unprivileged user + network namespace) works on this machine."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    try:
        r = subprocess.run(
            ["unshare", "-rn", "ip", "link", "set", "lo", "up"], capture_output=True, timeout=20
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def netns_argv(argv: list[str]) -> list[str]:
    """``argv`` run inside a new private network namespace with loopback up and multicast routed to lo
    (CAN over UDP multicast). Nothing in it is reachable from outside, nothing outside from it."""
    script = 'ip link set lo up && ip route add 239.0.0.0/8 dev lo && exec "$@"'
    return ["unshare", "-rn", "sh", "-c", script, "sh", *argv]


@dataclass
class ArduSubConfig:
    """One ArduSub SITL + json_physics pair. Ports: SITL's TCP 5760 + 10 * instance; json_physics on
    json_port."""

    binary: Path
    workdir: Path | None = None  # None: a temporary directory (removed at stop)
    # SITL's --model: JSON:<ip> flies our physics (json_physics on json_port); a SITL model name (e.g.
    # "vectored_6dof") flies ArduSub's own, with no json_physics (hil.run.ardusub_speed's peer figure)
    model: str = "JSON:127.0.0.1"
    vehicle: str = "bluerov2-heavy"
    home: tuple[float, float, float, float] = DEFAULT_HOME
    instance: int = 0
    json_port: int = 9002
    can: bool = False
    quiet_sensors: bool = False
    params: dict[str, float] = field(default_factory=dict)
    truth_log: str | None = None
    gcs_udp: list[int] = field(default_factory=list)  # extra SITL outputs: udpclient:127.0.0.1:PORT
    speedup: float = 1.0  # SITL's --speedup: at most this many sim s per wall s (the pair is lockstep)
    frame_rate_hz: float | None = None  # SIM_RATE_HZ, physics frames per sim s (None: SITL's, 1200 Hz)
    status_every: float = 5.0
    start_depth_m: float = 0.0
    cpu: int | None = None  # run both processes on this CPU (see FAST_FRAME_RATE_HZ's note); None: anywhere

    @property
    def tcp_port(self) -> int:
        return 5760 + 10 * self.instance

    def sim_argv(self) -> list[str]:
        argv = [sys.executable, "-m", "vehicle_sim.json_physics", "--vehicle", self.vehicle]
        argv += ["--port", str(self.json_port), "--status-every", str(self.status_every)]
        argv += ["--start-depth", str(self.start_depth_m)]
        if self.can:
            argv += ["--bus", CAN_BUS, "--can-motors", "all"]
        if self.truth_log:
            argv += ["--truth-log", self.truth_log]
        return argv

    @property
    def json_physics(self) -> bool:
        """True when SITL flies our physics (the JSON model), False for one of its own models."""
        return self.model.startswith("JSON")

    def sitl_argv(self, workdir: Path, defaults: list[Path]) -> list[str]:
        lat, lon, alt, hdg = self.home  # full precision: 6 digits of 47.397742 move home by 4.7 m
        home = f"{lat:.8f},{lon:.8f},{alt:g},{hdg:g}"
        argv = [str(self.binary), "--model", self.model]
        if self.json_physics:
            argv += ["--sim-port-out", str(self.json_port)]
        argv += ["--home", home, "-I", str(self.instance)]
        if defaults:
            argv += ["--defaults", ",".join(map(str, defaults))]
        argv += ["--serial0", f"tcp:{self.tcp_port}", "--speedup", f"{self.speedup:g}"]
        for k, port in enumerate(self.gcs_udp[:2]):
            argv += [f"--serial{k + 1}", f"udpclient:127.0.0.1:{port}"]
        return argv


class ArduSubStack(FirmwareStack):
    """json_physics + ArduSub SITL (see module docstring). ``start()`` returns when SITL talks to our
    physics."""

    error = ArduSubError
    sim_name = "json-sim"
    tmp_prefix = "ardusub-"

    def _prepare(self) -> list[Path]:
        workdir = self.scratch()
        ours = workdir / "hil-ardusub.parm"
        rate = {} if self.cfg.frame_rate_hz is None else {"SIM_RATE_HZ": self.cfg.frame_rate_hz}
        ours.write_text(param_lines(self.cfg.can, self.cfg.quiet_sensors, {**rate, **self.cfg.params}))
        base = ardupilot_defaults(self.cfg.binary)
        return [base, ours] if base is not None else [ours]

    def start_firmware(self, timeout: float = 120.0) -> ManagedProcess:
        defaults = self._prepare()
        argv = self.cfg.sitl_argv(self.workdir, defaults)
        self.firmware = ManagedProcess(argv, env=self.env, name="ardusub", cwd=str(self.workdir))
        self._await(self.firmware, "JSON control interface set", timeout, "ArduSub SITL did not start")
        if self.cfg.cpu is not None:
            for p in (self.sim, self.firmware):
                if p is not None:
                    pin_to_cpu(p.pid, self.cfg.cpu)
        return self.firmware


def endpoints_text(cfg: ArduSubConfig) -> str:
    lines = [
        f"  vehicle    {cfg.vehicle} on vehicle_sim (JSON physics udp:127.0.0.1:{cfg.json_port})",
        f"  autopilot  ArduSub SITL {cfg.binary} (frame vectored_6dof, home {cfg.home[0]:g},{cfg.home[1]:g} "
        "at sea level)",
        f"  GCS        tcp:127.0.0.1:{cfg.tcp_port} (mavproxy.py --master tcp:127.0.0.1:{cfg.tcp_port}; "
        "QGroundControl: a TCP link)",
    ]
    lines += [
        f"  GCS        udp:127.0.0.1:{p} (SITL sends here; QGroundControl listens)" for p in cfg.gcs_udp
    ]
    if cfg.can:
        lines.append(f"  CAN bus    {CAN_BUS}: ArduSub's DroneCAN ESC commands -> our ESC nodes")
    pace = "real time" if cfg.speedup == 1 else f"at most {cfg.speedup:g}x real time (SITL --speedup)"
    frames = "" if cfg.frame_rate_hz is None else f", physics frames {cfg.frame_rate_hz:g} Hz (SIM_RATE_HZ)"
    cpu = "" if cfg.cpu is None else f", both processes on CPU {cfg.cpu}"
    lines.append(f"  time       lockstep, {pace}{frames}{cpu}")
    lines.append(
        "  note       SITL listens on all interfaces (TCP 5760.., UDP 5501..): use a private network"
    )
    return "\n".join(lines)


def up_main(args, note=print) -> int:
    """`hil up --autopilot ardusub-sitl`: json_physics + ArduSub SITL until Ctrl-C / SIGTERM / --duration.

    args: the `hil up` namespace (vehicle, gcs_port, status_every, duration, ardusub, ardusub_can,
    ardusub_instance, speed_factor). The pair is always lockstep (SITL waits for each physics answer), so
    ``--speed-factor X`` is SITL's ``--speedup X``: at most X sim s per wall s, as fast as the pair runs
    (json_physics's status line shows the speed reached); above 1, with FAST_FRAME_RATE_HZ physics frames and
    both processes on the least busy CPU (pick_cpu). A child that exits ends the run with exit 1 and its
    last output line."""
    speed = getattr(args, "speed_factor", None)
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        raise UserError(f"--speed-factor {speed:g} must be a number > 0 (sim s per wall s), e.g. 10")
    try:
        binary = find_binary(args.ardusub)
    except ArduSubError as e:
        raise UserError(str(e)) from None
    cfg = ArduSubConfig(
        binary, vehicle=args.vehicle, instance=args.ardusub_instance, can=args.ardusub_can,
        json_port=9002 + 10 * args.ardusub_instance, gcs_udp=[args.gcs_port], truth_log=args.truth_log,
        status_every=args.status_every, speedup=speed or 1.0,
        frame_rate_hz=FAST_FRAME_RATE_HZ if (speed or 1.0) > 1.0 else None,
        cpu=pick_cpu() if (speed or 1.0) > 1.0 else None,
    )  # fmt: skip
    if port_in_use(cfg.tcp_port):
        raise UserError(
            f"TCP {cfg.tcp_port} is in use (another SITL?): pick --ardusub-instance N (port 5760+10N)"
        )
    if port_in_use(cfg.json_port, socket.SOCK_DGRAM):
        raise UserError(f"UDP {cfg.json_port} is in use (another json_physics?): pick --ardusub-instance N")
    banner = f"hil up: starting ArduSub SITL on vehicle_sim (Ctrl-C stops all)\n{endpoints_text(cfg)}"
    return supervise(ArduSubStack(cfg), banner, _status, args.duration, args.status_every, note)


def _status(line: str) -> str | None:
    """json_physics's status line as `hil up` prints it."""
    return "status " + line[len("json-sim: ") :] if line.startswith("json-sim: t=") else None
