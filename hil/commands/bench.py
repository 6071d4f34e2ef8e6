"""`hil bench`: every benchmark of the simulator and autopilot issues, printed as one table with targets.

    hil bench                       # all, with the defaults (the real-time run takes 10 minutes)
    hil bench --quick               # all, shortened (about a minute)
    hil bench --only physics,inprocess --repeats 5
    hil bench --only realtime --minutes 2
    hil bench --only lockstep,inprocess --peer ardusub   # ArduSub SITL's top speed alternated with ours

Benchmarks (names for --only / --skip):

- physics:   Plant.advance alone (numba RK4 at 1 kHz, 8 thrusters): us per RK4 step, real-time factor.
- esc:       the simulator's ESC bank: us to decode + dispatch one esc.RawCommand; us per bank poll with
             Status due; us to decode one esc.Status with dronecan and with bridge.dronecan.esc_status_fast
             (what the autopilot uses), and to encode its payload (what the bank uses).
- inprocess: SimulatorCore + AutopilotCore in one loop, no transport (250 Hz IMU, 50 Hz control, a depth
             step mission): simulated s per wall s, and where the wall time goes (ms per sim s); without
             --quick also the bluerov2-square scenario through hil.run.inprocess (`hil scenario run`).
- lockstep:  the two processes (vehicle_sim + autopilot over MAVLink TCP + DroneCAN on an mcast: bus),
             lockstep, the same depth step: simulated s per wall s (median of repeats), CPU ms per sim s of
             each process, and the CPU time of the simulator loop's stages (ms per sim s).
- realtime:  the two processes in real time at 50 Hz for --minutes: missed deadlines and step lateness
             of both loops, sensor-to-command latency (HIL_SENSOR sent -> RawCommand from it received).
- sweep:     `hil sweep` of 60 s in-process bluerov2 runs: runs/h with 1 and 2 pool workers, Ray against the
             pool, a --sweep-runs sweep end to end, the per-run overhead, 1000 runs' wall (hil.sweeps.bench).
- sweep-hil: the same runs over --path hil (two processes each): runs/h with 1 and 2 workers.

--peer ardusub (binary from --ardusub or $ARDUSUB_BIN) measures ArduSub SITL flying its own physics flat
out (hil.run.ardusub_speed: sim time from its time_boot_ms over --peer-seconds wall s) after each of our
lockstep and in-process runs, so both see the same minutes of the machine, and prints our speed figures
over its median; after each such run it also measures ArduSub SITL flying our physics (json_physics's JSON
face, hil.run.ardusub_speed.measure_pair) and prints that pair's speed over ArduSub's own.

Figures are medians of repeats where repeats make sense. The machine is shared: compare ratios within one
run. Nothing here asserts; the table says which targets held.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from autopilot.cli import build_parser as autopilot_parser
from autopilot.commander import Commander
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.guidance.mission_items import MissionItem
from bridge.can import open_bus
from bridge.can.mcast import claim_bus
from bridge.dronecan.esc_status_fast import decode_esc_status_frames, esc_status_payload
from bridge.dronecan.port import ESC_STATUS, DroneCanPort, EscStatusListener, RawCommandPublisher
from common.geo import DEFAULT_ORIGIN
from hil.devtools import sched_trace
from hil.devtools.sched_probe import spans_overlapping, spans_with_steal
from hil.run.ardusub import ArduSubError
from hil.run.ardusub import find_binary as find_ardusub
from hil.run.ardusub_speed import measure as measure_ardusub
from hil.run.ardusub_speed import measure_pair as measure_ardusub_pair
from hil.run.cpu import pick_cpu
from hil.run.fused_inprocess import FusedImuTicks
from hil.run.inprocess import run_inprocess as run_scenario
from hil.run.stack import Stack, StackConfig
from hil.scenarios.model import load_scenario
from hil.sweeps.bench import bench_sweep as sweep_figures
from hil.sweeps.bench import bench_sweep_hil as sweep_hil_figures
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.physics.bench import bench_physics as run
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.model import load_vehicle

BENCHES = ("physics", "esc", "inprocess", "lockstep", "realtime", "sweep", "sweep-hil")
PEERS = ("ardusub",)


# --------------------------------------------------------------------------------------------- table
@dataclass
class Row:
    """One figure of the table. target: e.g. '>= 200' or '<= 1.0' (same unit) or '' (information)."""

    bench: str
    figure: str
    value: float
    unit: str = ""
    target: str = ""
    note: str = ""

    @property
    def ok(self) -> bool | None:
        return judge(self.value, self.target)


_TARGET = re.compile(r"^\s*(>=|<=|==|>|<)\s*([-+0-9.eE]+)\s*$")


def judge(value: float, target: str) -> bool | None:
    """True/False when ``value`` meets/misses ``target`` ('>= 200', '<= 1', '== 0'); None without one.

    A NaN value never meets a target. A malformed target raises ValueError (a bug in this file)."""
    if not target:
        return None
    m = _TARGET.match(target)
    if m is None:
        raise ValueError(f"bad target {target!r}: use '>= X', '<= X' or '== X'")
    op, x = m.group(1), float(m.group(2))
    if not math.isfinite(value):
        return False
    return {
        ">=": value >= x,
        "<=": value <= x,
        "==": value == x,
        ">": value > x,
        "<": value < x,
    }[op]


def fmt_value(v: float) -> str:
    """Short human number: 3 significant digits, no exponent for everyday magnitudes."""
    if not math.isfinite(v):
        return "n/a"
    a = abs(v)
    if a == 0 or a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 1:
        return f"{v:.2f}"
    return f"{v:.3g}"


def format_table(rows: Sequence[Row]) -> str:
    """The rows as a fixed-width text table: bench | figure | value unit | target | ok | note."""
    head = ("bench", "figure", "value", "target", "ok", "note")
    body = []
    for r in rows:
        ok = r.ok
        body.append(
            (
                r.bench,
                r.figure,
                f"{fmt_value(r.value)} {r.unit}".strip(),
                f"{r.target} {r.unit}".strip() if r.target else "",
                "" if ok is None else ("yes" if ok else "NO"),
                r.note,
            )
        )
    widths = [max(len(head[i]), *(len(b[i]) for b in body)) if body else len(head[i]) for i in range(6)]
    line = "  ".join("-" * w for w in widths[:5])
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)).rstrip(), line]
    out += ["  ".join(c.ljust(w) for c, w in zip(b, widths)).rstrip() for b in body]
    return "\n".join(out)


def median_runs(fn: Callable[[], dict], repeats: int, between: Callable[[], None] | None = None) -> dict:
    """Run ``fn`` ``repeats`` times; the median of every numeric key (other keys from the last run).

    between: called after each run (``--peer``: the peer's measurement, so ours and its alternate)."""
    runs = []
    for _ in range(max(1, int(repeats))):
        runs.append(fn())
        if between is not None:
            between()
    out = dict(runs[-1])
    for k, v in runs[-1].items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            vals = [r[k] for r in runs if isinstance(r.get(k), (int, float))]
            out[k] = statistics.median(vals)
    out["repeats"] = len(runs)
    return out


_STATUS_RE = re.compile(r"status t=([0-9.]+)s rtf=([0-9.]+)")


def status_rtfs(lines: Sequence[str], after_sim_s: float = 0.0) -> list[tuple[float, float]]:
    """(sim t, rtf) of the simulator's status lines whose t is past ``after_sim_s`` (rtf > 0 only)."""
    out = []
    for ln in lines:
        m = _STATUS_RE.search(ln)
        if m:
            t, rtf = float(m.group(1)), float(m.group(2))
            if t > after_sim_s and rtf > 0:
                out.append((t, rtf))
    return out


def parse_timing_line(text: str, prefix: str = "autopilot: timing ") -> dict | None:
    """The JSON of the last ``autopilot: timing {...}`` line in a process's output (None if absent)."""
    found = None
    for ln in text.splitlines():
        if ln.startswith(prefix):
            try:
                found = json.loads(ln[len(prefix) :])
            except ValueError:
                continue
    return found


# --------------------------------------------------------------------------------------------- 1 physics
def bench_physics(quick: bool, repeats: int, vehicle: str) -> list[Row]:
    r = run(vehicle, sim_seconds=2.0 if quick else 10.0, repeats=repeats)
    note = f"{r['n_thrusters']} thrusters, median of {r['repeats']}"
    return [
        Row("physics", "RK4 step (1 kHz)", r["us_per_step"], "us", "", note),
        Row("physics", "real-time factor", r["real_time_factor"], "x", ">= 200", note),
    ]


# --------------------------------------------------------------------------------------------- 2 ESC bank
def _time_esc_status_codec(n: int) -> tuple[float, float]:
    """The fast esc.Status codec alone (bridge.dronecan.esc_status_fast): s for n payload encodes and for
    n decodes of one Status's frames."""
    from dronecan import transport

    st = ESC_STATUS(esc_index=3, error_count=2, voltage=15.9, current=12.3, temperature=301.0, rpm=-2500)
    st.power_rating_pct = 40
    frames = transport.Transfer(payload=st, source_node_id=12, transfer_id=5).to_frames()
    t0 = time.perf_counter()
    for k in range(n):
        esc_status_payload(k, 15.9, 12.3 + k * 1e-3, 301.0, -2500, 40, 3)
    t_enc = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n):
        decode_esc_status_frames(frames)
    return t_enc, time.perf_counter() - t0


def bench_esc(quick: bool, repeats: int, vehicle: str) -> list[Row]:
    """RawCommand decode + dispatch in the simulator's ESC bank, bank poll with Status due, Status decode
    in the autopilot's DroneCAN port (all on an in-process virtual bus: CPU cost only)."""
    veh = load_vehicle(vehicle)
    escs = [(t.esc_index, t.node_id, t.name) for t in veh.thrusters]
    n = 300 if quick else 2000
    cmds = [0.1 * ((i % 7) - 3) for i in range(max(e[0] for e in escs) + 1)]

    def once() -> dict:
        name = f"virtual:bench-{os.getpid()}-{random.random()}"
        bus_a, bus_b, bus_c = open_bus(name), open_bus(name), open_bus(name)
        bank = EscBank(bus_b, escs, status_rate_hz=20.0)
        pub = RawCommandPublisher(bus_a, node_id=100)
        bank.poll(0.0)
        t_raw = 0.0
        for _ in range(n):
            pub.publish(cmds)
            t0 = time.perf_counter()
            bank._read()
            t_raw += time.perf_counter() - t0
        # poll at 250 Hz of sim time, Status 20 Hz x n ESCs: what one simulator step pays on average
        t_poll = 0.0
        for k in range(n):
            t0 = time.perf_counter()
            bank.poll(1.0 + k * 0.004)
            t_poll += time.perf_counter() - t0
        # the autopilot's side: decode the Status frames the polls above put on the bus
        port = DroneCanPort(bus_c, node_id=11, name="org.hilstack.bench")
        listener = EscStatusListener(port)
        sent = bank.counters["status_sent"]
        for k in range(n):
            bank.poll(100.0 + k * 0.004)
        got_frames = 0
        t0 = time.perf_counter()
        got_frames = port.poll(200.0)
        t_status = time.perf_counter() - t0
        statuses = bank.counters["status_sent"] - sent
        # the autopilot's CAN poll per 4 ms step, as it runs: Status decoded per ESC at 5 Hz, one per poll
        port2 = DroneCanPort(bus_c, node_id=12, name="org.hilstack.bench2")
        lazy = EscStatusListener(port2, decode_period_s=0.2)
        port2.poll(300.0)
        t_lazy, worst_lazy = 0.0, 0.0
        for k in range(n):
            bank.poll(300.0 + k * 0.004)
            t0 = time.perf_counter()
            port2.poll(300.0 + k * 0.004)
            dt = time.perf_counter() - t0
            t_lazy += dt
            worst_lazy = max(worst_lazy, dt)
        for x in (bank, pub, port, port2):
            x.close()
        for b in (bus_a, bus_b, bus_c):
            b.close()
        del listener, lazy
        t_enc, t_dec = _time_esc_status_codec(n)
        return {
            "fast_encode_us": t_enc / n * 1e6,
            "fast_decode_us": t_dec / n * 1e6,
            "raw_us": t_raw / n * 1e6,
            "poll_us": t_poll / n * 1e6,
            "status_decode_us": t_status / max(1, statuses) * 1e6,
            "lazy_poll_us": t_lazy / n * 1e6,
            "lazy_worst_us": worst_lazy * 1e6,
            "frames": got_frames,
        }

    return _esc_rows(median_runs(once, repeats), len(escs))


def _esc_rows(r: dict, n_escs: int) -> list[Row]:
    note = f"{n_escs} ESCs, median of {r['repeats']}"
    return [
        Row("esc", "RawCommand decode+dispatch", r["raw_us"], "us", "", note),
        Row("esc", "bank poll per 4 ms step", r["poll_us"], "us", "", "Status 20 Hz/ESC + NodeStatus 1 Hz"),
        Row("esc", "esc.Status decode, dronecan", r["status_decode_us"], "us", "", "eager listener"),
        Row("esc", "esc.Status payload encode", r["fast_encode_us"], "us", "", "simulator: esc_status_fast"),
        Row("esc", "esc.Status decode, fast", r["fast_decode_us"], "us", "", "autopilot: 3 frames -> values"),
        Row(
            "esc",
            "autopilot CAN poll per 4 ms step",
            r["lazy_poll_us"],
            "us",
            "",
            f"Status decoded at 5 Hz/ESC, 1 per poll; worst {fmt_value(r['lazy_worst_us'])} us",
        ),
    ]


# --------------------------------------------------------------------------------------------- 3 in-process
def depth_step_mission(depth_m: float = 2.0, north_m: float = 0.0):
    """One waypoint ``depth_m`` below the origin (and ``north_m`` north): a depth step as a mission."""

    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(north_m, 0.0, 0.0)
    return [MissionItem(0, 6, 16, 1, 1, 0.0, 0.3, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), -depth_m)]


def run_inprocess(vehicle: str = "bluerov2-heavy", sim_seconds: float = 20.0, seed: int = 0) -> dict:
    """SimulatorCore + AutopilotCore in one loop, no transport: the depth-step mission armed at t = 1 s.

    Returns sim_s, wall_s, real_time_factor, us per simulated second of: sense (sim sensors + truth),
    feed (autopilot estimator updates), control (AutopilotCore.step), advance (physics), final depth (m).
    """
    # long: one timed loop, its per-stage clocks inline (a call per stage would be timed with them)
    veh = load_vehicle(vehicle)
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    plant = Plant(veh)
    plant.advance(plant.dt)  # numba compile / cache load outside the timing
    plant.reset()
    sim = SimulatorCore(plant, SensorSuite(cfg, seed=seed), len(veh.thrusters))
    cmd = Commander()
    ap = AutopilotCore(veh, cmd, CoreConfig(loop_rate_hz=50.0))
    pc = time.perf_counter
    t_sense = t_feed = t_ctrl = t_adv = t_fused = 0.0
    # the IMU-only ticks in blocks of one compiled call (hil.run.fused_inprocess; span 0: the plain tick)
    fused = FusedImuTicks.make(sim, ap, wire=False)
    armed = False
    end_us = round((sim_seconds + 1.0) * 1e6)
    wall0 = pc()
    timed_from = None
    cpu_from = time.process_time()
    sensed = False  # the tick at sim.t_us was sensed and fed by the block before it (fused.sensed)
    while sim.t_us < end_us:
        if not armed and sim.t_us >= 1_000_000:
            cmd.replace_mission(depth_step_mission())
            cmd.start_mission()
            cmd.arm(force=True)
            armed = True
            timed_from = pc()
            cpu_from = time.process_time()
            t_sense = t_feed = t_ctrl = t_adv = t_fused = 0.0
        stop_us = end_us if armed else 1_000_000
        if fused is not None and not sensed:
            a = pc()
            m = fused.span(None, stop_us)
            if m:
                fused.run(m)
                c = pc()
                t_fused += c - a
                sensed = fused.sensed
                if not sensed:  # no instant after the block (or not sensed: the plain tick next)
                    continue
        if sensed:  # the instant's sense and intakes were the block's: its control step and advance
            t = sim.t_us * 1e-6
            c = pc()
        else:
            a = pc()
            frame, _truth, _due = sim.sense()
            b = pc()
            t = frame.t_us * 1e-6
            if frame.imu is not None:
                imu = frame.imu
                ap.on_imu(t, imu.accel, imu.gyro, imu.mag if imu.mag_fresh else None)
            if frame.pressure is not None:
                ap.on_pressure(t, frame.pressure.abs_pressure_pa)
            if frame.navfix is not None:
                fx = frame.navfix
                ap.on_navfix(fx.t_s, fx.position_ned, fx.velocity_body, fx.q_wxyz)
            c = pc()
            t_sense += b - a
            t_feed += c - b
        if ap.control_due(t):
            sim.set_commands(ap.step(t).commands)
        d = pc()
        t_ctrl += d - c
        sensed = False
        if fused is not None:  # this tick's advance at the head of the next block, where fused
            m = fused.span(None, stop_us, after=True)
            if m:
                fused.run(m)
                t_fused += pc() - d
                sensed = fused.sensed
                continue
        e = pc()
        sim.advance()
        t_adv += pc() - e
    wall = pc() - (timed_from if timed_from is not None else wall0)
    cpu = time.process_time() - cpu_from
    per = 1e6 / sim_seconds
    return {
        "sim_s": sim_seconds,
        "wall_s": wall,
        "real_time_factor": sim_seconds / wall,
        "cpu_s": cpu,
        "sense_us_per_s": t_sense * per,
        "feed_us_per_s": t_feed * per,
        "control_us_per_s": t_ctrl * per,
        "advance_us_per_s": t_adv * per,
        "fused_us_per_s": t_fused * per,
        "depth_m": float(plant.eta()[2]),
    }


def bench_inprocess(
    quick: bool, repeats: int, vehicle: str, between: Callable[[], None] | None = None
) -> list[Row]:
    secs = 5.0 if quick else 20.0
    r = median_runs(lambda: run_inprocess(vehicle, secs), repeats, between)
    note = f"{secs:g} sim s depth step, median of {r['repeats']}"
    ms = 1e-3
    staged = sum(r[k] for k in ("sense_us_per_s", "feed_us_per_s", "control_us_per_s", "advance_us_per_s",
                                "fused_us_per_s"))  # fmt: skip
    rest = r["wall_s"] / r["sim_s"] * 1e3 - staged * ms
    return [
        Row("inprocess", "sim s per wall s", r["real_time_factor"], "x", ">= 200", note),
        Row("inprocess", "sim s per CPU s", r["sim_s"] / r["cpu_s"], "x", ">= 200", "CPU time: less noisy"),
        Row("inprocess", "wall per sim s", r["wall_s"] / r["sim_s"] * 1e3, "ms", "<= 5", "wall clock"),
        Row("inprocess", "  sim sensors+truth", r["sense_us_per_s"] * ms, "ms/sim s", "", "250 x sense()"),
        Row(
            "inprocess",
            "  estimator updates",
            r["feed_us_per_s"] * ms,
            "ms/sim s",
            "",
            "250 IMU + baro + fix",
        ),
        Row("inprocess", "  AutopilotCore.step", r["control_us_per_s"] * ms, "ms/sim s", "", "50 steps"),
        Row("inprocess", "  physics advance", r["advance_us_per_s"] * ms, "ms/sim s", "", "plain ticks' RK4"),
        Row(
            "inprocess",
            "  fused IMU-only ticks",
            r["fused_us_per_s"] * ms,
            "ms/sim s",
            "",
            "4 in 5 ticks whole, the control tick's sense + estimator and its physics: 2 calls a block",
        ),
        Row("inprocess", "  loop itself", rest, "ms/sim s", "", "the rest"),
        Row("inprocess", "depth reached", r["depth_m"], "m", "", "mission: 2 m (sanity check)"),
    ] + ([] if quick else bench_scenario("bluerov2-square", repeats, between))


def bench_scenario(name: str, repeats: int, between: Callable[[], None] | None = None) -> list[Row]:
    """hil.run.inprocess.run_inprocess of a bundled scenario (what `hil scenario run` does: float32 wire
    values, events, recording of every control step): simulated s per wall s, median of ``repeats``."""

    sc = load_scenario(name)
    r = median_runs(lambda: {"x": run_scenario(sc, progress=False).speed}, repeats, between)
    note = f"{sc.duration_s:g} s scenario + warm-up, recorder on, median of {r['repeats']}"
    return [Row("inprocess", f"scenario {name} (runner)", r["x"], "x", ">= 200", note)]


# --------------------------------------------------------------------------------------------- stacks
def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _autopilot_supports(flag: str) -> bool:
    return any(flag in a.option_strings for a in autopilot_parser()._actions)


def gcs_start_mission(port: int, items, timeout_s: float = 60.0) -> str:
    """As a GCS on udpin:127.0.0.1:port: upload ``items``, arm (retrying until pre-arm checks pass) and
    start the mission. Returns '' or a one-line reason."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        if m.wait_heartbeat(timeout=timeout_s) is None:
            return "no HEARTBEAT from the autopilot"
        ts, tc = m.target_system, m.target_component
        m.mav.mission_count_send(ts, tc, len(items), 0)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=1)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != 0:
                    return f"mission refused (MISSION_ACK {msg.type})"
                break
            it = items[msg.seq]
            m.mav.mission_item_int_send(
                ts, tc, it.seq, it.frame, it.command, it.current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
            )  # fmt: skip
        else:
            return "mission upload timed out"

        def command(cmd: int, *params: float) -> int | None:
            p = [*params] + [0.0] * (7 - len(params))
            m.mav.command_long_send(ts, tc, cmd, 0, *p)
            end = time.monotonic() + 3
            while time.monotonic() < end:
                a = m.recv_match(type="COMMAND_ACK", timeout=0.5)
                if a is not None and a.command == cmd:
                    return int(a.result)
            return None

        deadline = time.monotonic() + timeout_s
        while command(400, 1.0) != 0:  # MAV_CMD_COMPONENT_ARM_DISARM: pre-arm checks need sensor data
            if time.monotonic() > deadline:
                return "arming refused"
            time.sleep(0.2)
        if command(300, 0.0, 0.0) != 0:  # MAV_CMD_MISSION_START
            return "mission start refused"
        return ""
    finally:
        m.close()


def _stack(
    lockstep: bool,
    vehicle: str,
    tmp: Path,
    sim_args: list[str],
    ap_args: list[str],
    bus: str,
    lockstep_every: int = 1,
    cpu: int | None = None,
):
    cfg = StackConfig(
        cpu=cpu,
        lockstep_every=lockstep_every,
        vehicle=vehicle,
        hil_port=_free_port(socket.SOCK_STREAM),
        gcs_ports=[_free_port(socket.SOCK_DGRAM)],
        bus=bus,
        lockstep=lockstep,
        param_file=str(tmp / "params.json"),
        sim_args=sim_args,
        autopilot_args=ap_args,
    )
    return Stack(cfg)


def run_lockstep(
    vehicle: str = "bluerov2-heavy",
    sim_seconds: float = 30.0,
    every: int = 5,
    esc_rate_hz: float = 10.0,
    one_cpu: bool = True,
) -> dict:
    """Two processes in lockstep flying the depth step; sim s per wall s measured by the simulator from
    arming to the end (its stats file), plus CPU s of both processes per sim s. one_cpu: both on the least
    busy CPU (hil.run.cpu), as `hil up --lockstep` runs them."""
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as d, claim_bus() as bus:
        tmp = Path(d)
        stats = tmp / "sim.json"
        sim_args = [
            "--status-every",
            "1",
            "--stats-file",
            str(stats),
            "--esc-status-rate",
            f"{esc_rate_hz:g}",
        ]
        ap_args: list[str] = ["--stats-file", str(tmp / "ap.json")]
        cpu = pick_cpu() if one_cpu else None
        st = _stack(True, vehicle, tmp, sim_args, ap_args, bus.spec, lockstep_every=every, cpu=cpu)  # every
        st.start()
        try:
            why = gcs_start_mission(st.config.gcs_ports[0], depth_step_mission())
            if why:
                raise RuntimeError(f"lockstep bench: {why}")
            t_armed = _last_sim_time(st.sim.output())
            st.sim.wait_for(f"status t={t_armed + sim_seconds:.3f}s", timeout=sim_seconds * 10 + 60)
            out = st.sim.output()
        finally:
            st.stop()
        rtfs = [r for t, r in status_rtfs(out.splitlines(), t_armed + 1.0)][:-1] or [math.nan]
        ap_timing = parse_timing_line(st.autopilot.output()) or {}
        ap_file = tmp / "ap.json"
        if not ap_timing and ap_file.exists():
            ap_timing = json.loads(ap_file.read_text())
        sim_stats = json.loads(stats.read_text()) if stats.exists() else {}
    return {
        "real_time_factor": statistics.median(rtfs),
        "windows": len(rtfs),
        "every": every,
        "lockstep_misses": sim_stats.get("lockstep_misses", math.nan),
        "unaligned": sim_stats.get("unaligned_answers", math.nan),
        "sim_cpu_s": sim_stats.get("cpu_s", math.nan),
        "ap_cpu_s": ap_timing.get("cpu_s", math.nan),
        "sim_s_total": sim_stats.get("sim_s", math.nan),
        **{f"stage_{k}": v for k, v in sim_stats.get("stages_ms_per_sim_s", {}).items()},
    }


def _last_sim_time(text: str) -> float:
    ts = [float(m.group(1)) for m in _STATUS_RE.finditer(text)]
    return math.ceil(max(ts)) if ts else 0.0


def bench_lockstep(
    quick: bool,
    repeats: int,
    vehicle: str,
    every: int,
    between: Callable[[], None] | None = None,
    one_cpu: bool = True,
) -> list[Row]:
    secs = 10.0 if quick else 30.0
    rows = []
    base = run_lockstep(vehicle, secs, every=1, esc_rate_hz=20.0, one_cpu=one_cpu)
    if between is not None:
        between()
    fast = (
        median_runs(
            lambda: run_lockstep(vehicle, secs, every=every, esc_rate_hz=10.0, one_cpu=one_cpu),
            repeats,
            between,
        )
        if every > 1
        else base
    )
    per = fast["sim_s_total"] if fast["sim_s_total"] else math.nan
    sim_cpu, ap_cpu = fast["sim_cpu_s"] / per * 1e3, fast["ap_cpu_s"] / per * 1e3
    rows.append(
        Row(
            "lockstep", "two processes, every step", base["real_time_factor"], "x", "", "PX4-style, ESC 20 Hz"
        )
    )
    note = f"--lockstep-every {every}, ESC Status 10 Hz, median of {fast.get('repeats', 1)}"
    rows.append(Row("lockstep", "two processes (sim s/wall s)", fast["real_time_factor"], "x", ">= 20", note))
    cpu_x = 1e3 / (sim_cpu + ap_cpu) if sim_cpu + ap_cpu > 0 else math.nan
    rows.append(Row("lockstep", "  CPU-bound estimate", cpu_x, "x", "", "sim s / CPU s of both"))
    rows.append(Row("lockstep", "  simulator CPU", sim_cpu, "ms/sim s", "", "process time"))
    rows.append(Row("lockstep", "  autopilot CPU", ap_cpu, "ms/sim s", "", "process time"))
    what = {
        "sense": "truth + sensors",
        "send": "HIL messages out",
        "wait": "waiting: poll, TCP in, parse",
        "can": "ESC bank: RawCommand in, Status out",
        "step": "commands, physics, telemetry",
    }
    for k, doc in what.items():
        if f"stage_{k}" in fast:
            rows.append(Row("lockstep", f"  sim CPU: {k}", fast[f"stage_{k}"], "ms/sim s", "", doc))
    rows.append(Row("lockstep", "  lockstep misses", fast["lockstep_misses"], "", "== 0", ""))
    return rows


def set_rt_priority(pids: Sequence[int], priority: int) -> str:
    """SCHED_FIFO at ``priority`` (1..99) for the main threads of ``pids``; '' or why it failed.

    Opt-in (hil bench --rt-priority): on a shared machine the loops otherwise wait for a CPU behind other
    work, which is what the real-time figures then measure. Both loops block in select(), so they never
    hold a CPU longer than one step's work."""
    try:
        for pid in pids:
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        return f"no real-time priority ({e}); figures include waiting for a CPU"
    return ""


def run_realtime(
    vehicle: str = "bluerov2-heavy", minutes: float = 10.0, rt_priority: int = 0, perf_sched: bool = False
) -> dict:
    """Two processes in real time (50 Hz control) flying the depth step for ``minutes``; with
    ``perf_sched`` the kernel's scheduler trace is recorded beside them (hil.devtools.sched_trace)."""
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as d, claim_bus() as bus:
        tmp = Path(d)
        stats = tmp / "sim.json"
        warm = min(10.0, minutes * 60.0 / 4)
        sim_args = ["--stats-file", str(stats), "--stats-warmup", f"{warm:g}"]
        st = _stack(False, vehicle, tmp, sim_args, [], bus.spec)
        st.start()
        prio_note = ""
        probe_out = tmp / "probe.json"
        probe = None
        try:
            if rt_priority:
                prio_note = set_rt_priority([st.sim.pid, st.autopilot.pid], rt_priority)
            why = gcs_start_mission(st.config.gcs_ports[0], depth_step_mission())
            if why:
                raise RuntimeError(f"realtime bench: {why}")
            # the machine's floor over the same minutes, at the same priority (hil.devtools.sched_probe)
            probe = subprocess.Popen(
                [
                    *(sys.executable, "-m", "hil.devtools.sched_probe", "--seconds", f"{minutes * 60.0:g}"),
                    *("--priority", str(rt_priority), "--out", str(probe_out)),
                ]
            )
            perf = sched_trace.start_recording(tmp / "perf.data", minutes * 60.0) if perf_sched else None
            time.sleep(minutes * 60.0)
            if perf is not None:
                perf.wait(60.0)
        finally:
            if probe is not None:
                try:
                    probe.wait(10.0)
                except subprocess.TimeoutExpired:
                    probe.kill()
                    probe.wait()
            st.stop()
        ap = parse_timing_line(st.autopilot.output()) or {}
        sim = json.loads(stats.read_text()) if stats.exists() else {}
        floor = json.loads(probe_out.read_text()) if probe_out.exists() else {}
        trace = None
        if perf_sched:
            trace = sched_trace.summarize_recording(
                tmp / "perf.data", probe.pid if probe is not None else -1, ap.get("overrun_spans", [])
            )
    return {"sim": sim, "ap": ap, "prio_note": prio_note, "floor": floor, "trace": trace}


def bench_realtime(
    quick: bool,
    repeats: int,
    vehicle: str,
    minutes: float | None,
    rt_priority: int = 0,
    perf_sched: bool = False,
) -> list[Row]:
    mins = minutes if minutes is not None else (0.5 if quick else 10.0)
    r = run_realtime(vehicle, mins, rt_priority, perf_sched)
    sim, ap = r["sim"], r["ap"]
    fl = r.get("floor", {})
    note = f"{mins:g} min, 50 Hz control, 250 Hz IMU"
    note += f", SCHED_FIFO {rt_priority}" if rt_priority and not r["prio_note"] else ""
    note += f"; {r['prio_note']}" if r["prio_note"] else ""
    return [
        *_autopilot_rt_rows(ap, note),
        *_sim_rt_rows(sim),
        *_machine_rt_rows(fl),
        *steal_rows(fl.get("steal", {}), ap.get("overrun_spans")),
        *trace_rows(r.get("trace")),
    ]


def _late_row(who: str, stats: dict) -> Row:
    """The kernel signatures a process took on after READY (common.kernel_census): each a stall in its
    loop."""
    late = stats.get("late_kernels")
    names = "; ".join(k.partition("(")[0].rsplit(".", 1)[-1] for k in late or [])
    return Row("realtime", f"{who} kernels taken on after READY", math.nan if late is None else len(late), "",
               "== 0", names)  # fmt: skip


def _autopilot_rt_rows(ap: dict, note: str) -> list[Row]:
    """The autopilot's deadlines, tick lateness, period error and where its tick time goes."""
    nan = math.nan
    al = ap.get("lateness_ms", {})
    ai = ap.get("interval_dev_ms", {})
    return [
        Row("realtime", "autopilot missed deadlines", ap.get("overruns", nan), "", "== 0", note),
        _late_row("autopilot", ap),
        Row(
            "realtime",
            "autopilot tick lateness p50",
            al.get("p50", nan),
            "ms",
            "",
            f"{ap.get('ticks', 0)} ticks",
        ),
        Row("realtime", "autopilot tick lateness p99", al.get("p99", nan), "ms", "<= 1", ""),
        Row("realtime", "autopilot tick lateness max", al.get("max", nan), "ms", "", ""),
        Row(
            "realtime",
            "autopilot period error p99",
            ai.get("p99", nan),
            "ms",
            "<= 1",
            "|tick interval - 20 ms|",
        ),
        Row(
            "realtime",
            "  control step p99 / max",
            ap.get("control_ms", {}).get("p99", nan),
            "ms",
            "",
            f"max {ap.get('control_ms', {}).get('max', nan):.2f} ms: tick -> RawCommand + HIL sent",
        ),
        Row(
            "realtime",
            "  GCS+CAN service p99 / max",
            ap.get("service_ms", {}).get("p99", nan),
            "ms",
            "",
            f"max {ap.get('service_ms', {}).get('max', nan):.2f} ms per servicing",
        ),
    ]


def _sim_rt_rows(sim: dict) -> list[Row]:
    """The simulator's step deadlines and work, and the sensor -> command latency it measured."""
    nan = math.nan
    lat = sim.get("latency_ms", {})
    sl = sim.get("step_lateness_ms", {})
    return [
        Row("realtime", "sim missed deadlines", sl.get("missed", nan), "", "== 0", "4 ms steps"),
        _late_row("sim", sim),
        Row("realtime", "sim step lateness p99", sl.get("p99", nan), "ms", "<= 1", ""),
        Row("realtime", "sim step lateness max", sl.get("max", nan), "ms", "", ""),
        Row(
            "realtime",
            "  sim step work p99",
            sl.get("work_p99", nan),
            "ms",
            "",
            f"max {sl.get('work_max', nan):.2f} ms: sense, send, CAN, physics, telemetry",
        ),
        Row(
            "realtime",
            "sensor->command latency p50",
            lat.get("p50", nan),
            "ms",
            "",
            f"{lat.get('n', 0)} pairs",
        ),
        Row(
            "realtime",
            "sensor->command latency p99",
            lat.get("p99", nan),
            "ms",
            "<= 5",
            "HIL_SENSOR -> RawCommand",
        ),
    ]


def _machine_rt_rows(fl: dict) -> list[Row]:
    """The machine's floor: how late an idle sleeper at the same priority wakes (hil.devtools.sched_probe)."""
    nan = math.nan
    return [
        Row(
            "realtime",
            "machine: idle sleeper late > 4 ms",
            fl.get("late_4ms", nan),
            "",
            "",
            f"of {fl.get('sleeps', 0)} 1 ms sleeps (hil.devtools.sched_probe, same priority): "
            "the loops' floor",
        ),
        Row(
            "realtime",
            "machine: idle sleeper oversleep max",
            fl.get("oversleep_ms", {}).get("max", nan),
            "ms",
            "",
            f"p99 {fl.get('oversleep_ms', {}).get('p99', nan):.3f} ms",
        ),
    ]


def trace_rows(trace: dict | None) -> list[Row]:
    """The perf sched figures (hil.devtools.sched_trace.frozen_summary), when --perf-sched asked for them."""
    if trace is None:
        return []
    if not trace.get("available"):
        return [Row("realtime", "machine: VM pauses (perf sched)", math.nan, "", "", trace.get("why", ""))]
    return [
        Row(
            "realtime",
            "machine: VM pauses (perf sched)",
            trace["frozen"],
            "",
            "",
            f"idle probe 'running' > 4 ms, of {trace['slices']} slices; "
            f"longest {trace['frozen_max_ms']:.1f} ms",
        ),
        Row(
            "realtime",
            "autopilot missed deadlines in VM pauses",
            trace["misses_in_frozen"],
            "",
            "",
            f"of {trace['misses']}: the tick's lateness overlaps such a pause",
        ),
    ]


def steal_rows(steal: dict, ap_spans: list | None = None) -> list[Row]:
    """The probe's steal-time figures (hil.devtools.sched_probe.StealWindows): were its late wake-ups the
    hypervisor's?"""
    if not steal.get("available"):
        why = "no steal counters here (/proc/stat)"
        return [Row("realtime", "machine: steal time", math.nan, "", "", why)]
    w = steal.get("window_s", 0.1)
    return [
        Row("realtime", "machine: steal time", steal["steal_ms"], "ms", "", "hypervisor, both vCPUs"),
        Row(
            "realtime",
            "machine: late > 4 ms with steal",
            steal["late_4ms_with_steal"],
            "",
            "",
            f"of {steal['late_4ms']}; base rate: {100 * steal['windows_with_steal_fraction']:.1f} % of "
            f"{steal['windows']} windows of {w * 1e3:g}+{w * 1e3:g} ms have steal",
        ),
    ] + (
        []
        if ap_spans is None or "window_spans" not in steal
        else [
            Row(
                "realtime",
                "autopilot missed deadlines with steal",
                spans_with_steal(ap_spans, steal["window_spans"], w),
                "",
                "",
                f"of {len(ap_spans)}: the tick's lateness overlaps a probe window with steal",
            ),
            Row(
                "realtime",
                "autopilot missed deadlines, probe late too",
                spans_overlapping(ap_spans, steal.get("late_spans", [])),
                "",
                "",
                f"of {len(ap_spans)}: the idle probe was > 4 ms late during the tick's lateness too",
            ),
        ]
    )


# --------------------------------------------------------------------------------------------- peer
# Our figures set beside the peer's: (bench, figure) of our row -> the ratio row's name.
PEER_RATIOS = (
    ("lockstep", "two processes (sim s/wall s)", "two processes, control grid"),
    ("lockstep", "two processes, every step", "two processes, every IMU tick"),
    ("inprocess", "sim s per wall s", "in process, bench loop"),
    ("inprocess", "scenario bluerov2-square (runner)", "in process, scenario runner"),
)


class PeerRuns:
    """The peer's measurements (hil.run.ardusub_speed), one after each of our runs, and its table rows.

    Each measurement is ArduSub SITL on its own physics, then ArduSub SITL flying our physics (json_physics's
    JSON face) right after it, so the pair's speed is set beside ArduSub's own top speed of the same
    minutes (the issue's target: the pair at half or more of it)."""

    def __init__(
        self,
        binary: Path,
        wall_s: float,
        measure: Callable[..., dict] = measure_ardusub,
        measure_pair: Callable[..., dict] | None = measure_ardusub_pair,
    ) -> None:
        self.binary, self.wall_s, self._measure, self._measure_pair = binary, wall_s, measure, measure_pair
        self.runs: list[dict] = []
        self.pairs: list[dict] = []

    def measure_once(self) -> None:
        print(f"hil bench: peer ArduSub SITL for {self.wall_s:g} wall s ...", file=sys.stderr, flush=True)
        self.runs.append(self._measure(self.binary, wall_s=self.wall_s))
        if self._measure_pair is not None:
            print(f"hil bench: ArduSub SITL on json_physics for {self.wall_s:g} wall s ...", file=sys.stderr,
                  flush=True)  # fmt: skip
            self.pairs.append(self._measure_pair(self.binary, wall_s=self.wall_s))

    def rows(self, ours: Sequence[Row]) -> list[Row]:
        """The peer's median speed and CPU, then each of our speed figures over it (> 1: ours is faster)."""
        speeds = [r["real_time_factor"] for r in self.runs]
        x = statistics.median(speeds)
        cpu = statistics.median(r["cpu_ms_per_sim_s"] for r in self.runs)
        each = ", ".join(fmt_value(v) for v in speeds)
        rows = [
            Row("peer", "ArduSub SITL top speed", x, "x", "", f"own physics, streams quiet; runs {each}"),
            Row("peer", "  ArduSub CPU", cpu, "ms/sim s", "", f"median of {len(self.runs)}"),
        ]
        rows += self.pair_rows()
        by_name = {(r.bench, r.figure): r.value for r in ours}
        for bench, figure, name in PEER_RATIOS:
            if (bench, figure) in by_name:
                rows.append(Row("peer", f"ours / ArduSub: {name}", by_name[bench, figure] / x, "x", "", ""))
        # sim s per CPU s, ours over its: what a shared machine's load disturbs least (wall speed is what
        # CPU the others leave; CPU time per sim s is the work)
        peer_per_cpu = 1e3 / cpu if cpu > 0 else math.nan
        two = [by_name.get(("lockstep", f"  {p} CPU")) for p in ("simulator", "autopilot")]
        if None not in two and sum(two) > 0:
            rows.append(Row("peer", "ours / ArduSub per CPU s: two processes", 1e3 / sum(two) / peer_per_cpu,
                            "x", "", "sim s per CPU s of both processes over ArduSub's"))  # fmt: skip
        if ("inprocess", "sim s per CPU s") in by_name:
            per_cpu = by_name["inprocess", "sim s per CPU s"]
            rows.append(
                Row("peer", "ours / ArduSub per CPU s: in process", per_cpu / peer_per_cpu, "x", "", "")
            )
        return rows

    def pair_rows(self) -> list[Row]:
        """ArduSub on json_physics: its speed, both processes' CPU, and its speed over ArduSub's own top speed
        of
        the same round (median of the rounds' ratios; target 0.5, issue 21)."""
        if not self.pairs:
            return []
        speeds = [r["real_time_factor"] for r in self.pairs]
        each = ", ".join(fmt_value(v) for v in speeds)
        rate = self.pairs[-1].get("frame_rate_hz", math.nan)
        ratios = [p["real_time_factor"] / r["real_time_factor"] for p, r in zip(self.pairs, self.runs)]
        sim_cpu = statistics.median(r["sim_cpu_ms_per_sim_s"] for r in self.pairs)
        sub_cpu = statistics.median(r["cpu_ms_per_sim_s"] for r in self.pairs)
        n = f"median of {len(self.pairs)}"
        own_cpu = statistics.median(r["cpu_ms_per_sim_s"] for r in self.runs)
        return [
            Row("peer", "ArduSub SITL on our physics (JSON face)", statistics.median(speeds), "x", "",
                f"json_physics, {fmt_value(rate)} Hz frames, lockstep; runs {each}"),
            Row("peer", "  json_physics CPU", sim_cpu, "ms/sim s", "", n),
            Row("peer", "  ArduSub CPU on our physics", sub_cpu, "ms/sim s", "", n),
            Row("peer", "on our physics / ArduSub top speed", statistics.median(ratios), "x", ">= 0.5",
                "median of each round's pair over its own-physics run"),
            Row("peer", "on our physics / ArduSub per CPU s", own_cpu / (sim_cpu + sub_cpu), "x", "",
                "sim s per CPU s of json_physics + ArduSub over ArduSub's own"),
        ]  # fmt: skip


# --------------------------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil bench", description=__doc__.split("\n")[0])
    ap.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(BENCHES)}")
    ap.add_argument("--skip", default="", help="comma-separated benchmarks to leave out")
    ap.add_argument("--quick", action="store_true", help="shorten every benchmark (about a minute in all)")
    ap.add_argument(
        "--minutes", type=float, default=None, help="real-time run length (default 10, quick 0.5)"
    )
    ap.add_argument("--repeats", type=int, default=None, help="repeats for medians (default 3, quick 1)")
    ap.add_argument("--vehicle", default="bluerov2-heavy", help="vehicle name (default bluerov2-heavy)")
    ap.add_argument("--lockstep-every", type=int, default=5, help="sim --lockstep-every for the fast run (5)")
    ap.add_argument(
        "--lockstep-cpu",
        choices=("one", "any"),
        default="one",
        help="lockstep: both processes on the least busy CPU (one, as hil up --lockstep) or anywhere (any)",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="real-time run: SCHED_FIFO priority 1..99 for both processes (needs root or CAP_SYS_NICE; "
        "default 0 = normal scheduling)",
    )
    ap.add_argument(
        "--perf-sched",
        action="store_true",
        help="realtime: record the kernel's scheduler trace beside the run (needs perf and root)",
    )
    ap.add_argument("--sweep-runs", type=int, default=None,
                    help="sweep: runs of the end-to-end sweep (default 200, quick 40)")  # fmt: skip
    ap.add_argument(
        "--peer",
        choices=PEERS,
        default=None,
        help="also measure a peer's top speed, alternated with our lockstep and in-process runs, and print "
        "our figures' ratios to it (ardusub: ArduSub SITL with its own physics; binary from --ardusub or "
        "$ARDUSUB_BIN)",
    )
    ap.add_argument("--ardusub", default=None, help="--peer ardusub: the ArduSub SITL binary")
    ap.add_argument(
        "--peer-seconds", type=float, default=None, help="wall s of each peer measurement (30, quick 10)"
    )
    ap.add_argument("--json", default=None, help="also write the rows as JSON to FILE")
    return ap


def _names(text: str | None) -> list[str]:
    names = [n.strip() for n in (text or "").split(",") if n.strip()]
    bad = [n for n in names if n not in BENCHES]
    if bad:
        raise ValueError(f"unknown benchmark {', '.join(bad)}; known: {', '.join(BENCHES)}")
    return names


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        only = _names(args.only) or list(BENCHES)
        skip = set(_names(args.skip))
    except ValueError as e:
        print(f"hil bench: {e}", file=sys.stderr)
        return 2
    if args.minutes is not None and not args.minutes > 0:
        print("hil bench: --minutes must be > 0", file=sys.stderr)
        return 2
    if not 0 <= args.rt_priority <= 99:
        print("hil bench: --rt-priority must be 0..99", file=sys.stderr)
        return 2
    if args.lockstep_every < 1:
        print("hil bench: --lockstep-every must be >= 1", file=sys.stderr)
        return 2
    repeats = args.repeats or (1 if args.quick else 3)
    peer = None
    if args.peer:
        try:
            peer = PeerRuns(find_ardusub(args.ardusub), args.peer_seconds or (10.0 if args.quick else 30.0))
        except ArduSubError as e:
            print(f"hil bench: {e}", file=sys.stderr)
            return 2
    between = peer.measure_once if peer is not None else None
    runners: dict[str, Callable[[], list[Row]]] = {
        "physics": lambda: bench_physics(args.quick, repeats, args.vehicle),
        "esc": lambda: bench_esc(args.quick, repeats, args.vehicle),
        "inprocess": lambda: bench_inprocess(args.quick, repeats, args.vehicle, between),
        "lockstep": lambda: bench_lockstep(
            args.quick, repeats, args.vehicle, args.lockstep_every, between, args.lockstep_cpu == "one"
        ),
        "realtime": lambda: bench_realtime(
            args.quick, repeats, args.vehicle, args.minutes, args.rt_priority, args.perf_sched
        ),
        "sweep": lambda: [Row("sweep", *f) for f in sweep_figures(args.quick, args.sweep_runs)],
        "sweep-hil": lambda: [Row("sweep-hil", *f) for f in sweep_hil_figures(args.quick)],
    }
    rows: list[Row] = []
    failed = 0
    for name in BENCHES:
        if name not in only or name in skip:
            continue
        print(f"hil bench: running {name} ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        try:
            rows += runners[name]()
        except Exception as e:  # one failing benchmark must not hide the others' figures
            failed += 1
            rows.append(Row(name, "FAILED", math.nan, "", "", f"{type(e).__name__}: {str(e)[:90]}"))
        print(f"hil bench: {name} done in {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    if peer is not None:
        try:
            while len(peer.runs) < repeats:  # neither lockstep nor inprocess ran: the peer alone
                peer.measure_once()
            rows += peer.rows(rows)
        except Exception as e:
            failed += 1
            rows.append(Row("peer", "FAILED", math.nan, "", "", f"{type(e).__name__}: {str(e)[:90]}"))
    print(format_table(rows))
    if args.json:
        Path(args.json).write_text(
            json.dumps([{**r.__dict__, "ok": r.ok} for r in rows], indent=1, allow_nan=True), encoding="utf-8"
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
