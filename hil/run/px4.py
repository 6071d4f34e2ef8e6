"""PX4 SITL on vehicle_sim's physics: find the binary, choose an instance, write its settings, start both.

PX4's SITL build (``make px4_sitl``, see docs/px4.md; this project contains no PX4 code) runs airframe 1022
(``PX4_SYS_AUTOSTART=1022``, BlueROV2 Heavy, PX4's UUV controllers) with ``PX4_SIMULATOR=none``, which starts
its simulator_mavlink module: PX4 is the TCP client of ``4560 + instance`` and our vehicle_sim serves it
there, with

- ``--vehicle bluerov2-heavy-px4`` (airframe 1022's motor order and rotor axes; 10 Hz navigation fix, which
  EKF2 fuses as external vision), ``--lockstep --free-run on`` (PX4 answers only once its modules run),
  ``--baro air`` (EKF2 reads HIL_SENSOR's pressure as an air barometer), ``--actuators mavlink --bus none``;
- PX4's control allocation told the vehicle's geometry (``ca_params``: CA_ROTORn_P* = our thruster
  positions, CA_ROTORn_A* = our thrust directions, which are 1022's axes), as a real vehicle is set up in
  QGroundControl's actuator page; parameters go in as ``PX4_PARAM_<name>`` (rcS applies them after the
  airframe file);
- its own working directory (parameters.bson, dataman, logs) and instance N (1..9, chosen so that TCP
  4560+N and PX4's local UDP ports 18570+N and 14580+N are free: instance 0 would take 4560, our default);
- its UDP MAVLink remotes moved off 14550 / 14540 (our own autopilot's GCS face): a ``px4-rc.mavlink`` of
  ours, first on PATH (rcS sources that file by name from PATH), starts the GCS link (local 18570+N,
  remote ``gcs_port``, default 14650+N) and the API link (onboard, local 14580+N, remote ``api_port``,
  default 14640+N); PX4's camera and gimbal links are not started.

``Px4Stack`` starts both as managed processes (own process groups, always stopped); ``start()`` returns when
PX4's first lockstep answer arrived (vehicle_sim prints ``lockstep: first answer``).
"""

from __future__ import annotations

import fcntl
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

from hil.errors import UserError
from hil.run.firmware import FirmwareStack, last_line, supervise
from hil.run.process import ManagedProcess
from hil.run.stack import StackError, port_in_use, simulator_argv
from vehicles.model import load_vehicle

ENV_BIN = "PX4_BIN"
AIRFRAME = 1022  # PX4's BlueROV2 Heavy (init.d-posix/airframes/1022_gazebo-classic_uuv_bluerov2_heavy)
VEHICLE = "bluerov2-heavy-px4"
SIM_PORT_BASE = 4560  # PX4's simulator_mavlink connects to TCP 4560 + instance
GCS_PORT_BASE = 14650  # our choice: PX4's 14550 + 100, so no instance reaches our GCS face's 14550 / 14540
API_PORT_BASE = 14640  # PX4's 14540 + 100
GCS_LOCAL_BASE = 18570  # PX4's own bind ports (its px4-rc.mavlink), kept
API_LOCAL_BASE = 14580
INSTANCES = range(1, 10)  # 0 is left to a default `hil up` (4560); PX4 shares 14549 from 10 on


class Px4Error(StackError):
    """PX4 SITL cannot run (one line: what and how to fix)."""


def find_binary(path: str | None = None) -> Path:
    """The PX4 SITL binary: ``path``, else $PX4_BIN. Raises Px4Error saying how to get one."""
    text = path or os.environ.get(ENV_BIN, "")
    if not text:
        raise Px4Error(
            f"no PX4 SITL binary: pass --px4 PATH or set {ENV_BIN} (build it with PX4's `make px4_sitl`, "
            "see docs/px4.md; the binary is build/px4_sitl_default/bin/px4)"
        )
    p = Path(text).expanduser()
    if not (p.is_file() and os.access(p, os.X_OK)):
        raise Px4Error(f"PX4 SITL binary {str(p)!r} is not an executable file (see docs/px4.md)")
    return p.resolve()


def rootfs_of(binary: Path) -> Path:
    """The build's ROMFS (``<build>/etc``, beside ``<build>/bin/px4``); Px4Error when it is missing."""
    etc = binary.parent.parent / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise Px4Error(f"{binary} has no {etc}/init.d-posix/rcS beside it: use the px4 of a PX4 build tree")
    return etc


def ca_params(vehicle: str = VEHICLE) -> dict[str, float]:
    """CA_ROTOR* of the vehicle file: count, all reversible, rotor n = thruster n+1 at its position (body FRD
    m) with its thrust direction as the axis, no rotor moment (KM 0, as airframe 1022)."""
    v = load_vehicle(vehicle)
    p: dict[str, float] = {"CA_ROTOR_COUNT": len(v.thrusters), "CA_R_REV": (1 << len(v.thrusters)) - 1}
    for n, t in enumerate(v.thrusters):
        for axis, value in zip("XYZ", t.position, strict=True):
            p[f"CA_ROTOR{n}_P{axis}"] = round(float(value), 4)
        for axis, value in zip("XYZ", t.direction, strict=True):
            p[f"CA_ROTOR{n}_A{axis}"] = round(float(value), 6)
        p[f"CA_ROTOR{n}_KM"] = 0.0
    return p


def mavlink_rc(gcs_port: int, api_port: int) -> str:
    """Our px4-rc.mavlink (module doc): the GCS link and the API link, remotes on our ports."""
    return (
        "#!/bin/sh\n# hil-stack: PX4's MAVLink links for a SITL run on vehicle_sim (hil/run/px4.py)\n"
        f"mavlink start -x -u $(({GCS_LOCAL_BASE}+px4_instance)) -o {gcs_port} -r 4000000 -f\n"
        f"mavlink start -x -u $(({API_LOCAL_BASE}+px4_instance)) -o {api_port} -r 4000000 -f -m onboard\n"
    )


def instance_free(n: int) -> bool:
    """True when PX4 instance n can run here: its ports are free and no PX4 holds /tmp/px4_lock-n."""
    if port_in_use(SIM_PORT_BASE + n):
        return False
    if port_in_use(GCS_LOCAL_BASE + n, socket.SOCK_DGRAM) or port_in_use(
        API_LOCAL_BASE + n, socket.SOCK_DGRAM
    ):
        return False
    lock = Path(f"/tmp/px4_lock-{n}")
    if not lock.exists():
        return True
    try:
        with lock.open("a") as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(f, fcntl.LOCK_UN)
    except OSError:
        return False
    return True


def choose_instance() -> int:
    for n in INSTANCES:
        if instance_free(n):
            return n
    raise Px4Error(f"no free PX4 instance in {INSTANCES.start}..{INSTANCES.stop - 1} (TCP 4560+N in use)")


@dataclass
class Px4Config:
    """One PX4 SITL + vehicle_sim pair (module doc). Ports None: from the instance."""

    binary: Path
    instance: int = 1
    workdir: Path | None = None  # None: a temporary directory (removed at stop)
    vehicle: str = VEHICLE
    gcs_port: int | None = None
    api_port: int | None = None
    speed_factor: float = 0.0  # lockstep: at most X sim s per wall s (0: as fast as PX4 answers)
    truth_log: str | None = None
    stats_file: str | None = None
    status_every: float = 5.0
    seed: int = 0
    params: dict[str, float] = field(default_factory=dict)

    @property
    def sim_port(self) -> int:
        return SIM_PORT_BASE + self.instance

    @property
    def gcs(self) -> int:
        return self.gcs_port if self.gcs_port is not None else GCS_PORT_BASE + self.instance

    @property
    def api(self) -> int:
        return self.api_port if self.api_port is not None else API_PORT_BASE + self.instance

    def sim_argv(self) -> list[str]:
        argv = simulator_argv(
            self.vehicle, self.sim_port, seed=self.seed, lockstep=True, free_run="on",
            speed_factor=self.speed_factor, truth_log=self.truth_log, status_every=self.status_every,
            stats_file=self.stats_file,
        )  # fmt: skip
        return [*argv, "--baro", "air", "--bus", "none", "--actuators", "mavlink"]

    def px4_argv(self) -> list[str]:
        return [str(self.binary), "-i", str(self.instance), "-d", str(rootfs_of(self.binary))]

    def px4_env(self, base: dict[str, str], rc_dir: Path) -> dict[str, str]:
        env = {k: v for k, v in base.items() if not k.startswith("PX4_PARAM_")}
        env.update({"PX4_SYS_AUTOSTART": str(AIRFRAME), "PX4_SIMULATOR": "none"})
        env["PATH"] = f"{rc_dir}:{base.get('PATH', '/usr/bin:/bin')}"
        if self.speed_factor > 0:
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speed_factor:g}"  # PX4 scales its link-loss timeouts
        params = ca_params(self.vehicle)
        params.update(self.params)
        env.update({f"PX4_PARAM_{k}": f"{v:g}" for k, v in params.items()})
        return env


class Px4Stack(FirmwareStack):
    """vehicle_sim + PX4 SITL (module doc). ``start()`` returns when PX4's first lockstep answer arrived."""

    error = Px4Error
    sim_name = "vehicle-sim"

    @property
    def tmp_prefix(self) -> str:
        return f"px4-i{self.cfg.instance}-"

    def _prepare(self) -> Path:
        rc_dir = self.scratch() / "hil-rc"
        rc_dir.mkdir(exist_ok=True)
        (rc_dir / "px4-rc.mavlink").write_text(mavlink_rc(self.cfg.gcs, self.cfg.api))
        return rc_dir

    def start_firmware(self, timeout: float = 120.0) -> ManagedProcess:
        rc_dir = self._prepare()
        env = self.cfg.px4_env(self.env, rc_dir)
        self.firmware = ManagedProcess(self.cfg.px4_argv(), env=env, name="px4", cwd=str(self.workdir))
        assert self.sim is not None
        try:  # the simulator says when PX4 answered; what PX4 printed last says why it did not
            self.sim.wait_for("lockstep: first answer", timeout=timeout)
        except (RuntimeError, TimeoutError) as e:
            raise Px4Error(f"PX4 SITL did not answer: {last_line(e, self.firmware)}") from None
        return self.firmware

    def start(self, timeout: float = 180.0) -> Px4Stack:
        return super().start(timeout)


def endpoints_text(cfg: Px4Config) -> str:
    n = cfg.instance
    return "\n".join(
        [
            f"  vehicle    {cfg.vehicle} on vehicle_sim (HIL tcp:127.0.0.1:{cfg.sim_port}, lockstep, PX4 "
            "free-run until its first answer)",
            f"  autopilot  PX4 SITL {cfg.binary} (instance {n}, airframe {AIRFRAME}, MAV_SYS_ID {n + 1})",
            f"  GCS        udp:127.0.0.1:{cfg.gcs} (PX4 sends here; QGroundControl: a UDP link on port "
            f"{cfg.gcs}, or send to PX4 at udp:127.0.0.1:{GCS_LOCAL_BASE + n})",
            f"  MAVSDK     udp:127.0.0.1:{cfg.api} (connect with udpin://0.0.0.0:{cfg.api}; PX4 listens on "
            f"udp {API_LOCAL_BASE + n})",
        ]
    )


def up_main(args, note=print) -> int:
    """`hil up --autopilot px4-sitl`: vehicle_sim + PX4 SITL until Ctrl-C / SIGTERM / --duration.

    args: the `hil up` namespace (px4, px4_instance, speed_factor, truth_log, status_every, duration, seed).
    A child that exits ends the run with exit 1 and its last output line."""
    try:
        binary = find_binary(args.px4)
        rootfs_of(binary)
        n = args.px4_instance if args.px4_instance is not None else choose_instance()
    except Px4Error as e:
        raise UserError(str(e)) from None
    if n not in INSTANCES:
        raise UserError(f"--px4-instance {n}: use 1..9 (0 would take TCP 4560, our default simulator port)")
    if not instance_free(n):
        raise UserError(
            f"PX4 instance {n} is busy (TCP {SIM_PORT_BASE + n} or its UDP ports in use): pick another"
        )
    cfg = Px4Config(
        binary, instance=n, speed_factor=args.speed_factor or 0.0, truth_log=args.truth_log,
        status_every=args.status_every, seed=args.seed,
    )  # fmt: skip
    banner = f"hil up: starting PX4 SITL on vehicle_sim (Ctrl-C stops all)\n{endpoints_text(cfg)}"
    status = lambda line: line if line.startswith("status ") else None  # noqa: E731 (vehicle_sim's own)
    return supervise(Px4Stack(cfg), banner, status, args.duration, args.status_every, note)
