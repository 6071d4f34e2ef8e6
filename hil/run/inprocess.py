"""The in-process scenario runner: the lockstep loop with no transport.

``run_inprocess``: ScenarioSimCore (hil.run.sim_side) and AutopilotCore in one loop, in the order the
lockstep HIL link imposes (docs/architecture.md): each IMU tick the simulator samples the due sensors, the
autopilot takes them as it would from ODOMETRY / HIL_GPS / HIL_SENSOR (float32 wire values, pressure in
hPa), runs a control step when one is due, and the thruster commands (int14-quantised like
esc.RawCommand) act during the next physics tick. At the start (after the warm-up) the runner arms the
vehicle and starts the mission -- what a GCS does over MAVLink on the HIL path (hil.run.hil_path). A
reference path goes in as the set-points a GCS streams in OFFBOARD (hil.run.gcs_side.SetpointStream:
SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET per control step, stamped with sim time, with the float32
values of their wire bytes: hil.run.gcs_side.wire_roundtrip), the same ones the HIL path sends.

It returns a hil.run.result.RunResult whose arrays are sampled at the control rate in scenario time (s after
the start): t, eta / nu (truth), eta_est / nu_est, eta_ref / eta_ref_dot, tau, commands, forces (N per
thruster), scale and the controller's telemetry() values (``tele_<name>``), as the HIL path's does.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit

from autopilot.commander import Commander
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.types import Mode
from bridge.dronecan import esc_wire
from bridge.mavlink import hil_contract
from bridge.mavlink.hil_contract import f32_on_wire, gps_on_wire, imu_on_wire, pressure_on_wire
from common.frames import quat_euler3, quat_unit4, unit_quat_to_euler
from common.geo import DEFAULT_ORIGIN, GeoOrigin
from hil.run.fused_inprocess import FusedImuTicks
from hil.run.gcs_side import (
    SetpointStream,
    mission_items,
    replay_mission_reference,
    water_density,
    wire_roundtrip,
)
from hil.run.result import Progress, RunResult
from hil.run.sim_side import build_sim_core
from hil.scenarios.model import Scenario
from vehicle_sim.physics.dynamics import RigidBodyPlant
from vehicles.model import load_vehicle


class _Recorder:
    """Collects one row per control step. ``add`` takes eta and nu; ``add_state`` the plant's 13-state x
    (p NED m, q scalar-first, nu body FRD) instead, turned into eta and nu by ``arrays()`` with the plant's
    own conversion (common.frames.unit_quat_to_euler: the numbers of Plant.eta(); all rows in one compiled
    call, states_eta, when every row is such), after the loop. A row keeps the step's arrays as they are
    (the autopilot hands out fresh ones each step; the reference's are copied) and becomes float columns in
    ``arrays()``."""

    _COLS = ("t", "eta", "nu", "eta_est", "nu_est", "eta_ref", "eta_ref_dot", "tau", "commands", "forces",
             "scale")  # fmt: skip

    def __init__(self, n_thr: int) -> None:
        self._rows: list[tuple] = []  # (t, eta or x, nu or None, eta_est, nu_est, eta_r, eta_r_dot, tau, ...)
        self.tele: dict[str, list[float]] = {}
        # the telemetry names of the last row, in order, when it filled every column (the usual row repeats
        # them: its values go straight to their columns); None: the next row takes the general path
        self._tele_keys: tuple | None = None
        self._tele_cols: list[list[float]] = []
        self.n = n_thr

    def add(self, t: float, eta, nu, out, forces, telemetry: dict[str, float]) -> None:
        self._add(t, np.asarray(eta, float), np.asarray(nu, float), out, forces, telemetry)

    def add_state(self, t: float, x: np.ndarray, out, forces, telemetry: dict[str, float]) -> None:
        """A row from the plant's state x (13, a copy the caller does not keep)."""
        self._add(t, x, None, out, forces, telemetry)

    def _add(self, t: float, eta, nu, out, forces, telemetry: dict[str, float]) -> None:
        ref = out.ref
        if ref is not None:
            r, rd = ref.eta_r.copy(), ref.eta_r_dot.copy()
        else:
            r = rd = _NAN6
        row = (t, eta, nu, out.eta, out.nu, r, rd, out.tau, out.commands, forces, float(out.scale))
        self._rows.append(row)
        keys = tuple(telemetry)
        if keys == self._tele_keys:  # the columns of the last row, in the same order
            for col, v in zip(self._tele_cols, telemetry.values()):
                col.append(float(v))
            return
        k = len(self._rows) - 1
        tele = self.tele
        for name, v in telemetry.items():
            col = tele.get(name)
            if col is None:  # a new column: NaN for the rows before it (built only then, not every row)
                col = tele[name] = [math.nan] * k
            col.append(float(v))
        if len(tele) != len(telemetry):  # a column this row did not fill
            for col in tele.values():
                if len(col) < k + 1:
                    col.append(math.nan)
        self._tele_keys = keys if len(tele) == len(telemetry) else None
        self._tele_cols = [tele[name] for name in keys]

    def arrays(self) -> dict[str, np.ndarray]:
        cols = list(zip(*self._rows)) if self._rows else [()] * len(self._COLS)
        states = None
        if cols[2] and all(n is None for n in cols[2]):  # add_state rows only: eta and nu of the states
            states = np.array(cols[1], dtype=float)
            eta = np.empty((states.shape[0], 6))
            states_eta(states, eta)
            cols[1], cols[2] = (), ()
        elif any(n is None for n in cols[2]):  # some add_state rows: eta and nu from the state x
            xs = cols[1]
            cols[1] = [x if n is not None else np.concatenate([x[0:3], unit_quat_to_euler(x[3:7])])
                       for x, n in zip(xs, cols[2])]  # fmt: skip
            cols[2] = [n if n is not None else x[7:13] for x, n in zip(xs, cols[2])]
        out = {k: np.array(v, dtype=float) for k, v in zip(self._COLS, cols)}
        if states is not None:
            out["eta"], out["nu"] = eta, states[:, 7:13].copy()
        for name, col in self.tele.items():
            out[f"tele_{name}"] = np.array(col, dtype=float)
        return out


@njit(cache=True, fastmath=False)
def states_eta(x, eta) -> None:
    """eta[i] = [p, ZYX Euler angles of the normalised q] of each plant state x[i] (13: p, q, nu): what
    common.frames.unit_quat_to_euler gives row by row (the same compiled quat_unit4 and quat_euler3), in
    one call for the recorder's rows."""
    for i in range(x.shape[0]):
        eta[i, 0], eta[i, 1], eta[i, 2] = x[i, 0], x[i, 1], x[i, 2]
        eta[i, 3], eta[i, 4], eta[i, 5] = quat_euler3(*quat_unit4(x[i, 3], x[i, 4], x[i, 5], x[i, 6]))


_NAN6 = np.full(6, np.nan)  # the reference row of a step without one (never changed: rows only read it)


def _f32v(a: np.ndarray) -> np.ndarray:
    """a (a float64 vector) through float32 (a HIL message field), as a fresh float64 array."""
    out = np.empty(a.shape[0])
    f32_on_wire(a, out)
    return out


def feed_frame(core, frame, origin: GeoOrigin) -> None:
    """Hand one sensor frame to AutopilotCore as autopilot.app does from the HIL messages (float32 wire
    values; pressure through hPa; GPS through degE7 / mm). A loop feeding every tick uses
    ``frame_feeder(core, origin)`` (the same, its lookups done once)."""
    frame_feeder(core, origin)(frame)


def frame_feeder(core, origin: GeoOrigin) -> Callable[[Any], None]:
    """feed(frame): feed_frame(core, frame, origin) with the autopilot's inputs looked up once. The
    simulator's samples are float64 vectors (vehicle_sim.sensors.suite). An IMU sample goes through float32
    in one compiled call (bridge.mavlink.hil_contract.imu_on_wire: what HIL_SENSOR does to it) into a fresh
    9-vector, handed on as three views (the
    estimator may keep them: nothing writes that vector again)."""
    on_imu, on_pressure, on_navfix, on_gps = core.on_imu, core.on_pressure, core.on_navfix, core.on_gps
    empty = np.empty

    def feed(frame) -> None:
        t = frame.t_us * 1e-6
        nf = frame.navfix
        if nf is not None:
            on_navfix(t, _f32v(nf.position_ned), _f32v(nf.velocity_body), _f32v(nf.q_wxyz))
        g = frame.gps
        if g is not None:
            lat, lon, alt = origin.to_geodetic(*[float(v) for v in g.position_ned])
            on_gps(t, *gps_on_wire(lat, lon, alt))
        imu = frame.imu
        if imu is not None:
            if imu.fresh:  # False: IMU dropout fault (no accel/gyro bits in HIL_SENSOR)
                w = empty(9)
                imu_on_wire(imu.accel, imu.gyro, imu.mag, w)
                on_imu(t, w[0:3], w[3:6], w[6:9] if imu.mag_fresh else None)
            p = frame.pressure
            if p is not None:
                on_pressure(t, pressure_on_wire(p.abs_pressure_pa))

    return feed


def build_autopilot(sc: Scenario):
    """AutopilotCore for the scenario: controller, gains, h, loop rate, water density (what the autopilot
    process gets from --controller, --rate and its parameter file); its model from [autopilot] vehicle when
    the scenario gives one (a model error), else from the simulated vehicle."""

    vehicle = load_vehicle(sc.autopilot_vehicle or sc.vehicle)
    cfg = CoreConfig(
        controller=sc.controller.name,
        loop_rate_hz=sc.loop_rate_hz,
        origin=DEFAULT_ORIGIN,
        water_density=water_density(sc),
    )
    core = AutopilotCore(vehicle, Commander(), cfg)
    for k, v in sc.controller.gains.items():
        core.controller.set_param(k, v)
    if sc.controller.h is not None:
        core.controller.h = sc.controller.h
    return core


def start_scenario(core, sc: Scenario, t_start: float) -> None:
    """Arm and start: the mission (MISSION mode) or the reference path (GUIDED, path guidance)."""

    cmd = core.commander
    if sc.mission is not None:
        cmd.replace_mission(mission_items(sc))
        cmd.arm(force=True)
        ok, why = cmd.start_mission(0)
        if not ok:
            raise RuntimeError(why)
    else:  # the reference arrives as stamped set-points (run_inprocess feeds them, as hil.run.hil_path does)
        core.offboard.stamped = True
        cmd.arm(force=True)
        cmd.set_mode(Mode.GUIDED)


def held_estimate(core) -> np.ndarray:
    """The autopilot's estimate (eta, 6) as its GCS face reports it while the HIL simulator holds before the
    start tick (LOCAL_POSITION_NED x y z and ATTITUDE roll pitch yaw, float32): the start point of the
    replayed metric reference on both paths."""
    eta, _ = core.estimator.estimate()
    return _f32v(eta)


class TruthFeedback:
    """In the place of the autopilot's estimator output: the plant's true eta (NED m, ZYX rad) and nu (body
    FRD m/s, rad/s) -- the full-state feedback the seeds' simulations assume. In-process runs only."""

    def __init__(self, estimator, plant) -> None:
        self._est, self._plant = estimator, plant

    def __getattr__(self, name):  # everything else (sensor inputs, status) goes to the real estimator
        return getattr(self._est, name)

    def estimate(self):
        return self._plant.eta().copy(), self._plant.nu().copy()


def run_inprocess(
    sc: Scenario,
    progress: bool = True,
    on_progress: Callable[[float], None] | None = None,
    feedback: str = "estimate",
    setup: Callable[[AutopilotCore], None] | None = None,
) -> RunResult:
    """Run the scenario in one process, lockstep, no transport. Deterministic: same scenario, same arrays.
    feedback: "estimate" (the autopilot's estimator, as on the HIL path) or "truth" (TruthFeedback: the
    controller sees the true state, as in the seeds' simulations). setup: called with the built core before
    the start, for a setting a GCS would make first (e.g. the heading mode of WP_YAW_MODE)."""
    # long: one tick loop with its lookups bound to locals once; split into per-tick calls it costs speed
    hil_contract.warm_up()
    esc_wire.warm_up()
    states_eta(np.zeros((0, 13)), np.empty((0, 6)))  # the recorder's, after the loop: loaded before it
    if feedback not in ("estimate", "truth"):
        raise ValueError(f"feedback must be 'estimate' or 'truth', got {feedback!r}")
    core = build_autopilot(sc)
    if setup is not None:
        setup(core)
    sim = build_sim_core(sc, core.period)
    if feedback == "truth":
        core.estimator = TruthFeedback(core.estimator, sim.plant)
    origin = core.config.origin
    rec = _Recorder(sim.n)
    end_us = sim.start_us + round(sc.duration_s * 1e6)
    bar = Progress(sc.duration_s, f"{sc.name} (in-process) ", enabled=progress)
    started = False
    eta_hold = None
    stream = None
    if sc.reference is not None:
        stream = SetpointStream(sc.reference, sim.start_us, round(core.period * 1e6), sc.duration_s)
    cmds = np.zeros(sim.n)
    # the loop's fixed parts, looked up once
    plant, faults, fired = sim.plant, sim.faults, sim.fired
    sense, advance, set_commands = sim.sense, sim.advance, sim.set_commands
    feed = frame_feeder(core, origin)
    control_due, step = core.control_due, core.step
    start_us = sim.start_us
    rigid = isinstance(plant, RigidBodyPlant)  # record its 13-state (eta, nu built after the loop)
    # set_commands with the array of its last call changes nothing when no fault shapes the commands and the
    # plant's held commands were not touched since (a warm-up tick resets the plant, an event may swap its
    # thrusters): then the call is left out. last_set: the array of the last call made with no fault active.
    last_set = None
    n_fired = 0
    # the IMU-only ticks after the start, in blocks of one compiled call where they are the plain ticks'
    # known case (hil.run.fused_inprocess; span 0: the plain tick)
    fused = FusedImuTicks.make(sim, core, wire=True)
    wall0 = time.perf_counter()
    t_us = sim.t_us
    # the wire's first lockstep period (one control period: the HIL path waits on control ticks) is physics
    # alone, so the first HIL_SENSOR is not stamped 0 (vehicle_sim.simulator "Start-up")
    ctrl_us = round(core.period * 1e6)
    lead_us = ctrl_us if ctrl_us % sim.period_us == 0 else sim.period_us
    while t_us < lead_us:  # no sensor sampled, no command can have come yet
        set_commands(cmds)
        advance()
        t_us = sim.t_us
    sensed = False  # the tick at t_us was sensed and fed by the block before it (fused.sensed)
    while t_us < end_us:
        if started and fused is not None and not sensed:
            m = fused.span(cmds, end_us)
            if m:  # the plant holds cmds (set_commands would change nothing) and no event can fire: as below
                fused.run(m)
                last_set = cmds if rigid and not faults.active else None
                n_fired = len(fired)
                t_us = sim.t_us
                sensed = fused.sensed
                if not sensed:
                    continue
        t = t_us * 1e-6  # sim.t_s
        if started:
            if not sensed:  # else the control instant's sense and feed were the block's
                feed(sense()[0])
        else:
            frame, _truth, _due = sense()
            if t_us == lead_us:
                # the wire loses the first sent tick's ODOMETRY / HIL_GPS: the simulator sends them before the
                # autopilot has connected and re-sends only HIL_SENSOR (vehicle_sim.simulator._wait_answer)
                frame = dataclasses.replace(frame, navfix=None, gps=None)
            at_start = t_us >= start_us
            if at_start:
                eta_hold = held_estimate(core)
            feed(frame)
            if at_start:
                start_scenario(core, sc, t)
                started = True
                sense = sim.sense  # after the start tick: ScenarioSimCore.sense is SimulatorCore.sense
        if control_due(t):
            if started and stream is not None:  # each set-point arrives just in time (the wire's values)
                for _stamp, msgs in stream.until(t):
                    for m in wire_roundtrip(msgs):
                        core.offboard.on_message(m, t)
            out = step(t)
            cmds = esc_wire.quantize(out.commands)  # what the ESCs receive over esc.RawCommand
            if started:
                t_rel = (t_us - start_us) * 1e-6  # sim.t_rel_s
                tele = core.controller.telemetry()
                if rigid:
                    rec.add_state(t_rel, plant.x, out, plant.thruster_forces(), tele)
                else:
                    rec.add(t_rel, plant.eta(), plant.nu(), out, plant.thruster_forces(), tele)
                if bar.enabled:
                    bar.update(t_rel)
                if on_progress is not None:
                    on_progress(t_rel)
        if cmds is not last_set or faults.active or t_us <= start_us or len(fired) != n_fired:
            set_commands(cmds)
            last_set = cmds if rigid and not faults.active else None
            n_fired = len(fired)
        sensed = False
        if started and fused is not None:  # this tick's advance at the head of the next block, where fused
            m = fused.span(cmds, end_us, after=True)
            if m:
                fused.run(m)
                last_set = cmds if rigid and not faults.active else None
                n_fired = len(fired)
                t_us = sim.t_us
                sensed = fused.sensed
                continue
        advance()
        t_us = sim.t_us
    wall = time.perf_counter() - wall0
    bar.update(sc.duration_s, force=True)
    bar.done()
    return _result(sc, rec, sim, core, wall, end_us, eta_hold if started else None, feedback)


def _result(sc: Scenario, rec, sim, core, wall: float, end_us: int, eta_hold, feedback: str) -> RunResult:
    """The RunResult of a finished in-process run: the recorded arrays, the autopilot's reference kept as
    eta_ref_autopilot and the metric reference replayed on the truth (hil.run.gcs_side)."""
    arrays = rec.arrays()
    arrays["eta_ref_autopilot"] = arrays["eta_ref"]
    arrays["eta_ref"], arrays["eta_ref_dot"] = replay_mission_reference(
        sc, arrays["t"], arrays["eta"], sim.start_us * 1e-6, eta_hold
    )
    return RunResult(
        arrays,
        list(sim.fired),
        "inprocess",
        wall,
        end_us * 1e-6,  # simulated s, warm-up included (it is stepped too)
        {
            "warmup_s": sim.start_us * 1e-6,
            "imu_period_s": sim.period_s,
            "control_period_s": core.period,
            "feedback": feedback,
        },
    )
