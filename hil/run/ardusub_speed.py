"""ArduSub SITL's own top speed, and its speed on our physics: what `hil bench --peer ardusub` measures.

ArduSub SITL (one C++ process with its own simple submarine physics, ``--model vectored_6dof``) runs at
``--speedup`` far above what it can reach, so it runs flat out; its sim time is the ``time_boot_ms`` of the
SYSTEM_TIME messages it sends, its wall time our monotonic clock at their arrival. Over ``wall_s`` wall
seconds the figure is sim s per wall s, and its CPU ms per sim s from /proc (what ours quote too).

How it is asked (what the issue's side-by-side figures did): its MAVLink streams stopped
(REQUEST_DATA_STREAM all, rate 0: with its default streams it spends its time writing telemetry, 32x
against 43x quiet in the issue's runs) and SYSTEM_TIME alone at 2 Hz sim time, so the reader costs our
side almost nothing. The binary is started directly (never sim_vehicle.py), in a scratch directory with
ArduPilot's sub-6dof defaults when it sits in an ArduPilot tree (hil.run.ardusub.ardupilot_defaults), on
the first SITL instance whose TCP ports are free.

The pair (``measure_pair``): the same binary with ``--model JSON`` flying ``vehicle_sim.json_physics`` (both
started by hil.run.ardusub.ArduSubStack, the processes `hil up --autopilot ardusub-sitl` runs), at
``--speedup`` far above its reach and FAST_FRAME_RATE_HZ physics frames (SIM_RATE_HZ, what `hil up
--speed-factor X` uses above real time), measured the same way, with the CPU of both processes. Both
command lines come from ArduSubConfig.sitl_argv (its ``model`` field says whose physics).
"""

from __future__ import annotations

import math
import os
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from hil.run.ardusub import (
    FAST_FRAME_RATE_HZ,
    ArduSubConfig,
    ArduSubError,
    ArduSubStack,
    ardupilot_defaults,
)
from hil.run.cpu import pick_cpu
from hil.run.process import ManagedProcess
from hil.run.stack import port_in_use

SPEEDUP = 1000.0  # far above its reach (30-50x measured at 200 on the 2-core VM): it runs flat out
SYSTEM_TIME_HZ = 2.0  # sim-time rate of the one stream we ask for: 60-140 messages per wall s at 30-70x
MAV_CMD_SET_MESSAGE_INTERVAL = 511
SYSTEM_TIME_ID = 2
TICKS_PER_S = os.sysconf("SC_CLK_TCK")
OWN_MODEL = "vectored_6dof"  # SITL's own submarine physics (libraries/SITL/SIM_Submarine.cpp)
JSON_PORT = (
    9002  # json_physics's UDP port for instance 0 (SITL's default --sim-port-out); + 10 N per instance
)


@dataclass
class SpeedWindow:
    """(wall s, time_boot_ms) samples of one run; the pure part of the measurement.

    A time_boot_ms that goes backwards means the firmware restarted (or a stale connection): ValueError,
    never a silently wrong figure."""

    samples: list[tuple[float, int]] = field(default_factory=list)

    def add(self, wall_s: float, time_boot_ms: int) -> None:
        if self.samples and time_boot_ms < self.samples[-1][1]:
            raise ValueError(
                f"ArduSub's time_boot_ms went back from {self.samples[-1][1]} to {time_boot_ms} ms "
                "(did it reboot?)"
            )
        self.samples.append((wall_s, int(time_boot_ms)))

    @property
    def wall_s(self) -> float:
        return self.samples[-1][0] - self.samples[0][0] if len(self.samples) > 1 else 0.0

    @property
    def sim_s(self) -> float:
        return (self.samples[-1][1] - self.samples[0][1]) * 1e-3 if len(self.samples) > 1 else 0.0

    def rate(self) -> float:
        """Sim s per wall s between the first and the last sample (NaN with fewer than 2 or no wall time)."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.nan


def cpu_seconds(pid: int) -> float:
    """User + system CPU s of process ``pid`` (Linux /proc/PID/stat fields 14 and 15)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()  # the name may hold spaces: fields after it
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S


def free_instance(first: int = 3, last: int = 60) -> int:
    """The first SITL instance (-I N) whose TCP ports 5760/5762/5763 + 10 N and json_physics's UDP 9002 + 10 N
    are free on loopback."""
    for n in range(first, last + 1):
        tcp = any(port_in_use(p + 10 * n) for p in (5760, 5762, 5763))
        if not tcp and not port_in_use(JSON_PORT + 10 * n, socket.SOCK_DGRAM):
            return n
    raise ArduSubError(f"no free ArduSub SITL instance in {first}..{last} (TCP 5760 + 10 N all taken)")


def own_physics_config(binary: Path, instance: int, speedup: float = SPEEDUP) -> ArduSubConfig:
    """ArduSub SITL on its own submarine physics (no json_physics), flat out."""
    return ArduSubConfig(binary, model=OWN_MODEL, instance=instance, speedup=speedup)


def pair_config(
    binary: Path,
    instance: int,
    speedup: float = SPEEDUP,
    frame_rate_hz: float = FAST_FRAME_RATE_HZ,
    same_cpu: bool = True,
) -> ArduSubConfig:
    """ArduSub SITL flying json_physics (the JSON face), flat out, as `hil up --speed-factor` runs it
    above real time: ``frame_rate_hz`` frames per sim s, both processes on the least busy CPU (unless
    ``same_cpu`` is False); json_physics's status line off."""
    return ArduSubConfig(
        binary, instance=instance, json_port=JSON_PORT + 10 * instance, speedup=speedup,
        frame_rate_hz=frame_rate_hz, status_every=0.0, cpu=pick_cpu() if same_cpu else None,
    )  # fmt: skip


def _connect(port: int, timeout_s: float):
    """pymavlink on SITL's SERIAL0 once it listens (probed with a plain socket: pymavlink's own retry
    prints to stdout)."""
    from pymavlink import mavutil

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise ArduSubError(
                    f"ArduSub SITL did not listen on TCP {port} within {timeout_s:g} s"
                ) from None
            time.sleep(0.2)
    return mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, autoreconnect=False)


def measure(
    binary: Path, wall_s: float = 30.0, speedup: float = SPEEDUP, start_timeout_s: float = 60.0
) -> dict:
    """Start ArduSub SITL on its own physics, quiet its streams, read SYSTEM_TIME for ``wall_s`` wall s,
    stop it. Returns real_time_factor (sim s per wall s), sim_s, wall_s, cpu_ms_per_sim_s, samples,
    instance, speedup."""
    cfg = own_physics_config(binary, free_instance(), speedup)
    with tempfile.TemporaryDirectory(prefix="hil-bench-ardusub-") as d:
        base = ardupilot_defaults(binary)
        proc = ManagedProcess(cfg.sitl_argv(Path(d), [base] if base else []), name="ardusub", cwd=d)
        try:
            return _measure_running(cfg, {"ardusub": proc.pid}, wall_s, start_timeout_s)
        finally:
            proc.stop()


def measure_pair(
    binary: Path,
    wall_s: float = 30.0,
    speedup: float = SPEEDUP,
    frame_rate_hz: float = FAST_FRAME_RATE_HZ,
    start_timeout_s: float = 60.0,
    env: dict[str, str] | None = None,
    same_cpu: bool = True,
) -> dict:
    """The same window with ArduSub SITL flying json_physics (hil.run.ardusub.ArduSubStack: both processes,
    lockstep over UDP). Returns measure()'s keys (cpu_ms_per_sim_s is ArduSub's) plus sim_cpu_ms_per_sim_s
    (json_physics's), frame_rate_hz, cpu (the one both ran on, None with ``same_cpu`` False) and cpus (each
    process's CPUs at the end of the window)."""
    cfg = pair_config(binary, free_instance(), speedup, frame_rate_hz, same_cpu)
    with ArduSubStack(cfg, env=env) as stack:
        assert stack.sim is not None and stack.firmware is not None
        pids = {"ardusub": stack.firmware.pid, "sim": stack.sim.pid}
        r = _measure_running(cfg, pids, wall_s, start_timeout_s)
        cpus = {k: sorted(os.sched_getaffinity(p)) for k, p in pids.items()}  # where they ran (main threads)
    return r | {"frame_rate_hz": frame_rate_hz, "cpu": cfg.cpu, "cpus": cpus}


def _measure_running(cfg: ArduSubConfig, pids: dict[str, int], wall_s: float, timeout_s: float) -> dict:
    """Connect to a started SITL, quiet its streams, ask for SYSTEM_TIME and read the window."""
    m = _connect(cfg.tcp_port, timeout_s)
    try:
        if m.wait_heartbeat(timeout=timeout_s) is None:
            raise ArduSubError("ArduSub SITL sent no HEARTBEAT")
        m.mav.request_data_stream_send(m.target_system, m.target_component, 0, 0, 0)  # all streams off
        m.mav.command_long_send(
            m.target_system, m.target_component, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            SYSTEM_TIME_ID, 1e6 / SYSTEM_TIME_HZ, 0, 0, 0, 0, 0,
        )  # fmt: skip
        return _read_window(m, pids, wall_s) | {"instance": cfg.instance, "speedup": cfg.speedup}
    finally:
        m.close()


def _read_window(m, pids: dict[str, int], wall_s: float) -> dict:
    """SYSTEM_TIME for wall_s wall s from the first one on; the CPU of every process in ``pids`` over the
    window (``cpu_ms_per_sim_s`` for "ardusub", ``<name>_cpu_ms_per_sim_s`` for the others)."""
    win = SpeedWindow()
    cpu0: dict[str, float] = {}
    end = math.inf
    while time.monotonic() < end:
        msg = m.recv_match(type="SYSTEM_TIME", blocking=True, timeout=2.0)
        if msg is None:
            raise ArduSubError("ArduSub SITL stopped sending SYSTEM_TIME")
        now = time.monotonic()
        if not win.samples:
            cpu0, end = {k: cpu_seconds(p) for k, p in pids.items()}, now + wall_s
        win.add(now, msg.time_boot_ms)
    out = {
        "real_time_factor": win.rate(),
        "sim_s": win.sim_s,
        "wall_s": win.wall_s,
        "samples": len(win.samples),
    }
    for k, p in pids.items():
        cpu = cpu_seconds(p) - cpu0[k]
        key = "cpu_ms_per_sim_s" if k == "ardusub" else f"{k}_cpu_ms_per_sim_s"
        out[key] = cpu / win.sim_s * 1e3 if win.sim_s > 0 else math.nan
    return out
