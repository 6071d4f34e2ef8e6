"""The HIL path of a scenario run: two processes on hil.run.stack.Stack (lockstep, MAVLink HIL link + mcast:
CAN), the runner acting as the GCS over MAVLink.

Sequence: start hil.run.scenario_sim (the scenario's simulator: events, warm-up, seeds) and the autopilot
process (controller + gains from a parameter file) -> wait until the simulator holds at the start tick ->
upload the mission (MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK), arm
(MAV_CMD_COMPONENT_ARM_DISARM) and MAV_CMD_MISSION_START -> SIGUSR1 to the simulator, which starts at the same
sim time as the in-process path -> wait for its DONE -> stop the stack. The simulator waits for the autopilot
on control ticks only (SimulatorLoop lockstep_every = IMU rate / control rate, when available), which keeps
the run deterministic and cuts the TCP round trips five-fold. Everything the autopilot sends to the GCS is
written to telemetry.tlog (wall-clock timestamps). Truth, commands and forces come from the simulator's
record; the metric reference is the mission guidance replayed on the truth
(hil.run.gcs_side.replay_mission_reference), as for the in-process path, from the estimate the autopilot
reported (ATTITUDE, LOCAL_POSITION_NED) while the simulator held at the start tick.

Reference paths (seed 002/003) go over MAVLink as OFFBOARD set-points (autopilot.guidance.offboard): the
parameter file sets OFB_STAMPED = 1, the runner streams hil.run.gcs_side.SetpointStream (one
SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET per control step, time_boot_ms = the sim time it applies
at) SETPOINT_AHEAD_S ahead of the simulator's clock (its status lines and the autopilot's time_boot_ms), arms
and switches to OFFBOARD (MAV_CMD_DO_SET_MODE, PX4 main mode 6) instead of uploading a mission. The
autopilot's exit line `autopilot: offboard {...}` lands in RunResult.info["offboard"]: late = 0 means every
set-point was there before its step (the run is then the in-process run, message for message).
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np

from autopilot.control.registry import make_controller
from bridge.can.mcast import claim_bus
from hil.analysis.tlog import TlogWriter
from hil.run.gcs_side import SetpointStream, mission_items, replay_mission_reference, water_density
from hil.run.result import Progress, RunResult
from hil.run.stack import Stack, StackConfig
from hil.scenarios.model import Scenario
from vehicle_sim.sensors.suite import RateGate, SensorConfig
from vehicles.model import load_vehicle

GCS_SYSID = 255
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
PX4_MAIN_OFFBOARD = 6
SETPOINT_AHEAD_S = 8.0  # sim s of set-points streamed ahead of the simulator's clock
SETPOINT_BURST = 100  # at most this many messages per receive pass (the autopilot drains its socket)


class _ScenarioStackConfig(StackConfig):
    """StackConfig whose simulator is hil.run.scenario_sim running the scenario file."""

    scenario_file: str = ""
    record: str = ""

    def sim_argv(self) -> list[str]:
        return [
            sys.executable, "-m", "hil.run.scenario_sim", self.scenario_file, "--hil", f"tcp:{self.hil_port}",
            "--bus", self.bus, "--record", self.record, "--status-every", "1.0",
        ]  # fmt: skip


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_LATEST: dict[str, object] = {}  # newest message per type seen by _wait_msg (the estimate before the start)


def _wait_msg(conn, tlog: TlogWriter, types: set[str], timeout: float, pred=None):
    """Receive (logging everything) until a message of `types` (and pred) arrives; TimeoutError otherwise."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is None:
            continue
        tlog.write(m.get_msgbuf(), int(time.time() * 1e6))
        _LATEST[m.get_type()] = m
        if m.get_type() in types and (pred is None or pred(m)):
            return m
    raise TimeoutError(f"no {'/'.join(sorted(types))} from the autopilot in {timeout} s")


def _upload_mission(conn, tlog: TlogWriter, items) -> None:
    mav = conn.mav
    mav.mission_count_send(1, 1, len(items), 0)
    sent: set[int] = set()
    while True:
        m = _wait_msg(conn, tlog, {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}, 10.0)
        if m.get_type() == "MISSION_ACK":
            if m.type != 0:
                raise RuntimeError(f"mission upload refused (MAV_MISSION_RESULT {m.type})")
            if len(sent) < len(items):
                continue
            return
        it = items[m.seq]
        mav.mission_item_int_send(
            1, 1, it.seq, it.frame, it.command, int(it.seq == 0), it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
        )  # fmt: skip
        sent.add(m.seq)


def _send_setpoints(
    conn, tlog: TlogWriter, stream: SetpointStream, until_s: float, pace: bool = False
) -> None:
    """Stream the set-points stamped up to until_s (sim s). At most SETPOINT_BURST messages per call, or,
    with pace, all of them in chunks of SETPOINT_BURST with 10 ms of receiving in between (the initial fill:
    the autopilot drains its GCS socket every few ms, a burst of thousands would overflow it)."""
    sent = 0
    for _stamp, msgs in stream.until(until_s):
        for msg in msgs:
            conn.mav.send(msg)
        sent += len(msgs)
        if sent >= SETPOINT_BURST:
            if not pace:
                return
            sent = 0
            t_end = time.monotonic() + 0.01
            while time.monotonic() < t_end:
                m = conn.recv_match(blocking=True, timeout=0.005)
                if m is not None:
                    tlog.write(m.get_msgbuf(), int(time.time() * 1e6))


def _command(conn, tlog: TlogWriter, cmd: int, *params: float) -> None:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = _wait_msg(conn, tlog, {"COMMAND_ACK"}, 10.0, lambda m: m.command == cmd)
    if ack.result != 0:
        raise RuntimeError(f"command {cmd} refused by the autopilot (MAV_RESULT {ack.result})")


def _h_param(sc: Scenario) -> str | None:
    """The name of the controller's sample-time parameter (DT_H, L1_H, ...), None if it has none."""

    ctl = make_controller(sc.controller.name, load_vehicle(sc.vehicle))
    return next((p.name for p in ctl.params() if p.name.endswith("_H")), None)


def _control_every(sc: Scenario) -> int:
    """IMU ticks per control step of the scenario (hil.run.scenario_sim waits on these), 1 when the control
    period is no whole number of IMU periods."""

    vehicle = load_vehicle(sc.vehicle)
    cfg, _ignored = SensorConfig.from_dict(vehicle.sensors, rho_kg_m3=vehicle.rho_kg_m3, g=vehicle.g)
    imu_us = RateGate(cfg.imu.rate_hz).period_us
    ctrl_us = round(1e6 / sc.loop_rate_hz)
    return ctrl_us // imu_us if imu_us > 0 and ctrl_us % imu_us == 0 else 1


def _write_inputs(sc: Scenario, out: Path) -> tuple[Path, Path]:
    """The two files the processes read from the run folder: scenario.toml (the simulator) and
    autopilot.params.json (the controller's gains, OFB_STAMPED for a reference path, its sample time,
    WATER_RHO)."""
    extra: dict[str, float] = {}
    if sc.mission is None:
        extra["OFB_STAMPED"] = 1.0  # the set-points below apply at their time_boot_ms (= sim time)
    if sc.controller.h is not None:
        h_param = _h_param(sc)
        if h_param is None:
            print("hil scenario: note: the controller has no sample-time parameter; HIL uses its default")
        else:
            extra[h_param] = float(sc.controller.h)
    out.mkdir(parents=True, exist_ok=True)
    scen_file = out / "scenario.toml"
    if sc.text:
        # the simulator process reads this copy: a vehicle given relative to the scenario's folder must
        # become the absolute path load_scenario resolved (sc.vehicle)
        line = f"vehicle = {json.dumps(sc.vehicle)}"
        text = re.sub(r'(?m)^vehicle\s*=\s*"[^"]*"', lambda _m: line, sc.text, count=1)
        scen_file.write_text(text)
    else:
        raise ValueError(f"scenario {sc.name}: no file text to hand to the simulator process")
    params = out / "autopilot.params.json"
    params.write_text(json.dumps({**sc.controller.gains, **extra, "WATER_RHO": water_density(sc)}))
    return scen_file, params


def _stack_config(
    sc: Scenario, out: Path, scen_file: Path, params: Path, bus: str, hil_port: int | None, gport: int
) -> _ScenarioStackConfig:
    cfg = _ScenarioStackConfig(
        vehicle=sc.autopilot_vehicle or sc.vehicle,  # the autopilot's (the simulator reads the scenario file)
        controller=sc.controller.name,
        hil_port=hil_port or _free_port(socket.SOCK_STREAM),
        gcs_ports=[gport],
        bus=bus,
        lockstep=True,
        seed=sc.seed,
        rate_hz=sc.loop_rate_hz,
        param_file=str(params),
    )
    # the autopilot answers control ticks only, the ticks the simulator waits on (hil.run.scenario_sim
    # --lockstep-every 0): no answer goes unread
    cfg.lockstep_every = _control_every(sc)
    cfg.scenario_file = str(scen_file)
    cfg.record = str(out / "sim_record.npz")
    return cfg


def _prepare_and_start(conn, tlog, stack: Stack, sc: Scenario) -> tuple[SetpointStream | None, np.ndarray]:
    """As the GCS, while the simulator holds: upload the mission (or stream the first set-points), take the
    estimate reported while holding, arm, start (MISSION_START, or OFFBOARD), release the simulator.
    Returns the set-point stream (None for a mission) and the estimate at the start."""
    _wait_msg(conn, tlog, {"HEARTBEAT"}, 30.0)
    hold_line = stack.sim.wait_for("WAITING start", timeout=60.0)
    _LATEST.clear()
    stream = None
    if sc.mission is not None:
        _upload_mission(conn, tlog, mission_items(sc))
    else:
        start_us = round(float(re.search(r"t=([0-9.]+)", hold_line).group(1)) * 1e6)
        stream = SetpointStream(sc.reference, start_us, round(1e6 / sc.loop_rate_hz), sc.duration_s)
        _send_setpoints(conn, tlog, stream, start_us * 1e-6 + SETPOINT_AHEAD_S, pace=True)
    # drain what was queued before the hold, then take the estimate reported while holding
    t_hold = time.monotonic() + 0.5
    while time.monotonic() < t_hold:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            tlog.write(m.get_msgbuf(), int(time.time() * 1e6))
    _LATEST.clear()
    _wait_msg(conn, tlog, {"LOCAL_POSITION_NED"}, 10.0)
    _wait_msg(conn, tlog, {"ATTITUDE"}, 10.0)
    lp, att = _LATEST["LOCAL_POSITION_NED"], _LATEST["ATTITUDE"]
    eta_start = np.array([lp.x, lp.y, lp.z, att.roll, att.pitch, att.yaw], dtype=float)
    _command(conn, tlog, MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    if stream is None:
        _command(conn, tlog, MAV_CMD_MISSION_START, 0.0, 0.0)
    else:  # OFFBOARD (PX4 custom main mode 6): the streamed set-points become the reference
        _command(conn, tlog, MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)
    stack.sim.signal(signal.SIGUSR1)
    return stream, eta_start


def _follow(conn, tlog, stack: Stack, sc: Scenario, stream: SetpointStream | None, bar: Progress) -> None:
    """Log the telemetry, draw the progress from the simulator's status lines and keep the set-points ahead
    of sim time until the simulator says DONE (TimeoutError when it does not in time)."""
    deadline = time.monotonic() + max(120.0, sc.duration_s * 2.0)
    seen = 0
    sim_t = -math.inf
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05 if stream is None else 0.005)
        if m is not None:
            tlog.write(m.get_msgbuf(), int(time.time() * 1e6))
            ms = getattr(m, "time_boot_ms", None)  # the autopilot's clock: sim time in lockstep
            if ms is not None and m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                sim_t = max(sim_t, ms * 1e-3)
        lines = list(stack.sim.lines)
        for line in lines[seen:]:
            if line.startswith("status t="):
                try:
                    st = float(line.split()[1][2:-1])
                    sim_t = max(sim_t, st)
                    bar.update(st - sc.warmup_s)
                except ValueError:
                    pass
        seen = len(lines)
        if stream is not None and not stream.done:
            _send_setpoints(conn, tlog, stream, max(sim_t, stream.stamp_s(0)) + SETPOINT_AHEAD_S)
        if any("DONE" in ln for ln in lines[-3:]) or not stack.sim.alive():
            break
    else:
        raise TimeoutError(f"the HIL run of {sc.name} did not finish in time")
    stack.sim.wait_for("DONE", timeout=10.0)


def _result(sc: Scenario, out: Path, eta_start: np.ndarray, info: dict, wall_run: float) -> RunResult:
    """The RunResult from the simulator's record (truth, commands, forces, events) and the autopilot's log
    (its offboard counters); the estimate and tau are not on the wire (NaN)."""
    rec = np.load(out / "sim_record.npz")
    t = rec["t"]
    start_s = float(rec["start_s"])
    eta_ref, eta_ref_dot = replay_mission_reference(sc, t, rec["eta"], start_s, eta_start)
    n = len(t)
    nan6 = np.full((n, 6), np.nan)
    arrays = {
        "t": t,
        "eta": rec["eta"],
        "nu": rec["nu"],
        "eta_est": nan6.copy(),
        "nu_est": nan6.copy(),
        "eta_ref": eta_ref,
        "eta_ref_dot": eta_ref_dot,
        "tau": nan6.copy(),
        "commands": rec["commands"],
        "forces": rec["forces"],
        "scale": np.full(n, math.nan),
    }
    events = [(float(a), str(b)) for a, b in zip(rec["event_t"], rec["event_name"])]
    info = {**info, "warmup_s": start_s}
    ap_log = (out / "autopilot.log").read_text() if (out / "autopilot.log").exists() else ""
    found = re.findall(r"autopilot: offboard (\{.*\})", ap_log)
    if found:
        info["offboard"] = json.loads(
            found[-1]
        )  # received / applied / late / bad ... (autopilot.guidance.offboard)
    return RunResult(arrays, events, "hil", wall_run, sc.duration_s, info)


def run_hil(
    sc: Scenario,
    out_dir,
    bus: str | None = None,
    progress: bool = True,
    hil_port: int | None = None,
    gcs_port: int | None = None,
) -> RunResult:
    """Run the scenario over the two-process stack; see the module docstring. Ports (loopback) and the CAN
    bus default to free ones."""
    from pymavlink import mavutil  # lazy, third-party: loaded only by a run over the HIL path

    out = Path(out_dir)
    scen_file, params = _write_inputs(sc, out)
    gport = gcs_port or _free_port(socket.SOCK_DGRAM)
    with contextlib.ExitStack() as held:
        if bus is None:  # a bus of this run alone (bridge.can.mcast.BusClaim), held until it is stopped
            bus = held.enter_context(claim_bus()).spec
        cfg = _stack_config(sc, out, scen_file, params, bus, hil_port, gport)
        conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{gport}", source_system=GCS_SYSID, dialect="common"
        )
        tlog = TlogWriter(out / "telemetry.tlog")
        stack = Stack(cfg)
        bar = Progress(sc.duration_s, f"{sc.name} (hil) ", enabled=progress)
        wall0 = time.perf_counter()
        try:
            stack.start(timeout=90.0)
            stream, eta_start = _prepare_and_start(conn, tlog, stack, sc)
            wall_go = time.perf_counter()
            _follow(conn, tlog, stack, sc, stream, bar)
            wall_run = time.perf_counter() - wall_go
        finally:
            stack.stop()
            tlog.close()
            conn.close()
            for proc, name in ((stack.sim, "sim.log"), (stack.autopilot, "autopilot.log")):
                if proc is not None:
                    (out / name).write_text(proc.output() + "\n")
    wall = time.perf_counter() - wall0
    bar.update(sc.duration_s, force=True)
    bar.done()
    # speed of the lockstep run itself (start signal to DONE), like the in-process figure (no set-up)
    return _result(sc, out, eta_start, {"bus": cfg.bus, "total_wall_s": wall}, wall_run)
