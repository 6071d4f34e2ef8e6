"""The in-process loops' IMU-only ticks in one compiled call: IMU sample, estimator intake, physics.

At 250 Hz IMU / 50 Hz control, 4 of 5 ticks of an in-process loop (hil.run.inprocess.run_inprocess, the
bench loop hil.commands.bench.run_inprocess) only sample the IMU, hand the sample to the estimator and
advance the physics one tick. The plain way builds the truth vector, ImuSample, SensorFrame and views nobody
keeps and makes ~4 compiled and ~40 Python calls a tick. ``FusedImuTicks.run`` does a block of such ticks
in one compiled call (``imu_intake_advance``) over the arrays the owners keep, the same kernels in the same
order: the IMU sample of the plant's kept truth (vehicle_sim.sensors.imu.imu_tick on the IMU's pre-drawn
NormalStream), optionally through HIL_SENSOR's float32 fields (bridge.mavlink.hil_contract.imu_on_wire, as
the runner feeds it), the estimator's IMU intake of a sample without magnetometer on its state array
(autopilot.estimation.kernels.imu_intake_nomag, what NavigationEstimator.update_imu runs), and the tick's
RK4 steps with the next tick's truth (vehicle_sim.physics.dynamics.run_truth). So the same bits
(tests/hil/run/test_fused_inprocess.py: the plain loop as the oracle).

It runs only where the plain tick's outcome is known (``span`` > 0; else the loop takes the plain tick):
the rigid-body Plant holding its kept truth, no fault active or scheduled, no event that could fire or
change the environment (EventRunner.quiet), only the IMU due (no magnetometer, pressure, fix, GPS or truth
gate: the conditions vehicle_sim.fused_tick.FusedTick.ready reads, on the same accessors), the commands the
plant holds being the loop's (so its set_commands would change nothing), no control step due, and the
estimator a NavigationEstimator whose update_imu and the core's on_imu are the plain ones. A block stops
where the IMU's draw stream would refill (so it refills where the plain way does: NormalStream.fits). When
the estimator's intake refuses a sample (not its regular case: a gap, a non-finite value), the kernel stops
before that tick's physics and the tick is finished the plain way (the sample handed to on_imu, which takes
its general path or raises as the plain loop would, then the loop's advance).

The tick after a block, the control instant at 50 Hz (IMU and pressure due, the magnetometer too or not,
no fix or GPS), is sensed in a second compiled call (``instant_intake``) when the pressure sensor is the
usual one (water, no lever arm: vehicle_sim.sensors.pressure.water_sample): its pressure and IMU samples
(the magnetometer's body field R^T m_ned stays numpy's product, Imu.mag_body, between the two calls: BLAS's
rounding is not a kernel's), through float32 for the runner, then the estimator's IMU and pressure intakes
(AutopilotCore.on_imu then on_pressure's kernels); the gates, the fault board's kept samples and the truth
gate as the plain sense leaves them. The loop then runs that tick's control step, commands and advance
(``sensed``). A refused intake is finished the plain way (core.on_imu / on_pressure); a pressure the plain
sensor would raise for (a quantisation quotient that is not finite) leaves the tick to the plain loop.

That tick's advance (after its control step sets the commands) is the next block's: ``span(..., after=True)``
asks, before the loop's advance, whether the ticks after it can be fused, and ``run`` then starts the block's
call with that advance's RK4 steps (run_truth, the plant's step count of the last advance: Plant.held_steps,
the kept truth written anew by them: Plant.ran_truth; its events update quiet, its clock said with
``passed``). Where the next tick is not fused the loop advances the plain way.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.core import AutopilotCore
from autopilot.estimation.kernels import imu_intake_mag, imu_intake_nomag, pressure_intake
from autopilot.estimation.navigation import NavigationEstimator
from bridge.mavlink.hil_contract import imu_on_wire, pressure_on_wire
from hil.run.sim_side import ScenarioSimCore
from vehicle_sim.physics.dynamics import Plant, run_truth
from vehicle_sim.sensors.imu import ImuSample, imu_tick
from vehicle_sim.sensors.pressure import PressureSample, water_sample
from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.simulator import SimulatorCore


@njit(cache=True, fastmath=False)
def imu_intake_advance(z, k0, t0_us, period_us, m, st, tv, wire, s, y, c, n0, nsteps, dt, prm, out, imu, w):
    """First n0 RK4 steps of y (the previous tick's advance, when n0 > 0: the truth of tv rewritten), then
    m IMU-only ticks from t0_us, each: imu[0:9] = the IMU sample at t = t_us * 1e-6 s of the kept truth
    tv (nu tv[7:13], specific force tv[13:16]; no magnetometer: the last mag again) from the draws z[k:];
    w = imu through float32 (wire) or imu itself; the estimator's intake of w[0:3], w[3:6] at t on its
    state s; then nsteps RK4 steps of y (which also write the next tick's truth into out, of which tv is a
    view). Stops at a tick whose sample the intake refuses (sampled, not taken, not advanced: w holds it).
    Returns (first unused draw, ticks fully done, the last tick sampled was taken)."""
    k = k0
    if n0 > 0:
        run_truth(y, c, n0, dt, prm, out)
    for j in range(m):
        t = (t0_us + j * period_us) * 1e-6
        k = imu_tick(z, k, t, False, st, tv[13:16], tv[7:13], st[3], imu)
        if wire:
            imu_on_wire(imu[0:3], imu[3:6], imu[6:9], w)
        else:
            for i in range(9):
                w[i] = imu[i]
        if not imu_intake_nomag(s, w[0:3], w[3:6], t):
            return k, j, False
        run_truth(y, c, nsteps, dt, prm, out)
    return k, m, True


@njit(cache=True, fastmath=False)
def instant_intake(z, k, t, with_mag, st, tv, mb, wire, s, pz, pk, pprm, imu_timeout, scr) -> tuple:
    """The sense and the estimator's intakes of an IMU + pressure instant at t (s) of the kept truth tv:
    the pressure sample of the body origin's depth tv[2] from the draws pz[pk:] (pw[0:2]: pressure Pa,
    temperature; vehicle_sim.sensors.pressure.water_sample), the IMU sample (imu[0:9], with the
    magnetometer of mag_body mb when with_mag) from the draws z[k:], both through HIL_SENSOR's float32
    fields (wire: w, pw[2]; else their float64), then the intakes as AutopilotCore.on_imu then on_pressure
    run them (autopilot.estimation.kernels). Returns (first unused IMU draw, code): 0 both taken; 1 nothing
    done (the quantisation's quotient is not finite: the plain tick raises for it); 2 sampled, the IMU
    intake refused (neither taken); 3 sampled, the IMU taken, the pressure refused. scr (21): imu, w, pw
    (one array argument: each costs the call ~0.1 us)."""
    imu, w, pw = scr[0:9], scr[9:18], scr[18:21]
    if not water_sample(pz, pk, tv[2], pprm, pw):
        return k, 1
    k = imu_tick(z, k, t, with_mag, st, tv[13:16], tv[7:13], mb, imu)
    if wire:
        imu_on_wire(imu[0:3], imu[3:6], imu[6:9], w)
        pw[2] = pressure_on_wire(pw[0])
    else:
        for i in range(9):
            w[i] = imu[i]
        pw[2] = pw[0]
    if with_mag:
        took = imu_intake_mag(s, w[0:3], w[3:6], w[6:9], t)
    else:
        took = imu_intake_nomag(s, w[0:3], w[3:6], t)
    if not took:
        return k, 2
    if not pressure_intake(s, t, pw[2], imu_timeout):
        return k, 3
    return k, 0


# the tick's methods a fused tick stands for: SimulatorCore's own, or ScenarioSimCore's (warm-up hold, events)
_TICK_METHODS = {
    "sense": (SimulatorCore.sense, ScenarioSimCore.sense),
    "advance": (SimulatorCore.advance, ScenarioSimCore.advance),
    "set_commands": (SimulatorCore.set_commands,),
}


def _plain_sim(sim) -> bool:
    """sim's tick is one this module knows: a rigid-body Plant, SimulatorCore's or ScenarioSimCore's tick
    methods (no wrapper put on the instance, none changed by a subclass: SimulatorCore.plain_tick)."""
    if not isinstance(sim.plant, Plant) or not vars(sim).get("plain_tick", True):
        return False
    if not (sim.plain_tick or isinstance(sim, ScenarioSimCore)):
        return False
    return all(getattr(getattr(sim, n), "__func__", None) in fs for n, fs in _TICK_METHODS.items())


def _plain_estimator(core) -> NavigationEstimator | None:
    """The NavigationEstimator whose update_imu core.on_imu reaches plainly (through TruthFeedback's
    forwarding too), or None when a layer on the way is not the plain one."""
    if getattr(core.on_imu, "__func__", None) is not AutopilotCore.on_imu:
        return None
    if getattr(core.on_pressure, "__func__", None) is not AutopilotCore.on_pressure:
        return None
    est = core.estimator
    inner = getattr(est, "_est", None)  # hil.run.inprocess.TruthFeedback forwards the intakes to it
    if (
        inner is not None
        and getattr(est.update_imu, "__self__", None) is inner
        and getattr(est.update_pressure, "__self__", None) is inner
    ):
        est = inner
    if not isinstance(est, NavigationEstimator):
        return None
    for name in ("update_imu", "update_pressure"):
        if getattr(getattr(est, name), "__func__", None) is not getattr(NavigationEstimator, name):
            return None
    return est


class FusedImuTicks:
    """The fused IMU-only ticks of one SimulatorCore (or ScenarioSimCore: its events) and AutopilotCore in
    an in-process loop (module doc). ``make`` returns None when the parts are not the ones it knows (another
    plant, estimator or core: the plain ticks only). wire: the sample goes to the estimator through float32
    (the runner's HIL_SENSOR values) or as the simulator's float64 (the bench loop)."""

    def __init__(self, sim, core, est: NavigationEstimator, wire: bool) -> None:
        self.sim, self.core, self.est, self.wire = sim, core, est, bool(wire)
        self._gi = sim.sensors.imu_gate
        self._imu = sim.sensors.imu
        self._events = getattr(sim, "events", None)
        self._pprm, self._pdraws = sim.sensors.pressure.kernel_state()
        self._scr = np.empty(21)  # scratch, instant_intake's scr: the three below
        self.imu = self._scr[0:9]  # the last fused tick's IMU sample (accel, gyro, mag)
        self.w = self._scr[9:18]  # ... as the estimator took it
        self.pw = self._scr[18:21]  # the instant's pressure (Pa), temperature (degC), the pressure taken (Pa)
        self.ticks = 0  # IMU-only ticks done fused (for the tests and the bench)
        self.instants = 0  # IMU + pressure instants sensed fused
        self.heads = 0  # blocks begun with the previous tick's advance (span after)
        # span's answer: whether the tick after its IMU-only ticks is an IMU + pressure instant run() senses
        # (None: not one; else whether the magnetometer is due); run's: whether it did (sensed)
        self._instant: bool | None = None
        self._left_us = -1  # an instant _sense_instant left to the plain tick (its pressure would raise)
        self.sensed = False
        self._pending = 0  # span after's: the RK4 steps of the advance run starts with
        self._warm()

    @staticmethod
    def make(sim, core, wire: bool) -> FusedImuTicks | None:
        if not _plain_sim(sim):
            return None
        est = _plain_estimator(core)
        return None if est is None else FusedImuTicks(sim, core, est, wire)

    def _warm(self) -> None:
        """Load (or compile) the kernel with arrays of the real ones' types (copies: nothing changes)."""
        y, c, dt, prm, out, _ = self.sim.plant.truth_arrays()
        y, c, out = y.copy(), c.copy(), out.copy()
        n = c.shape[0]
        st, _, _ = self._imu.kernel_state()
        tv = out[n + 6 : n + 6 + 16]
        s = self.est._s.copy()
        pz = np.zeros(4)
        pprm = self._pprm if self._pprm is not None else np.zeros(6)
        for wire in (True, False):
            imu_intake_advance(np.zeros(64), 0, 4000, 4000, 1, st.copy(), tv, wire, s, y, c, 1, 1, dt, prm,
                               out, np.empty(9), np.empty(9))  # fmt: skip
            for with_mag in (True, False):
                instant_intake(np.zeros(64), 0, 0.008, with_mag, st.copy(), tv, np.zeros(3), wire, s, pz, 0,
                               pprm, 0.1, np.empty(21))  # fmt: skip

    def span(self, cmds: np.ndarray | None, end_us: int, after: bool = False) -> int:
        """How many ticks from the core's time on (before end_us) can be fused, 0 when the tick at the core's
        time cannot (module doc): IMU-only ticks, then maybe the IMU + pressure instant after them (run
        senses it). cmds: the commands the loop hands set_commands every tick (None: a loop that calls it
        only after a control step). after: the tick at the core's time has been sensed and its commands set,
        only its advance is left: the ticks counted are the ones after it, and run starts with that advance
        (its RK4 steps at the head of the block's call: the advance the plain loop would make, the plant's
        step count known and its kept truth written anew by them; at least one IMU-only tick after it, else
        0: the loop's own advance). Changes nothing."""
        sim, core = self.sim, self.core
        self._instant = None
        self._pending = 0
        per = sim.period_us
        t_us = sim.t_us + per if after else sim.t_us
        sensors = sim.sensors
        lim = min(sensors.slow_next_us, sim.truth_gate.next_us, end_us)
        if t_us != self._gi.next_us or t_us >= end_us or not sim.faults.idle:
            return 0
        plant = sim.plant
        if after:
            steps = plant.held_steps(per * 1e-6) if plant.keep_truth else 0
        else:
            steps = plant.kept_steps(per * 1e-6)
        if not steps:
            return 0
        if cmds is not None:
            cb = sim.cmd_bytes  # equal bits: set_commands would change nothing (as FusedTick.ready)
            if cmds.dtype != np.float64 or cmds.tobytes() != cb or plant.truth_arrays()[1].tobytes() != cb:
                return 0
        events = self._events
        if events is not None and (sim.t_us < sim.start_us or not events.quiet(plant)):
            return 0  # (quiet: the pending advance's update too, which changes nothing but its clock)
        _, draws, n_max = self._imu.kernel_state()
        fits = draws.fits(n_max)
        most = min((lim - t_us + per - 1) // per, fits)  # <= 0 when the tick at t_us is not IMU-only
        n = 0
        may_be_due = core.control_step_may_be_due
        while n < most and not may_be_due((t_us + n * per) * 1e-6):
            n += 1
        if after:
            if not n:
                return 0
            self._pending = steps
        # the tick after them: an IMU + pressure instant (its sample's draws fitting too) when the usual
        # pressure sensor is the one due, no fix or GPS; the sense and intakes only (the control step, the
        # commands and the advance stay the loop's)
        tc = t_us + n * per
        inst = None
        if tc < end_us and n < fits and self._pprm is not None and tc != self._left_us:
            inst = sensors.imu_pressure_instant(tc)  # the IMU on time there: on time now, n on-time ticks
        self._instant = inst
        return n + (inst is not None)

    def run(self, ticks: int) -> int:
        """``ticks`` ticks (after ``span``): the IMU-only ones, each the IMU sample, its intake, advance one
        period, then the instant span found, sensed and taken by the estimator (``sensed`` True: the loop
        runs that tick's control step, commands and advance). Returns the IMU-only ticks done; one whose
        sample the estimator's intake refused is finished here the plain way (its sample to core.on_imu,
        then the loop's advance) and counted, and the instant is not sensed then (nor when its pressure
        would raise: the loop's plain tick samples it)."""
        inst = self._instant
        self.sensed = False
        m = ticks - (inst is not None)
        done = self._imu_ticks(m) if m else 0
        if inst is not None and done == m:
            self.sensed = self._sense_instant(inst)
        if m and not self.sensed:  # the fault board's clock and kept sample as of the block's last tick
            t = self._last_us * 1e-6
            self.sim.faults.update(t)  # FaultBoard.quiet's clock at that tick (idle: nothing else)
            v = self.imu.copy()
            self.sim.faults.keep_imu(ImuSample(t, v[0:3], v[3:6], v[6:9], False, True))  # as sense does
        return done

    def _imu_ticks(self, ticks: int) -> int:
        """run's IMU-only ticks (the fault board's clock and kept sample left to run: an instant sensed
        after them sets its own)."""
        sim = self.sim
        plant = sim.plant
        per = sim.period_us
        p = self._pending  # the steps of the advance left at the core's time (span after), or 0
        self._pending = 0
        t_us = sim.t_us + per if p else sim.t_us  # the first IMU-only tick
        n = plant.held_steps(per * 1e-6)
        y, c, dt, prm, out, tv = plant.truth_arrays()
        st, draws, n_max = self._imu.kernel_state()
        z, i = draws.ahead(n_max)  # refilled as the plain first tick would (span: the others fit)
        w = self.w
        k, done, taken = imu_intake_advance(
            z, i, t_us, per, ticks, st, tv, self.wire, self.est._s, y, c, p, n, dt, prm, out, self.imu, w
        )
        draws.skip_to(k)
        sampled = done + (not taken)  # ticks whose IMU sample was drawn
        self._gi.next_us = t_us + sampled * per
        tl = self._last_us = t_us + (sampled - 1) * per  # the last sampled tick (its sample in self.imu)
        events = self._events
        if p:  # the advance left: its quiet update (before its steps: the last one when no tick is done)
            if events is not None and not done:
                events.passed(plant.t)
            plant.ran_truth(p)
            sim.t_us = t_us
            self.heads += 1
        if done:
            if events is not None:
                plant.count_steps((done - 1) * n)
                events.passed(plant.t)  # the quiet update before the last done tick's steps
                plant.count_steps(n)
            else:
                plant.count_steps(done * n)
            sim.t_us = t_us + done * per
        self.ticks += done
        if not taken:  # the refused sample the plain way (general path or its error), then the tick's advance
            wv = w.copy()
            self.core.on_imu(tl * 1e-6, wv[0:3], wv[3:6], None)
            sim.advance()
            done += 1
        return done

    def _sense_instant(self, with_mag: bool) -> bool:
        """The IMU + pressure instant at the core's time (span's), as the plain tick's sense and feed: the
        samples (the magnetometer when with_mag), the gates stepped, the fault board's clock and kept
        samples, the truth gate, the intakes (a refused one the plain way: core.on_imu / on_pressure).
        False, nothing done: the pressure would raise (the loop's plain tick samples it)."""
        sim = self.sim
        t_us = sim.t_us
        t = t_us * 1e-6
        tv = sim.plant.truth_arrays()[5]
        st, draws, n_max = self._imu.kernel_state()
        z, i = draws.ahead(n_max)
        pz, pk = self._pdraws.ahead(2)
        mb = self._imu.mag_body(tv[3:7]) if with_mag else self._imu.no_mag()
        imu, w, pw = self.imu, self.w, self.pw
        k, code = instant_intake(
            z, i, t, with_mag, st, tv, mb, self.wire, self.est._s, pz, pk, self._pprm,
            float(self.est.timeouts["imu"]), self._scr,
        )  # fmt: skip
        if code == 1:
            self._left_us = t_us  # span leaves this tick to the loop's plain sense
            return False
        draws.skip_to(k)
        self._pdraws.skip_to(pk + 2)
        sensors = sim.sensors
        sensors.due_slow(t_us)  # the IMU, the pressure and with_mag the magnetometer (span asked)
        v = imu.copy()
        p, temp = pw[0:2].tolist()
        frame = SensorFrame(
            t_us, ImuSample(t, v[0:3], v[3:6], v[6:9], with_mag, True), PressureSample(t, p, temp)
        )
        faults = sim.faults
        faults.quiet(t)  # as sense (idle: its clock)
        faults.filter_frame(frame)  # no fault: the samples kept
        gate = sim.truth_gate
        if t_us >= gate.next_us:
            gate.due(t_us)
        self.instants += 1
        if code == 2:  # the IMU sample refused by the intake: the plain calls, the general path
            wv = w.copy()
            self.core.on_imu(t, wv[0:3], wv[3:6], wv[6:9] if with_mag else None)
        if code >= 2:
            self.core.on_pressure(t, float(pw[2]))
        return True
