"""The simulator: an in-process core (plant + sensors + sim time) and the loop that serves it on the wire.

``SimulatorCore`` has no sockets and no clock: ``sense()`` samples the due sensors at the current sim time,
``set_commands(c)`` applies thruster commands (-1..1), ``advance()`` steps the physics one tick (the IMU
period, integer microseconds). A scenario can drive it directly. ``faults``
(vehicle_sim.faults.board.FaultBoard) is
applied at the edges of the core: ``sense()`` returns the frame as the faulty sensors report it,
``set_commands`` hands the plant the thrust of dead/stuck thrusters and silent ESCs.

``SimulatorLoop`` adds the edges: the HIL server (PX4 simulator API), the DroneCAN ESC bank, the actuator
source choice, the status line and the truth log, in real time (deadlines on ``time.monotonic``) or lockstep
(docs/architecture.md "Lockstep protocol": send HIL_SENSOR(t), wait for HIL_ACTUATOR_CONTROLS(t, LOCKSTEP),
with CAN_SENT also wait, bounded, for the RawCommand on the ESC bank, then step one period).

``lockstep_every = N`` (default 1, what PX4 expects) waits only on every N-th step (sim steps k with
k % N == 0): the other N-1 HIL_SENSORs are sent without waiting and their answers, if any, are skipped.
Use N = IMU rate / control rate (5 at 250 Hz / 50 Hz) with our autopilot, whose control grid starts at
the first HIL_SENSOR (t = 0): every control step then falls on a waited step and the run stays
deterministic while the TCP round trips drop N-fold. A CAN_SENT answer on a non-waited step means the grids
are not aligned; it is counted (``unaligned_answers``) and makes the run non-deterministic.

``speed = X`` (vehicle-sim --speed-factor X; lockstep only; default 0 = none) caps the run at X simulated
s per wall s, as PX4_SIM_SPEED_FACTOR does for PX4 SITL: before each waited step the loop sleeps until the
wall clock has caught up (timing.SpeedCap). For real-time agents on the far side (MAVSDK, a GCS on 1 Hz
HEARTBEATs), whose view of a mode that lasts 4 sim s must not shrink with the machine's speed.

Pipelined (N > 1): the unwaited ticks' HIL messages go out before the waited tick's, so the autopilot (the
other core) parses and estimates ticks k+1..k+N-1 while we step on; only the waited tick's frame and the
control step stay on the critical path. ``pipeline="split"``: ticks k+1..k+N-1 in one write at tick k+N-1,
the waited tick k+N in its own (two writes and two peer wake-ups per period); ``"each"``: every tick at once
(N writes and wake-ups; as fast here, within the noise); ``"one"``: pipelined on the CAN side as these, but
all ticks held and sent with the waited tick (one write and one peer wake-up per period: for two processes
that share one CPU, as ``hil up --lockstep`` and ``hil bench`` pin them, the autopilot cannot work while we
step, so the overlap buys nothing and the second write and wake-up cost CPU on both sides); ``"auto"``
(default): "one" when this process may run on one CPU only, else "split"; ``"off"``: all held and sent with
the waited tick, the CAN not pipelined. For determinism nothing goes on the CAN bus between two waited steps:
the ESC bank only runs its command timeout there (``EscBank.tick(publish=False)``) and the other CAN nodes are
polled at waited steps only (GetNodeInfo read while we wait is answered after the answer,
``EscBank.defer_answers``); right after a waited step's answer the bank publishes what fell due since
(esc.Status and NodeStatus on the control grid, each ESC once) before the next HIL_SENSOR is written (a
multicast send is in the local receivers' sockets when sendto returns). The autopilot reads the bus once, at
the first HIL_SENSOR after each answer (autopilot.app), so it sees exactly those frames (the same frames
whether the unwaited ticks came in one write or two).

Faults: the loop pushes the core's FaultBoard to the edges after every change (ESC silent/error and CAN
bus-off to the ESC bank, the leak probe to the HIL server), prints ``fault start|end LABEL t=...`` lines,
keeps the active ones in the status line (``faults=...``) and the truth log (``faults`` mask column and fault
records), and serves the live command port (vehicle_sim.faults.control_port) while it waits. In lockstep a
bus-off
skips the CAN_SENT wait (no RawCommand can arrive).

Real time: every step's lateness against its deadline and the sensor-to-command latency are recorded
(vehicle_sim.records.timing);
``timing_stats()`` returns them. Every HIL_ACTUATOR_CONTROLS is applied whatever its
flags (PX4 SITL built with lockstep sets LOCKSTEP even when we run in real time; PX4 HITL sends 0).

Start-up (as PX4's own simulators, Gazebo and jMAVSim, start): with a HIL server the loop's first lockstep
period (``lockstep_every`` ticks; real time: one tick) is physics alone (no sensor sampled, no command can
have come yet), so the first HIL_SENSOR has time_usec = one lockstep period (4000 us at 250 Hz) and never 0,
which PX4 takes for "no time", and, as the first sample of every sensor, it carries all of them (our
autopilot's estimator takes its initial heading from the first IMU sample's magnetometer). In lockstep a
client is then either answering or free-run (``free_run``, FREE_RUN_MODES):

- "auto" (default): the first HIL_SENSOR's answer is waited for as any other, but for at most
  FIRST_ANSWER_WAIT_S wall s after the client connected, and only until the client asks for
  HIL_STATE_QUATERNION (PX4's simulator_mavlink does on connecting). A client that answers in time (our
  autopilot) is in strict lockstep from the first step: nothing depends on wall time, runs stay
  bit-identical. A client that does not (PX4 answers only once its estimator and controllers run, ~1761
  steps in) is free-run: each step is sent and stepped without waiting, at real-time pace (``speed`` if set),
  because PX4's modules start on its clock and take the IMU samples at the rate they come; answers that
  arrive are applied. Its first LOCKSTEP answer ends the free-run: from the next waited step on, strict
  lockstep; answers to the free-run steps that are still on their way are counted (``free_run_answers``),
  not misses. A new client starts this again.
- "on": free-run from the first step (hil/run/px4.py, which knows it starts PX4); "off": wait for the first
  answer however long it takes (the behaviour before the start-up existed).

Where the free-run ends depends on wall time, so a PX4 run's start is not bit-identical between runs; the
strict lockstep after it is.
"""

from __future__ import annotations

import math
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numba import njit

from bridge.mavlink import hil_contract as ls
from common.checks import all_in_unit
from common.checks import warm_up as warm_command_kernels
from common.frames import euler_to_quat
from vehicle_sim.faults.board import FaultBoard
from vehicle_sim.fused_tick import FusedTick
from vehicle_sim.physics.dynamics import RigidBodyPlant
from vehicle_sim.records.timing import LatencyTracker, SpeedCap, StepTiming
from vehicle_sim.records.truth_log import TruthLog
from vehicle_sim.sensors.suite import RateGate, SensorFrame, SensorSuite
from vehicle_sim.sensors.truth import Truth, VectorTruth


class PlantLike(Protocol):
    """What the simulator needs from vehicle_sim.physics.dynamics.Plant (SI, NED / body FRD)."""

    def set_thruster_commands(self, c: np.ndarray) -> None: ...
    def advance(self, duration_s: float) -> None: ...
    def eta(self) -> np.ndarray: ...
    def nu(self) -> np.ndarray: ...
    def specific_force_body(self) -> np.ndarray: ...
    def thruster_forces(self) -> np.ndarray: ...


#: lockstep loop stages whose CPU time the benchmark reports: sense (truth + sensors), send (HIL messages),
#: wait (for the autopilot's answer and its RawCommand: polling, TCP in, MAVLink parse), can (ESC bank:
#: RawCommand decode, esc.Status out), step (commands, physics, telemetry)
LOCKSTEP_STAGES = ("sense", "send", "wait", "can", "step")
#: lockstep_every > 1, how the unwaited ticks' HIL messages go out (module doc): "off" held and sent with the
#: waited tick (one write per lockstep period), "each" every tick at once, "split" held and sent at the last
#: unwaited tick, the waited tick in its own write, "one" all held and sent with the waited tick (the CAN as
#: "split"), "auto" "one" on a single CPU (os.sched_getaffinity), else "split"
PIPELINE_MODES = ("auto", "split", "each", "one", "off")
#: the stages are timed on one lockstep period (lockstep_every ticks) in every STAGE_SAMPLE_PERIODS: 16
#: gives ~94 timed periods in the bench's 30 sim s at 50 Hz (a mean within a few %), and its thread-CPU
#: clock reads (a system call here, ~2 us: 6 per timed tick) cost ~0.1 ms per sim s instead of 0.8 at 4
STAGE_SAMPLE_PERIODS = 16
#: lockstep start-up (module doc "Start-up"): "auto" waits for the client's first answer at most
#: FIRST_ANSWER_WAIT_S (or until it asks for the truth, as PX4 does), then free-runs until it answers;
#: "on" free-runs from the first step; "off" waits for the first answer however long it takes
FREE_RUN_MODES = ("auto", "on", "off")
#: wall s the "auto" start-up waits for a client's first answer before free-running. Our autopilot answers
#: its first HIL_SENSOR within milliseconds of connecting (it warms its kernels before it connects), so 10 s
#: is three orders of magnitude of margin on a loaded machine; a client that is still silent then is
#: waiting for its own clock to run (PX4 asks for the truth on connecting and is free-run at once)
FIRST_ANSWER_WAIT_S = 10.0
_FREE_RUN = object()  # _wait_answer's verdict: the client will not answer yet, free-run


_F64 = np.dtype(np.float64)


# --------------------------------------------------------------------------------------------- core
class SimulatorCore:
    """Plant + sensors + sim time, stepped one tick (``period_us``, the IMU period) at a time.

    truth_rate_hz: how often ``sense()`` hands out a Truth for HIL_STATE_QUATERNION (it is always computed).
    fault_seed: seed of the fault board's spike streams.

    ``plain_tick``: the tick's calls (truth, sense, set_commands, advance, state_ok) are this class's own,
    so the lockstep loop may run a tick as one compiled call (vehicle_sim.fused_tick). Whoever changes what
    a tick does sets it False: a wrapper put on an instance (the scenario runner's recorder,
    hil.run.scenario_sim) and every subclass, which is False unless it says ``plain_tick = True`` itself.
    """

    plain_tick: bool = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.plain_tick = bool(cls.__dict__.get("plain_tick", False))

    def __init__(
        self,
        plant: PlantLike,
        sensors: SensorSuite,
        n_thrusters: int,
        truth_rate_hz: float = 50.0,
        fault_seed: int = 0,
    ):
        self.plant = plant
        self.faults = FaultBoard(int(n_thrusters), fault_seed)
        self.sensors = sensors
        self.n = int(n_thrusters)
        self.period_us = sensors.base_period_us
        self.t_us = 0
        self.commands = np.zeros(self.n)
        self.cmd_bytes = self.commands.tobytes()  # the bits of ``commands`` as set_commands set them
        self.truth_gate = RateGate(truth_rate_hz)
        # a plant with the 13-state [p, q, nu] (vehicle_sim.physics.dynamics.RigidBodyPlant): truth and health
        # read the state, the truth as truth_vector() hands it out; keep_truth: a plant that can compute the
        # truth of the new state within advance() does so (the truth of tick k is the state tick k-1 left)
        self._rigid = isinstance(plant, RigidBodyPlant)
        if self._rigid:
            plant.keep_truth = True
        warm_command_kernels()

    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6

    @property
    def period_s(self) -> float:
        return self.period_us * 1e-6

    def truth(self) -> Truth:
        """True state now (the quaternion from the plant if it has one, else from eta's ZYX angles)."""
        if self._rigid:  # p, q, nu of the state and the specific force, without the Euler angles
            v = self.plant.truth_vector()
            return Truth(self.t_us * 1e-6, v[0:3], v[3:7], v[7:13], v[13:16])
        eta = np.asarray(self.plant.eta(), dtype=float)
        qf = getattr(self.plant, "quaternion", None) or getattr(self.plant, "q", None)
        if callable(qf):
            q = np.asarray(qf(), dtype=float)
        else:  # a plant without a quaternion: the one of eta's angles, w >= 0
            q = euler_to_quat(eta[3], eta[4], eta[5])
            q = -q if q[0] < 0.0 else q
        return Truth(
            self.t_s,
            eta[:3].copy(),
            q,
            np.asarray(self.plant.nu(), dtype=float),
            np.asarray(self.plant.specific_force_body(), dtype=float),
        )

    def set_truth_rate(self, rate_hz: float) -> None:
        """Hand out the Truth (HIL_STATE_QUATERNION) at ``rate_hz`` from the next tick on; 0 = never."""
        if rate_hz > 0.0 and math.isfinite(rate_hz):
            self.truth_gate = RateGate(rate_hz, start_us=self.t_us)
        else:
            self.truth_gate.next_us = 1 << 62  # never due

    def sense(self) -> tuple[SensorFrame, Truth, bool]:
        """Sample the due sensors at the current time. Returns (frame, truth, truth_due).

        The sensors read the truth as one 16-vector (Truth.vector); with a rigid-body plant that is the
        plant's fresh truth_vector() and the Truth handed out a VectorTruth of it (its fields made only when
        read: most ticks nobody reads it). With no fault active or scheduled and no sensor but the IMU due
        (4 of 5 ticks at 250 Hz IMU / 50 Hz rest) the fault board is passed by (FaultBoard.quiet; its last
        IMU sample kept, as filter_frame keeps it)."""
        t_us = self.t_us
        t = t_us * 1e-6
        if self._rigid:
            v = self.plant.truth_vector()
            truth = VectorTruth(t, v)
        else:
            truth = self.truth()
            v = truth.vector()
        faults = self.faults
        sensors = self.sensors
        if faults.quiet(t) and t_us < sensors.slow_next_us:  # the usual tick: no fault, the IMU at most
            frame = sensors.sample_v(t_us, t, v)
            if frame.imu is not None:
                faults.keep_imu(frame.imu)
        else:
            frame = faults.filter_frame(sensors.sample_v(t_us, t, v))
        gate = self.truth_gate
        return frame, truth, t_us >= gate.next_us and gate.due(t_us)

    def set_commands(self, c: np.ndarray) -> None:
        """One command per thruster in [-1, 1]; non-finite entries become 0 (never a NaN inside). Thruster and
        ESC faults change what the plant gets (and ``commands`` shows that)."""
        c = np.asarray(c, dtype=np.float64)
        if c.ndim != 1:
            c = c.reshape(-1)
        cb = self.cmd_bytes
        if (
            self._rigid
            and not self.faults.active
            and c.tobytes() == cb  # bit for bit (cheaper than numpy's == and all); both float64
            and self.plant._c.tobytes() == cb  # = thruster_commands(), without its copy
        ):
            # the commands of the last call (the loop applies them every IMU tick, the autopilot changes
            # them at its control rate), no fault shaping them and the plant holding exactly these: setting
            # them again would change nothing (a reset plant holds zeros and is set again)
            return
        if c.shape != (self.n,):
            raise ValueError(f"expected {self.n} thruster commands, got {c.shape[0]}")
        if c.size and all_in_unit(c):  # finite and in range (NaN fails), compiled
            c = c.copy()  # a private copy, as below
        else:
            c = np.clip(np.where(np.isfinite(c), c, 0.0), -1.0, 1.0)
        c = self.faults.thrust(c)
        self.commands = c
        self.cmd_bytes = c.tobytes()
        self.plant.set_thruster_commands(c)

    def advance(self) -> None:
        """Step the physics one tick."""
        self.plant.advance(self.period_us * 1e-6)
        self.t_us += self.period_us

    def state_ok(self) -> bool:
        if self._rigid:
            return self.plant.state_ok()
        return bool(np.all(np.isfinite(self.plant.eta())) and np.all(np.isfinite(self.plant.nu())))


# --------------------------------------------------------------------------------------------- actuators
ACTUATOR_MODES = ("auto", "can", "mavlink")


class ActuatorMux:
    """Chooses the thruster commands: 'can' (the ESC bank), 'mavlink' (HIL_ACTUATOR_CONTROLS) or 'auto'
    (CAN while the bank has a fresh RawCommand, else the last HIL_ACTUATOR_CONTROLS).

    Freshness: a source is fresh for ``timeout_s`` after its last new command (``now`` in seconds of the
    caller's clock); stale MAVLink controls give zeros, like a real ESC's timeout.
    """

    def __init__(self, mode: str, n: int, timeout_s: float = 0.5) -> None:
        if mode not in ACTUATOR_MODES:
            raise ValueError(f"actuator source {mode!r} unknown; use one of {ACTUATOR_MODES}")
        self.mode, self.n, self.timeout_s = mode, n, timeout_s
        self._mav = np.zeros(n)
        self._mav_t = -math.inf
        self._can_count = 0
        self._can_t = -math.inf
        self.source = "none"

    def mavlink(self, controls: np.ndarray, now: float) -> None:
        self._mav, self._mav_t = np.asarray(controls, dtype=float), now

    def can_count(self, count: int, now: float) -> None:
        if count != self._can_count:
            self._can_count, self._can_t = count, now

    def steady(self, a: float, b: float, count: int) -> bool:
        """Whether ``select`` at any time in [a, b] (a <= b) chooses as at ``a`` (no source's freshness ends
        in between: it only ends as time goes on) and ``can_count(count, t)`` changes nothing."""
        to = self.timeout_s
        return (
            count == self._can_count
            and (a - self._can_t <= to) == (b - self._can_t <= to)
            and (a - self._mav_t <= to) == (b - self._mav_t <= to)
        )

    def select(self, can_commands: np.ndarray | None, now: float) -> np.ndarray:
        can_fresh = can_commands is not None and now - self._can_t <= self.timeout_s
        mav_fresh = now - self._mav_t <= self.timeout_s
        if self.mode == "can" or (self.mode == "auto" and can_fresh):
            self.source = "can" if can_fresh else "none"
            return np.asarray(can_commands, dtype=float) if can_commands is not None else np.zeros(self.n)
        self.source = "mavlink" if mav_fresh else "none"
        return self._mav.copy() if mav_fresh else np.zeros(self.n)


# --------------------------------------------------------------------------------------------- ESC telemetry
@dataclass(frozen=True)
class PowerModel:
    """Simple electrical model for ESC telemetry: 16 V battery with internal resistance, T200-like power.

    P_i = p_max_w * (|F_i| / f_max_i)^1.5 (momentum theory: P ~ F^1.5; ~390 W at full thrust is a T200 at
    16 V; f_max_i is the thruster's max_forward_n, ``f_max_n`` when unknown);
    I_i = P_i / V; V = v_nominal - r_internal * sum(I); rpm = rpm_max * state (state = lagged command -1..1).
    """

    v_nominal: float = 16.0
    r_internal_ohm: float = 0.02
    p_max_w: float = 390.0
    f_max_n: float = 51.5
    rpm_max: float = 3800.0
    water_temp_k: float = 288.15
    k_per_amp: float = 0.3  # ESC temperature rise per amp, K


#: PowerModel's figures in the order telemetry_rows takes them (its ``prm``)
_PM_FIELDS = ("v_nominal", "r_internal_ohm", "p_max_w", "rpm_max", "water_temp_k", "k_per_amp")
_F64_MAX = float(np.finfo(np.float64).max)  # what np.nan_to_num makes of inf
#: thrusters EscTelemetry takes at most: numpy sums up to 128 terms in one pass (_pairwise_sum), a bank
#: holds at most 20 (a RawCommand's length)
PAIRWISE_MAX = 128


@njit(cache=True)
def _pairwise_sum(a, lo, n):
    """sum(a[lo:lo + n]), n <= PAIRWISE_MAX, in numpy's order (its pairwise summation: ``np.add.reduce`` of
    a contiguous float64 vector), so the total has numpy's bits: sequential below 8 terms, else 8 running
    sums (numpy halves longer runs, recursively: not needed here, and a recursive kernel's cache crashes)."""
    if n < 8:
        s = 0.0
        for k in range(lo, lo + n):
            s += a[k]
        return s
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    k = 8
    while k < n - n % 8:
        r0 += a[lo + k]
        r1 += a[lo + k + 1]
        r2 += a[lo + k + 2]
        r3 += a[lo + k + 3]
        r4 += a[lo + k + 4]
        r5 += a[lo + k + 5]
        r6 += a[lo + k + 6]
        r7 += a[lo + k + 7]
        k += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while k < n:
        s += a[lo + k]
        k += 1
    return s


@njit(cache=True)
def telemetry_ratio(x, fmax, r):
    """r[k] = min(|f_k| / fmax[k], 1.5) of the forces x[0] (NaN counted 0, inf the largest float, as
    np.nan_to_num counts them; a NaN fmax stays NaN): the load ratio telemetry_rows' power is of."""
    for k in range(r.shape[0]):
        f = abs(x[0, k])
        if f != f:
            f = 0.0
        elif f > _F64_MAX:
            f = _F64_MAX
        q = f / fmax[k]
        r[k] = 1.5 if q > 1.5 else q


@njit(cache=True)
def telemetry_rows(pw, x, rpms, prm, tel):
    """The ESC telemetry rows tel[k] = (rpm, V, A, K, power_pct) of esc_telemetry from pw[k] = (its
    telemetry_ratio) ** 1.5, the states x[1] and commands x[2] (rpms: the rotor speeds x[3] as the rpm
    instead of rpm_max * state); prm: PowerModel's _PM_FIELDS. Python's and numpy's arithmetic in their
    order: max(0.0, v) and max(v, 1.0) as Python's max picks, the current total in numpy's summation order,
    NaN through np.minimum / np.maximum as they pass it."""
    vn, r_int, p_max, rpm_max, water, kpa = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]
    n = pw.shape[0]
    p = np.empty(n)
    for k in range(n):
        p[k] = p_max * pw[k]
        tel[k, 2] = p[k] / vn
    v = vn - r_int * _pairwise_sum(tel[:, 2], 0, n)
    v = v if v > 0.0 else 0.0
    d = 1.0 if 1.0 > v else v
    for k in range(n):
        if rpms:
            rpm = x[3, k]
        else:
            s = x[1, k]
            if s != s:
                s = 0.0
            s = -1.0 if s < -1.0 else s
            s = 1.0 if s > 1.0 else s
            rpm = rpm_max * s
        a = p[k] / d
        q = abs(x[2, k]) * 100.0
        q = 0.0 if q < 0.0 else q
        q = 100.0 if q > 100.0 else q
        tel[k, 0], tel[k, 1], tel[k, 2], tel[k, 3], tel[k, 4] = rpm, v, a, water + kpa * a, q


class EscTelemetry:
    """The ESC telemetry of one plant's thrusters, esc_telemetry's figures bit for bit (that plain function
    is the reference, tests/vehicle_sim/test_simulator.py), for the simulator loop: ~27 us a call there
    against ~4 us here. Two compiled calls with numpy's power between them (numpy's own: with AVX-512 its
    vector pow is not libm's, so a compiled pow would change ~5 % of the values by an ulp) fill one (n, 5)
    float64 array that EscBank.set_telemetry_rows takes whole.

    ``fmax``: the thrusters' full forward thrust (PowerModel.f_max_n when None); ``pm`` the PowerModel. The
    inputs are copied into one float64 array first (one argument type for the kernels whatever the plant
    hands out), the arrays are warmed here."""

    def __init__(self, n: int, pm: PowerModel, fmax: np.ndarray | None = None) -> None:
        if not 1 <= n <= PAIRWISE_MAX:
            raise ValueError(f"ESC telemetry takes 1..{PAIRWISE_MAX} thrusters, got {n}")
        self.n = int(n)
        f = np.full(self.n, pm.f_max_n) if fmax is None else np.maximum(np.asarray(fmax, float), 1e-6)
        self.fmax = np.array(np.broadcast_to(f, (self.n,)), dtype=np.float64)
        self.prm = np.array([getattr(pm, k) for k in _PM_FIELDS], dtype=np.float64)
        self.x = np.zeros((4, self.n))  # forces, states, commands, rotor rpm
        self.r = np.zeros(self.n)
        self.tel = np.zeros((self.n, 5))
        self.compute()  # loads (or compiles) the kernels: one argument type each, with rpms or without

    def compute(self, rpms: np.ndarray | None = None) -> np.ndarray:
        """The rows of the forces, states and commands set in ``x[0:3]`` (rpms: the rotors' rpm)."""
        x, r = self.x, self.r
        if rpms is not None:
            x[3] = rpms
        telemetry_ratio(x, self.fmax, r)
        np.power(r, 1.5, out=r)
        telemetry_rows(r, x, rpms is not None, self.prm, self.tel)
        return self.tel


def esc_telemetry(
    forces_n: np.ndarray,
    states: np.ndarray,
    commands: np.ndarray,
    pm: PowerModel,
    f_max_n: np.ndarray | None = None,
) -> list[tuple[float, float, float, float, float]]:
    """Per thruster (rpm, voltage V, current A, temperature K, power_pct 0..100) from forces and states.

    Non-finite forces and states count as their np.nan_to_num values (NaN 0, inf the largest float)."""
    f = np.abs(np.asarray(forces_n, dtype=float))
    if not np.isfinite(f).all():  # the rare case only: nan_to_num costs more than the rest together
        f = np.nan_to_num(f)
    fmax = np.full(f.shape, pm.f_max_n) if f_max_n is None else np.maximum(np.asarray(f_max_n, float), 1e-6)
    p = pm.p_max_w * np.minimum(f / fmax, 1.5) ** 1.5
    i = p / pm.v_nominal
    v = max(0.0, pm.v_nominal - pm.r_internal_ohm * float(i.sum()))
    i = p / max(v, 1.0)
    s = np.asarray(states, dtype=float)
    if not np.isfinite(s).all():
        s = np.nan_to_num(s)
    s = np.minimum(np.maximum(s, -1.0), 1.0)  # = np.clip(s, -1, 1) for these (no NaN left)
    # = np.clip(|c| * 100, 0, 100) (NaN stays NaN in both)
    pct = np.minimum(np.maximum(np.abs(np.asarray(commands, dtype=float)) * 100.0, 0.0), 100.0)
    rpm, amps = (pm.rpm_max * s).tolist(), i.tolist()  # the same float64 products, as Python floats
    w, kpa = pm.water_temp_k, pm.k_per_amp
    return [(r, v, a, w + kpa * a, q) for r, a, q in zip(rpm, amps, pct.tolist())]


# --------------------------------------------------------------------------------------------- loop
@dataclass
class LoopCounters:
    """Loop-level counters (the HIL and CAN ones live in their objects)."""

    steps: int = 0
    lockstep_answers: int = 0
    lockstep_misses: int = 0  # lockstep answers for another step + CAN_SENT waits that timed out
    can_wait_misses: int = 0
    overruns: int = 0  # real time: fell more than max_lag_s behind and re-anchored
    skipped_answers: int = 0  # lockstep_every > 1: answers to steps we did not wait for (expected)
    unaligned_answers: int = 0  # lockstep_every > 1: a CAN_SENT answer to a step we did not wait for
    state_resets: int = 0  # plant produced a non-finite state (should never happen)
    free_run_steps: int = 0  # lockstep start-up: steps sent without waiting, before the client's first answer
    free_run_answers: int = 0  # answers to steps before the first waited one (the client catching up)
    fused_steps: int = 0  # lockstep ticks run as one compiled call (vehicle_sim.fused_tick)
    extra: dict[str, int] = field(default_factory=dict)


class SimulatorLoop:
    """Runs a SimulatorCore against the wire (HIL server and/or ESC bank; either may be None).

    lockstep: wait for each step's answer (see module doc). status_every_s: status line period (wall s in
    real time, sim s in lockstep; in lockstep a stalled wait also prints once per wall second).
    out: where status lines go (print by default).
    """

    def __init__(
        self,
        core: SimulatorCore,
        hil: Any = None,
        esc: Any = None,
        actuators: str = "auto",
        lockstep: bool = False,
        status_every_s: float = 1.0,
        truth_log: TruthLog | None = None,
        out: Callable[[str], None] = print,
        can_wait_s: float = 0.25,
        max_lag_s: float = 0.2,
        power: PowerModel | None = None,
        f_max_n: np.ndarray | None = None,
        lockstep_every: int = 1,
        timing_warmup_s: float = 0.0,
        nodes: tuple = (),
        control: Any = None,
        pipeline: str = "auto",
        speed: float = 0.0,
        free_run: str = "auto",
        first_answer_wait_s: float = FIRST_ANSWER_WAIT_S,
    ) -> None:
        # long: the options checked and the state set up, a line or two each, in the order run() uses them
        if int(lockstep_every) != lockstep_every or lockstep_every < 1:
            raise ValueError(f"lockstep_every must be a whole number >= 1, got {lockstep_every!r}")
        if free_run not in FREE_RUN_MODES:
            raise ValueError(f"free_run must be one of {', '.join(FREE_RUN_MODES)}, got {free_run!r}")
        # lockstep start-up (module doc): the mode, whether the current client has answered, since when
        # (monotonic s) it has been waited for, whether the loop free-runs, the last free-run step (us)
        self.free_run, self.first_answer_wait_s = free_run, float(first_answer_wait_s)
        self._answered, self._first_wait_t, self._free_running, self._free_until_us = False, None, False, -1
        self._free_pace: SpeedCap | None = None
        self._truth_rate: float | None = None  # the truth rate last handed to the core (client's request)
        self.core, self.hil, self.esc = core, hil, esc
        self.mux = ActuatorMux(actuators, core.n)
        self.lockstep = lockstep
        self.status_every_s = status_every_s
        self.truth_log = truth_log
        self.out = out
        self.can_wait_s = can_wait_s
        self.max_lag_s = max_lag_s
        self.power = power or PowerModel()
        self.f_max_n = f_max_n
        # the ESC telemetry's arrays and kernels (loaded here, before READY), of the power model and f_max_n
        self._tm = EscTelemetry(core.n, self.power, f_max_n) if esc is not None else None
        self.lockstep_every = int(lockstep_every)
        # lockstep: at most `speed` sim s per wall s (timing.SpeedCap); 0 = as fast as the answers come
        self.speed_cap = SpeedCap(speed) if speed > 0 else None
        # lockstep_every > 1: how the unwaited ticks go out (PIPELINE_MODES, module doc)
        if pipeline not in PIPELINE_MODES:
            raise ValueError(f"pipeline must be one of {PIPELINE_MODES}, got {pipeline!r}")
        self.pipeline = pipeline
        self._new_client = False  # set when a client connects: "auto" is resolved again (pipeline_mode)
        # the fused ticks (vehicle_sim.fused_tick: unwaited ones whole, a waited one's sensing and framing),
        # built (its kernels loaded or compiled) here, before the caller says READY, as the other kernels are
        self._fused = FusedTick.make(core, hil) if lockstep and core.plain_tick else None
        # further CAN nodes of the vehicle (the multicopter's gripper): poll(now) before every step
        self.nodes = tuple(nodes)
        # real time: step lateness and latency are recorded from timing_warmup_s (wall) after a client
        # connected (start-up of the other process is not the loop's jitter); counters count everything
        self.timing_warmup_s = float(timing_warmup_s)
        self._warm_at: float | None = None
        self.counters = LoopCounters()
        self.control = control  # vehicle_sim.faults.control_port.ControlPort or None
        self._fault_rev = 0
        self._fault_logged = 0
        self.step_timing = StepTiming(core.period_s)
        self.latency = LatencyTracker()
        self._wall0 = self._sim0 = math.nan
        self._wall_end = self._sim_end = math.nan
        self._cpu0 = self._cpu_end = math.nan
        # ESC telemetry is computed only for the steps after which a Status can be due (sim time grid of
        # the bank's Status period; lockstep only, where the bank's clock is sim time)
        self._telem_period = float(getattr(esc, "status_period_s", 0.0) or 0.0)
        # the bank's cached read-only command array if it has one (EscBank.commands_view)
        self._esc_commands = getattr(esc, "commands_view", None) or getattr(esc, "commands", None)
        # lockstep: the wait reads the bank (EscBank.read) after each HIL read, so when the answer has come
        # the peer's RawCommand, sent before it, has been read: the poll after it skips the bus read
        self._read_in_wait = callable(getattr(esc, "read", None))  # as _service asks (EscBank.read)
        self._esc_read = getattr(esc, "read", None) if lockstep else None  # _service's read, looked up once
        self._telem_next = 0.0
        self._stop = False
        self._raw_seen = 0
        self._rtf = 0.0
        self._status_wall = time.monotonic()
        self._status_sim = 0.0
        self._status_next_sim = status_every_s
        self._stage_ticks = [0, 0, 0]  # lockstep ticks run, those whose stages were timed, timed waits

    def stop(self) -> None:
        """Ask the loop to finish after the current step (safe from a signal handler)."""
        self._stop = True

    # -- faults
    def _poll_control(self) -> None:
        if self.control is not None:
            self.control.poll(self.core.faults, self.core.t_s, self._sync_faults)

    def _sync_faults(self) -> None:
        """Push the fault board to the ESC bank and the HIL server; log and print the changes."""
        board = self.core.faults
        if board.revision == self._fault_rev:
            return
        self._fault_rev = board.revision
        if self.esc is not None and hasattr(self.esc, "set_fault"):
            for k in range(min(self.core.n, len(getattr(self.esc, "node_ids", ())))):
                self.esc.set_fault(k, board.esc_mode(k))
            self.esc.bus_off = board.bus_off
        if self.hil is not None:
            self.hil.leak = board.leak
        for t, label, what in board.log[self._fault_logged :]:
            self.out(f"fault {what} {label} t={t:.3f}s")
            if self.truth_log is not None and hasattr(self.truth_log, "fault_event"):
                self.truth_log.fault_event(t, label, what)
        self._fault_logged = len(board.log)

    # -- I/O servicing
    def _service(self, timeout_s: float, now: float) -> tuple[list, bool]:
        """Poll the HIL link and the ESC bank. ``now``: the mux clock (wall s real time, sim s lockstep)."""
        if self.control is not None:
            self._poll_control()
        ctls, new = ([], False)
        hil = self.hil
        if hil is not None:
            ctls, new = hil.poll(timeout_s)
            self._truth_request()
            lockstep = self.lockstep
            for c in ctls:
                if not (lockstep and ls.is_lockstep(c.flags)):
                    self.mux.mavlink(c.controls, now)
        elif timeout_s > 0:
            time.sleep(timeout_s)
        if self.esc is not None:
            read = self._esc_read
            if read is not None:
                # lockstep (we wait for the answer to the step just sent): read only. Publishing here would
                # put this step's esc.Status on the bus while the autopilot reads the same step, so which
                # step saw them would depend on wall-clock timing; they go out after the answer instead
                read()
            else:
                self.esc.poll(now)
            self.mux.can_count(self.esc.raw_command_count, now)
        return ctls, new

    def _service_rt(self, timeout_s: float) -> None:
        """Real time: wait up to ``timeout_s`` on the HIL link and the CAN bus together, then read both,
        the ESC bank first (see vehicle_sim.records.timing.LatencyTracker), timestamping what arrived."""
        fds = []
        if self.hil is not None:
            fds += list(getattr(self.hil, "fds", lambda: [])())
        if self.esc is not None and hasattr(self.esc, "fileno"):
            fds.append(self.esc.fileno())
        if self.control is not None:
            fds.append(self.control.fileno())
        fds = [f for f in fds if f is not None and (not isinstance(f, int) or f >= 0)]
        if timeout_s > 0:
            if fds:
                try:
                    select.select(fds, [], [], timeout_s)
                except (OSError, ValueError):
                    time.sleep(min(timeout_s, 0.001))
            else:
                time.sleep(timeout_s)
        self._poll_control()
        now = time.monotonic()
        if self.esc is not None:
            before = self.esc.raw_command_count
            self.esc.poll(now)
            got = self.esc.raw_command_count - before
            if got > 0:
                self.latency.raw_command(now, got)
            self.mux.can_count(self.esc.raw_command_count, now)
        if self.hil is not None:
            ctls, _new = self.hil.poll(0.0)
            self._truth_request()
            for c in ctls:  # whatever the flags (module doc): PX4 SITL sets LOCKSTEP, HITL does not
                self.mux.mavlink(c.controls, now)
                self.latency.controls(c.time_usec, ls.can_sent(c.flags), now)

    def _truth_request(self) -> None:
        """Hand the HIL_STATE_QUATERNION rate the client asked for (HilServer.truth_rate_hz) to the core."""
        r = getattr(self.hil, "truth_rate_hz", None)
        if r is not None and r != self._truth_rate:
            self._truth_rate = r
            self.core.set_truth_rate(r)

    def _timing_on(self) -> bool:
        if self._warm_at is None:
            if self.hil is None or self.hil.connected:
                self._warm_at = time.monotonic() + self.timing_warmup_s
            return False
        return time.monotonic() >= self._warm_at

    def _apply_and_step(self, now: float, nodes: bool = True) -> None:
        if nodes:
            for node in self.nodes:
                node.poll(now)
        core = self.core
        can = self._esc_commands() if self.esc is not None else None
        core.set_commands(self.mux.select(can, now))
        core.advance()
        self._stepped(core.state_ok())

    def _stepped(self, ok: bool) -> None:
        """After one step of the physics (``ok``: its state check): count it, reset a broken plant, hand the
        ESC bank its telemetry when due."""
        core = self.core
        self.counters.steps += 1
        if not ok:  # never hand NaN on; the plant is broken, say so loudly
            self.counters.state_resets += 1
            core.plant.reset()
        if self.esc is not None:
            if not self.lockstep or self._telem_period <= 0:
                self._telemetry()
            elif core.t_s + 1e-9 >= self._telem_next:
                self._telemetry()
                while self._telem_next <= core.t_s + 1e-9:
                    self._telem_next += self._telem_period

    def _telemetry(self) -> None:
        """The plant's thruster figures (forces, lagged states, the rotors' rpm where the plant has them)
        and the commands into the ESC bank's next Status (EscTelemetry's rows, one bulk set on an EscBank)."""
        core = self.core
        plant, tm = core.plant, self._tm
        x = tm.x
        x[0] = plant.thruster_forces()
        states_f = getattr(plant, "thruster_states", None)
        states = np.asarray(states_f(), dtype=float).reshape(-1) if callable(states_f) else core.commands
        x[1] = states if states.shape[0] == core.n else core.commands  # a richer state layout: the commands
        x[2] = core.commands
        rpm_f = getattr(plant, "rotor_rpm", None)  # rotors with their own speed state (multicopter)
        tel = tm.compute(rpm_f() if callable(rpm_f) else None)
        rows = getattr(self.esc, "set_telemetry_rows", None)
        if rows is not None:
            rows(tel)
        else:  # another bank: one row at a time
            for k, (rpm, v, i, tk, pct) in enumerate(tel.tolist()):
                self.esc.set_telemetry(k, rpm, v, i, tk, pct)

    def _log(self) -> None:
        if self.truth_log is not None:
            p = self.core.plant
            mass = getattr(p, "mass_kg", None)  # vehicles with a changing mass (payload release) log it
            extra = None if mass is None or isinstance(mass, np.ndarray) else [float(mass)]
            self.truth_log.append(
                self.core.t_s, p.eta(), p.nu(), p.thruster_forces(), extra, faults_mask=self.core.faults.mask
            )

    # -- status
    def status_line(self) -> str:
        c = self.counters
        parts = [f"status t={self.core.t_s:.3f}s", f"rtf={self._rtf:.2f}"]
        if self.hil is not None:
            h = self.hil.counters
            parts += [
                f"connected={'yes' if self.hil.connected else 'no'}",
                f"src={self.mux.source}",
                f"sent={h.sent_messages}",
                f"controls_ok={h.accepted_controls}",
                f"bad_mavlink_bytes={h.bad_bytes}",
                f"bad_frames={h.bad_frames}",
                f"unknown_msgs={h.unknown_messages}",
                f"rejected_controls={h.rejected_controls}",
                f"connects={h.connections}",
            ]
            link = getattr(self.hil, "link_stats", lambda: None)()
            if link is not None:  # a serial link: its byte budget's load, queue and drops
                parts += link.status_parts()
        if self.esc is not None:
            parts += [f"can_{k}={v}" for k, v in dict(self.esc.counters).items()]
            parts.append(f"can_raw_commands={self.esc.raw_command_count}")
        for node in self.nodes:  # the gripper: grip_releases, grip_refused, ...
            parts += [f"grip_{k}={v}" for k, v in dict(getattr(node, "counters", {})).items()]
        if self.lockstep:
            parts += [
                f"lockstep_answers={c.lockstep_answers}",
                f"lockstep_misses={c.lockstep_misses}",
                f"can_wait_misses={c.can_wait_misses}",
            ]
            if c.free_run_steps or self._free_running:
                parts.append(f"free_run_steps={c.free_run_steps}{'(running)' if self._free_running else ''}")
        else:
            parts.append(f"overruns={c.overruns}")
        if c.state_resets:
            parts.append(f"state_resets={c.state_resets}")
        parts.append(f"faults={','.join(self.core.faults.labels()) or 'none'}")
        return " ".join(parts)

    def _status(self, force: bool = False) -> None:
        if self.lockstep and not force and self.core.t_s < self._status_next_sim - 1e-9:
            return  # not due (lockstep: sim time), as below without reading the clock
        now = time.monotonic()
        wall = now - self._status_wall
        due = (
            (self.core.t_s >= self._status_next_sim - 1e-9) if self.lockstep else wall >= self.status_every_s
        )
        if not (due or force):
            return
        if wall > 0:
            self._rtf = (self.core.t_s - self._status_sim) / wall
        self._status_wall, self._status_sim = now, self.core.t_s
        while self._status_next_sim <= self.core.t_s + 1e-9:
            self._status_next_sim += self.status_every_s
        for note in getattr(self.hil, "notices", lambda: [])():  # board seen, link over budget, device lost
            self.out(f"vehicle-sim: {note}")
        self.out(self.status_line())

    # -- loops
    def run(self, duration_s: float | None = None) -> None:
        """Run until ``stop()`` or until sim time reaches ``duration_s`` (None: forever)."""
        end_us = None if duration_s is None else round(duration_s * 1e6)
        self._status_wall, self._status_sim = time.monotonic(), self.core.t_s
        self._wall0, self._sim0 = self._status_wall, self.core.t_s
        self._cpu0 = time.process_time()
        if self.esc is not None:
            self._raw_seen = self.esc.raw_command_count
        try:
            if self.hil is not None and self.core.t_us == 0:
                self._lead_in(self.lockstep_every if self.lockstep else 1)
            if self.lockstep:
                self._run_lockstep(end_us)
            else:
                self._run_realtime(end_us)
        finally:
            flush = getattr(self.hil, "flush", None)
            if callable(flush):
                flush()  # ticks held for the next waited step (lockstep_every > 1)
            self._wall_end, self._sim_end = time.monotonic(), self.core.t_s
            self._cpu_end = time.process_time()
            self._status(force=True)

    def timing_stats(self) -> dict[str, Any]:
        """Figures of the last run(): sim s, wall s, real-time factor, counters; in real time also the step
        lateness (ms: p50, p99, max, missed deadlines) and the sensor-to-command latency (ms)."""
        wall = self._wall_end - self._wall0
        sim = self._sim_end - self._sim0
        c = self.counters
        out: dict[str, Any] = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "lockstep_every": self.lockstep_every,
            "pipeline": self.pipeline_mode(),
            "sim_s": sim,
            "wall_s": wall,
            "real_time_factor": sim / wall if wall > 0 else math.nan,
            "cpu_s": self._cpu_end - self._cpu0,
            "steps": c.steps,
            "period_ms": self.core.period_s * 1e3,
            "lockstep_answers": c.lockstep_answers,
            "lockstep_misses": c.lockstep_misses,
            "can_wait_misses": c.can_wait_misses,
            "skipped_answers": c.skipped_answers,
            "unaligned_answers": c.unaligned_answers,
            "free_run_steps": c.free_run_steps,
            "free_run_answers": c.free_run_answers,
            "fused_steps": c.fused_steps,
            "overruns": c.overruns,
        }
        if self.lockstep and sim > 0:  # where the CPU time went, ms per simulated s
            stages = getattr(self, "lockstep_stages_s", {})
            ticks, timed, timed_waits = self._stage_ticks
            scale = ticks / timed if timed else 0.0  # the sampled periods stand for all of them
            c = getattr(self, "_clock_probe_s", 0.0) / timed if timed else 0.0  # one read per interval
            n = {k: timed_waits if k == "wait" else timed for k in stages}
            out["stages_ms_per_sim_s"] = {
                k: max(0.0, v - c * n[k]) * scale * 1e3 / sim for k, v in stages.items()
            }
        if not self.lockstep:
            out["timing_warmup_s"] = self.timing_warmup_s
            out["step_lateness_ms"] = self.step_timing.summary()
            out["latency_ms"] = self.latency.summary()
        return out

    def _send(self, frame: SensorFrame, truth: Truth, truth_due: bool, hold: bool = False) -> None:
        if self.hil is not None:
            tq = truth if truth_due else None
            if self.lockstep:  # no latency figures in lockstep: no clock read
                if hold:
                    self.hil.send_frame(frame, tq, hold=True)
                else:
                    self.hil.send_frame(frame, tq)
                return
            t_send = time.monotonic()  # the latency clock starts as the bytes go out
            ok = self.hil.send_frame(frame, tq, hold=True) if hold else self.hil.send_frame(frame, tq)
            if ok and frame.imu is not None and self._timing_on():
                self.latency.sent(frame.t_us, t_send)

    def _run_realtime(self, end_us: int | None) -> None:
        core = self.core
        deadline = time.monotonic()
        while not self._stop and (end_us is None or core.t_us < end_us):
            timed = self._timing_on()
            t0 = time.monotonic()
            if timed:
                self.step_timing.step(t0 - deadline)
            frame, truth, truth_due = core.sense()
            self._sync_faults()
            self._log()
            self._send(frame, truth, truth_due)
            now = time.monotonic()
            self._service_rt(0.0)
            self._apply_and_step(now)
            if timed:
                self.step_timing.work(time.monotonic() - t0)
            deadline += core.period_s
            while not self._stop:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._service_rt(min(left, 0.02))
            if time.monotonic() - deadline > self.max_lag_s:
                self.counters.overruns += 1
                deadline = time.monotonic()
            self._status()

    def _lead_in(self, ticks: int) -> None:
        """The first ``ticks`` ticks: physics alone (no sensor sampled, no command, nothing sent), so the
        first HIL_SENSOR is stamped one lockstep period and not 0 and carries every sensor (module doc
        "Start-up")."""
        core = self.core
        for _ in range(int(ticks)):
            if self._stop:
                return
            self._sync_faults()
            self._log()
            self._apply_and_step(core.t_s if self.lockstep else time.monotonic())

    def _free_run_tick(self, frame: SensorFrame, truth: Truth, truth_due: bool) -> None:
        """One free-run step (module doc "Start-up"): paced, sent, whatever answers arrived applied, stepped.
        The client's first LOCKSTEP answer ends the free-run."""
        core = self.core
        if self._free_pace is None:
            self._free_pace = SpeedCap(self.speed_cap.speed if self.speed_cap is not None else 1.0)
        self._hold_back(self._free_pace.delay(core.t_s, time.monotonic()))
        self._send(frame, truth, truth_due)
        now = core.t_s
        ctls, _new = self._service(0.0, now)
        for c in ctls:
            self.mux.mavlink(c.controls, now)
            if ls.is_lockstep(c.flags):
                self.counters.free_run_answers += 1
                self._answered = True
                self._free_running = False
        self._free_until_us = core.t_us
        self.counters.free_run_steps += 1
        if not self._free_running:
            self.out(f"lockstep: first answer at t={core.t_s:.3f}s after {self.counters.free_run_steps} "
                     "free-run steps; strict lockstep from the next step")  # fmt: skip
        self._apply_and_step(now)
        self._status()

    def _first_wait_over(self, now: float) -> bool:
        """auto start-up: True when the client has not answered and will not (module doc "Start-up")."""
        hil = self.hil
        if self._answered or self.free_run == "off" or hil is None or not hil.connected:
            return False
        if self.free_run == "on" or getattr(hil, "requested_truth", False):
            return True
        if self._first_wait_t is None:
            self._first_wait_t = now
        return now - self._first_wait_t >= self.first_answer_wait_s

    def _hold_back(self, delay_s: float) -> None:
        """Sleep delay_s (the speed cap) in slices of at most 0.1 s, ending early on stop."""
        end = time.monotonic() + delay_s
        while delay_s > 0 and not self._stop:
            time.sleep(min(delay_s, 0.1))
            delay_s = end - time.monotonic()

    def _wait_answer(self, t_us: int, frame: SensorFrame | None) -> Any:
        """Block until the lockstep answer for ``t_us`` arrives (or stop). Returns it or None. ``frame``: the
        tick's SensorFrame, None when the fused sensing framed it (FusedTick.frame rebuilds it for a client
        that connects meanwhile).

        With lockstep_every > 1, answers to earlier (not waited) steps are expected and skipped. Before the
        client's first answer the wait may end in ``_FREE_RUN`` (module doc "Start-up")."""
        last_status = time.monotonic()
        while not self._stop:
            now = time.monotonic()
            ctls, new = self._service(0.05, self.core.t_s)
            if new and self.hil is not None:
                self._new_client = True
                self.hil.resend_sensor(frame if frame is not None else self._fused.frame())
                self._answered, self._first_wait_t = False, None  # a new client starts up again
            for c in ctls:
                if ls.answers_step(c.time_usec, c.flags, t_us):
                    self.counters.lockstep_answers += 1
                    self._answered, self._free_running = True, False
                    return c
                if ls.is_lockstep(c.flags):
                    self._other_answer(c, t_us)
            if not self._answered and self._first_wait_over(now):
                return _FREE_RUN
            if now - last_status >= max(1.0, self.status_every_s):
                last_status = now
                self.out(self.status_line() + " waiting=lockstep-answer")
        return None

    def _other_answer(self, c: Any, waited_us: int) -> None:
        """A lockstep answer that is not the one we wait for: a free-run step's (the client catching up),
        skipped (lockstep_every > 1) or a miss."""
        if int(c.time_usec) <= self._free_until_us:
            self.counters.free_run_answers += 1
        elif self.lockstep_every > 1 and int(c.time_usec) < waited_us:
            self.counters.skipped_answers += 1
            if ls.can_sent(c.flags):  # a control step on a step we did not wait for: grids not aligned
                self.counters.unaligned_answers += 1
                self.counters.lockstep_misses += 1
        else:
            self.counters.lockstep_misses += 1

    def _unwaited_esc_tick(self, piped: bool):
        """What the ESC bank does at a tick nobody waits for: its tick (or poll); pipelined, the command
        timeout alone (publish=False) and GetNodeInfo answers deferred to the waited steps."""
        esc_tick = getattr(self.esc, "tick", None) or getattr(self.esc, "poll", None)
        if piped and self.esc is not None:
            if hasattr(self.esc, "defer_answers"):  # GetNodeInfo read while we wait: answered after it
                self.esc.defer_answers = True
            tick = getattr(self.esc, "tick", None)
            esc_tick = (lambda now: tick(now, publish=False)) if tick is not None else (lambda now: None)
        return esc_tick

    def pipeline_mode(self) -> str:
        """The pipeline mode in force now: "auto" is "one" while this process may run on one CPU only, else
        "split". (hil.run.cpu pins a pair once both are up, after this loop was built: the lockstep loop
        asks again whenever a client connects.)"""
        if self.pipeline != "auto":
            return self.pipeline
        return "one" if len(os.sched_getaffinity(0)) == 1 else "split"

    def _release(self) -> int:
        """From this tick of a period (k % lockstep_every) on, unwaited ticks go out: each at once ("each"),
        none before the waited one ("one"), else all at the last unwaited tick."""
        every = self.lockstep_every
        return {"each": 0, "one": every}.get(self.pipeline_mode(), every - 1)

    def _unwaited_commands(self, esc_tick, now: float) -> np.ndarray:
        """An unwaited tick's ESC bank tick (the command timeout) and the commands the mux then picks."""
        if self.esc is None:
            return self.mux.select(None, now)
        esc_tick(now)
        self.mux.can_count(self.esc.raw_command_count, now)
        return self.mux.select(self._esc_commands(), now)

    def _fused_span(self, fused: FusedTick, esc_tick, k_in: int, release: int, end_us: int | None) -> int:
        """How many ticks from this fusable one on run in one call: up to the waited tick, while the
        ticks are held (the last may send), the run does not end before it, none is the command port's, no
        status line or ESC telemetry falls due after one of them but the last, and their commands (the ESC
        bank's tick run for each, as the plain way would) are the plant's. Running the bank's tick ahead
        is exact as long as the block runs whole, which it does unless a state turns non-finite (the plant
        is reset then anyway). The usual block, where the bank's command timeout has nothing to do and no
        source's freshness ends (EscBank.tick_quiet_until, ActuatorMux.steady), has this tick's commands
        throughout: the bank's tick and the mux then run once, at its last tick, which leaves the state
        the calls of every tick would (tests/vehicle_sim/test_fused_span.py holds the tick-by-tick form)."""
        core = self.core
        per, t0 = core.period_us, core.t_us
        most = fused.span(self.lockstep_every - k_in)
        if end_us is not None:  # the run ends there (the plain loop's condition)
            most = min(most, (end_us - t0 + per - 1) // per)
        esc, mux = self.esc, self.mux
        m = 1
        while m < most:  # the limits of time alone
            t_us = t0 + m * per
            t_s = t_us * 1e-6  # (the core's t_s at that tick, as the plain way computes it)
            if (
                k_in + m - 1 >= release  # the previous tick sends: this one starts a new write
                or not t_us % 100_000
                or t_s >= self._status_next_sim - 1e-9  # the previous tick's step would print the status
                or (esc is not None and (self._telem_period <= 0 or t_s + 1e-9 >= self._telem_next))
            ):
                break
            m += 1
        if m == 1:
            return 1
        last_s = (t0 + (m - 1) * per) * 1e-6
        quiet_until = getattr(esc, "tick_quiet_until", None)
        if quiet_until is not None and mux.steady(t0 * 1e-6, last_s, esc.raw_command_count):
            if last_s < quiet_until():
                # the bank's command timeout has nothing to do up to the last tick and no source's freshness
                # ends there: every tick's commands are this one's (the plant's); the last tick's call leaves
                # what the calls of them all would (the bank's clock, the mux's source)
                self._unwaited_commands(esc_tick, last_s)
                return m
        cb = core.cmd_bytes
        most, m = m, 1
        while m < most:  # the commands tick by tick (the bank's tick run for each, as the plain way would)
            cmds = self._unwaited_commands(esc_tick, (t0 + m * per) * 1e-6)
            if cmds.dtype != np.float64 or cmds.tobytes() != cb:
                break
            m += 1
        return m

    def _run_lockstep(self, end_us: int | None) -> None:
        # long: one pass per tick of the lockstep protocol (sense, send, wait, CAN, step), clocks inline,
        # read top to bottom as the protocol; split, each stage would cost a call per tick
        core = self.core
        every = self.lockstep_every
        # CPU s per stage (hil bench), read on the lockstep periods of a sample grid only: the thread CPU
        # clock is a system call (~0.5 us), five per tick would cost more than some of the stages. What a
        # clock read costs is taken off each interval (else the sampled periods, scaled up, overstate it)
        st = self.lockstep_stages_s = dict.fromkeys(LOCKSTEP_STAGES, 0.0)
        self._clock_probe_s = 0.0  # sum over the timed ticks of one clock read's cost, read in place
        window = STAGE_SAMPLE_PERIODS * every  # ticks: the first lockstep period of each window is timed
        # pipelined (module doc): no CAN frame goes out between two waited steps, only the command timeout
        # runs; the bank publishes what fell due meanwhile at the next waited step, right after the answer
        piped = every > 1 and self.pipeline != "off"
        release = self._release()  # (asked again when a client connects: the pair may have been pinned)
        esc_tick = self._unwaited_esc_tick(piped)
        # the usual unwaited tick in one compiled call (vehicle_sim.fused_tick; pipelined only: there the
        # ESC bank's tick does not read the bus and no CAN node is polled, so its commands can be known first)
        fused = self._fused if piped and core.plain_tick else None  # (a wrapper set since: the plain way)
        # a waited IMU-only or control tick's sensing and framing in one compiled call (FusedTick.sense),
        # where no command port can start a fault while we wait (it would freeze the sample sense() keeps)
        senses = self._fused if core.plain_tick and self.control is None else None
        board = core.faults
        cap = self.speed_cap
        while not self._stop and (end_us is None or core.t_us < end_us):
            if self._new_client:
                self._new_client = False
                release = self._release()
            if cap is not None and (core.t_us // core.period_us) % every == 0:
                self._hold_back(cap.delay(core.t_s, time.monotonic()))
            timed = (core.t_us // core.period_us) % window < every
            pc = time.thread_time if timed else float  # float() is 0.0: no clock read
            self._stage_ticks[0] += 1
            self._stage_ticks[1] += timed
            t0 = pc()
            k_in = (core.t_us // core.period_us) % every
            waits = every == 1 or k_in == 0
            if (
                fused is not None
                and not waits
                and core.t_us % 100_000  # (the command port's ticks: the plain way)
                and board.revision == self._fault_rev
                and not self._free_running
            ):
                # the ESC bank's tick and the commands first (they read neither the plant nor the sensors;
                # run again, the plain way does the same), then, if fusable, this tick and the next ones
                # (up to the waited one) in one compiled call
                now = core.t_s
                cmds = self._unwaited_commands(esc_tick, now)
                if fused.ready(cmds):
                    self._log()
                    m = (
                        1
                        if self.truth_log is not None
                        else self._fused_span(fused, esc_tick, k_in, release, end_us)
                    )
                    t1 = pc()
                    done, ok = fused.run(m, hold=k_in + m - 1 < release)
                    self.counters.steps += done - 1
                    self._stepped(ok)
                    self.counters.fused_steps += done
                    self._stage_ticks[0] += done - 1
                    self._stage_ticks[1] += (done - 1) * timed
                    self._status()
                    if timed:  # fused: sense, send and step all in "step"
                        t2 = pc()
                        st["can"] += t1 - t0
                        st["step"] += t2 - t1
                        self._clock_probe_s += pc() - t2
                    continue
            if (
                senses is not None
                and waits
                and board.revision == self._fault_rev
                and not self._free_running
                and senses.senses()
            ):  # the plain sense() and send_frame's outcome, known (FusedTick.senses): one compiled call
                frame = None
                senses.sense()
                self._log()
                t1 = pc()
                self.hil.flush()
                t2 = pc()
            else:
                frame, truth, truth_due = core.sense()
                self._sync_faults()
                self._log()
                if self._free_running and self.hil is not None and self.hil.connected:
                    self._free_run_tick(frame, truth, truth_due)  # (no client: wait for one, as below)
                    continue
                t1 = pc()
                # pipelined: the unwaited ticks go out from tick `release` on (the autopilot works on them
                # while we step on); else the ticks nobody waits for go out with the next waited one, together
                self._send(frame, truth, truth_due, hold=not (waits or (piped and k_in >= release)))
                t2 = pc()
            if timed:
                st["sense"] += t1 - t0
                st["send"] += t2 - t1
            answer = None
            if self.hil is not None and not waits:
                # no wait: the answer (if any) is read and skipped at the next waited step
                now = core.t_s
                if self.esc is not None:
                    # the command timeout and the due esc.Status only: nothing the autopilot sends between
                    # two waited steps must be read at once (it is read at the next one)
                    esc_tick(now)
                    self.mux.can_count(self.esc.raw_command_count, now)
                if core.t_us % 100_000 == 0:  # the command port, ten times per sim second
                    self._poll_control()
                t3 = pc()
                self._apply_and_step(now, nodes=not piped)  # pipelined: CAN nodes at waited steps only
                self._status()
                if timed:
                    st["can"] += t3 - t2
                    t4 = pc()
                    st["step"] += t4 - t3
                    self._clock_probe_s += pc() - t4
                continue
            if self.hil is not None:
                answer = self._wait_answer(core.t_us, frame)
                if answer is None:  # stopped while waiting
                    break
                if answer is _FREE_RUN:  # the client will not answer yet: this step was sent, step on
                    self.out(f"lockstep: no answer from the client yet at t={core.t_s:.3f}s: free-run "
                             "until its first answer")  # fmt: skip
                    self._free_running = True
                    self._free_until_us = core.t_us
                    self.counters.free_run_steps += 1
                    self._apply_and_step(core.t_s)
                    self._status()
                    continue
                if ls.can_sent(answer.flags) and self.esc is not None and not core.faults.bus_off:
                    target = self._raw_seen + 1
                    if not self.esc.wait_raw_commands(target, self.can_wait_s):
                        self.counters.can_wait_misses += 1
                        self.counters.lockstep_misses += 1
                    self._raw_seen = self.esc.raw_command_count
            t3 = pc()
            # lockstep freshness runs on sim time: a command of this very step is fresh
            now = core.t_s
            if self.esc is not None:
                if self.hil is not None and self._read_in_wait:  # the bus was read after the answer came
                    self.esc.poll(now, read=False)
                else:
                    self.esc.poll(now)
                self.mux.can_count(self.esc.raw_command_count, now)
            if self.hil is not None:
                self.mux.mavlink(answer.controls, now)
            t4 = pc()
            self._apply_and_step(now)
            self._status()
            if timed:
                self._stage_ticks[2] += 1
                st["wait"] += t3 - t2
                st["can"] += t4 - t3
                t5 = pc()
                st["step"] += t5 - t4
                self._clock_probe_s += pc() - t5
