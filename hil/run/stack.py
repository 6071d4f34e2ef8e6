"""Start the simulated vehicle and the autopilot as two real processes wired together.

`Stack` is what `hil up`, `hil demo`, the benchmarks and the integration tests use, so they all start the
same thing the same way: vehicle_sim listening on the HIL port, the autopilot connecting to it, thrusters
on a CAN bus, the GCS face on UDP. Ports and bus are parameters; tests pass free ones.
"""

from __future__ import annotations

import os
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path

from hil.run.cpu import pin_to_cpu
from hil.run.process import ManagedProcess


def simulator_argv(
    vehicle: str,
    hil_port: int,
    *,
    seed: int = 0,
    lockstep: bool = False,
    free_run: str = "off",
    lockstep_every: int = 1,
    speed_factor: float = 0.0,
    truth_log: str | None = None,
    status_every: float = 0.0,
    stats_file: str | None = None,
) -> list[str]:
    """The vehicle_sim command line every launcher shares (our stack, PX4 SITL): the HIL server on loopback
    TCP ``hil_port``; in lockstep the start-up mode ``free_run`` (vehicle_sim.simulator "Start-up"), the
    wait grid and the speed cap; 0 / None leave an option out."""
    argv = [sys.executable, "-m", "vehicle_sim", "--vehicle", vehicle, "--hil", f"tcp:{hil_port}"]
    argv += ["--seed", str(seed)]
    if lockstep:
        argv += ["--lockstep", "--free-run", free_run]
        if lockstep_every > 1:
            argv += ["--lockstep-every", str(lockstep_every)]
        if speed_factor > 0:
            argv += ["--speed-factor", repr(float(speed_factor))]
    if truth_log:
        argv += ["--truth-log", truth_log]
    if status_every:
        argv += ["--status-every", f"{status_every:g}"]
    if stats_file:
        argv += ["--stats-file", stats_file]
    return argv


class StackError(RuntimeError):
    """A stack could not start (one line: what and how to fix)."""


@dataclass
class StackConfig:
    """Everything that differs between two stacks. Ports are loopback UDP/TCP ports."""

    vehicle: str = "bluerov2-heavy"
    controller: str = "pid"
    personality: str = "px4"
    hil_port: int = 4560
    gcs_ports: list[int] = field(default_factory=lambda: [14550, 14540])
    bus: str = "mcast:0"
    lockstep: bool = False
    seed: int = 0
    rate_hz: float | None = None  # None: the autopilot's default for the vehicle kind (50 Hz, quad 250 Hz)
    param_file: str | None = None
    truth_log: str | None = None
    sim_args: list[str] = field(default_factory=list)
    autopilot_args: list[str] = field(default_factory=list)
    status_every: float = 0.0
    lockstep_every: int = 1  # lockstep: the simulator waits (and the autopilot answers) every N IMU steps
    control_port: int | None = None  # the simulator's live fault command port (UDP, `hil fault`); None: off
    speed_factor: float = (
        0.0  # lockstep: at most this many sim s per wall s (vehicle-sim --speed-factor); 0: no cap
    )
    gcs_clock: str = "wall"  # lockstep: the autopilot's --gcs-clock (wall or sim)
    # lockstep: run both processes on this CPU once they are up (hil.run.cpu: a strict lockstep pair gains
    # nothing from a second CPU but a cross-CPU wake-up per answer); None: wherever the scheduler puts them
    cpu: int | None = None

    def __post_init__(self) -> None:
        if int(self.lockstep_every) != self.lockstep_every or self.lockstep_every < 1:
            raise ValueError(f"lockstep_every must be a whole number >= 1, got {self.lockstep_every!r}")
        self.lockstep_every = int(self.lockstep_every)

    def sim_argv(self) -> list[str]:
        # the client is our autopilot: wait for its first answer however long a loaded machine takes (the
        # simulator's "auto" start-up free-runs after 10 wall s, and the run would then depend on wall time)
        argv = simulator_argv(
            self.vehicle, self.hil_port, seed=self.seed, lockstep=self.lockstep, free_run="off",
            lockstep_every=self.lockstep_every, speed_factor=self.speed_factor, truth_log=self.truth_log,
            status_every=self.status_every,
        )  # fmt: skip
        argv += ["--bus", self.bus]
        if self.control_port is not None:
            argv += ["--control-port", str(self.control_port)]
        return argv + list(self.sim_args)

    def autopilot_argv(self) -> list[str]:
        argv = [
            sys.executable,
            "-m",
            "autopilot",
            "--vehicle",
            self.vehicle,
            "--hil",
            f"tcp:127.0.0.1:{self.hil_port}",
            "--bus",
            self.bus,
            "--controller",
            self.controller,
            "--personality",
            self.personality,
        ]
        if self.rate_hz is not None:
            argv += ["--rate", str(self.rate_hz)]
        for p in self.gcs_ports:
            argv += ["--gcs", f"udpout:127.0.0.1:{p}"]
        if self.lockstep:
            argv.append("--lockstep")
            if self.lockstep_every > 1:
                argv += ["--lockstep-every", str(self.lockstep_every)]
            if self.gcs_clock != "wall":
                argv += ["--gcs-clock", self.gcs_clock]
        if self.param_file:
            argv += ["--params", self.param_file]
        if self.status_every:
            argv += ["--status-every", str(self.status_every)]
        return argv + list(self.autopilot_args)


def port_in_use(port: int, kind: int = socket.SOCK_STREAM) -> bool:
    """True when a loopback port cannot be taken the way its server takes it (someone else is there).

    TCP: bound and listened on with SO_REUSEADDR, as the simulator's HIL server
    (bridge.mavlink.transports.tcp) does, so the TIME_WAIT connections a stopped or crashed stack leaves on
    the port for 60 s (Linux's TCP_TIMEWAIT_LEN) do not count: only a live listener or a socket bound
    without the option does. UDP has no TIME_WAIT: bound plainly (SO_REUSEADDR there would let the probe
    share a port whose owner set it too, and call a port in use free).
    """
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            if kind == socket.SOCK_STREAM:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind(("127.0.0.1", port))
                s.listen(1)
            else:
                s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def free_udp_port() -> int:
    """A loopback UDP port that is free now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Stack:
    """vehicle_sim + autopilot as two managed processes (own process groups, always cleaned up)."""

    def __init__(self, config: StackConfig, env: dict[str, str] | None = None) -> None:
        self.config = config
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.sim: ManagedProcess | None = None
        self.autopilot: ManagedProcess | None = None

    def check_ports(self) -> None:
        if port_in_use(self.config.hil_port):
            raise StackError(
                f"HIL port {self.config.hil_port} is in use (another simulator running?): "
                "stop it or pick another port with --hil-port"
            )

    def start_sim(self, timeout: float = 60.0) -> ManagedProcess:
        self.sim = ManagedProcess(self.config.sim_argv(), env=self.env, name="vehicle-sim")
        self.sim.wait_for("READY", timeout=timeout)
        self._pin(self.sim)
        return self.sim

    def start_autopilot(self, timeout: float = 60.0) -> ManagedProcess:
        self.autopilot = ManagedProcess(self.config.autopilot_argv(), env=self.env, name="autopilot")
        self.autopilot.wait_for("READY", timeout=timeout)
        self._pin(self.autopilot)
        return self.autopilot

    def _pin(self, p: ManagedProcess) -> None:
        """config.cpu: the process on that CPU once READY (its kernels were compiled on any CPU)."""
        if self.config.cpu is not None:
            pin_to_cpu(p.pid, self.config.cpu)

    def start(self, timeout: float = 60.0) -> Stack:
        self.check_ports()
        if self.config.param_file:
            Path(self.config.param_file).parent.mkdir(parents=True, exist_ok=True)
        try:
            self.start_sim(timeout)
            self.start_autopilot(timeout)
        except Exception:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for p in (self.autopilot, self.sim):
            if p is not None:
                p.stop()

    def __enter__(self) -> Stack:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
