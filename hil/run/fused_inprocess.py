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
"""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.core import AutopilotCore
from autopilot.estimation.kernels import imu_intake_nomag
from autopilot.estimation.navigation import NavigationEstimator
from bridge.mavlink.hil_contract import imu_on_wire
from hil.run.sim_side import ScenarioSimCore
from vehicle_sim.physics.dynamics import Plant, run_truth
from vehicle_sim.sensors.imu import ImuSample, imu_tick
from vehicle_sim.simulator import SimulatorCore


@njit(cache=True, fastmath=False)
def imu_intake_advance(z, k0, t0_us, period_us, m, st, tv, wire, s, y, c, nsteps, dt, prm, out, imu, w):
    """m IMU-only ticks from t0_us, each: imu[0:9] = the IMU sample at t = t_us * 1e-6 s of the kept truth
    tv (nu tv[7:13], specific force tv[13:16]; no magnetometer: the last mag again) from the draws z[k:];
    w = imu through float32 (wire) or imu itself; the estimator's intake of w[0:3], w[3:6] at t on its
    state s; then nsteps RK4 steps of y (which also write the next tick's truth into out, of which tv is a
    view). Stops at a tick whose sample the intake refuses (sampled, not taken, not advanced: w holds it).
    Returns (first unused draw, ticks fully done, the last tick sampled was taken)."""
    k = k0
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
    est = core.estimator
    inner = getattr(est, "_est", None)  # hil.run.inprocess.TruthFeedback forwards update_imu to it
    if inner is not None and getattr(est.update_imu, "__self__", None) is inner:
        est = inner
    if not isinstance(est, NavigationEstimator):
        return None
    if getattr(est.update_imu, "__func__", None) is not NavigationEstimator.update_imu:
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
        self.imu = np.empty(9)  # the last fused tick's IMU sample (accel, gyro, mag), scratch
        self.w = np.empty(9)  # ... as the estimator took it
        self.ticks = 0  # ticks done fused (for the tests and the bench)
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
        for wire in (True, False):
            imu_intake_advance(np.zeros(64), 0, 4000, 4000, 1, st.copy(), tv, wire, s, y, c, 1, dt, prm, out,
                               np.empty(9), np.empty(9))  # fmt: skip

    def span(self, cmds: np.ndarray | None, end_us: int) -> int:
        """How many ticks from the core's time on (before end_us) can be fused, 0 when the tick at the core's
        time cannot (module doc). cmds: the commands the loop hands set_commands every tick (None: a loop
        that calls it only after a control step). Changes nothing."""
        sim, core = self.sim, self.core
        t_us, per = sim.t_us, sim.period_us
        sensors = sim.sensors
        lim = min(sensors.slow_next_us, sim.truth_gate.next_us, end_us)
        if t_us != self._gi.next_us or t_us >= lim or not sim.faults.idle:
            return 0
        plant = sim.plant
        if not plant.kept_steps(per * 1e-6):
            return 0
        if cmds is not None:
            cb = sim.cmd_bytes  # equal bits: set_commands would change nothing (as FusedTick.ready)
            if cmds.dtype != np.float64 or cmds.tobytes() != cb or plant.truth_arrays()[1].tobytes() != cb:
                return 0
        events = self._events
        if events is not None and (t_us < sim.start_us or not events.quiet(plant)):
            return 0
        _, draws, n_max = self._imu.kernel_state()
        most = min((lim - t_us + per - 1) // per, draws.fits(n_max))
        n = 0
        may_be_due = core.control_step_may_be_due
        while n < most and not may_be_due((t_us + n * per) * 1e-6):
            n += 1
        return n

    def run(self, ticks: int) -> int:
        """``ticks`` ticks (after ``span``), each: the IMU sample, its intake, advance one period. Returns the
        ticks done; a tick whose sample the estimator's intake refused is finished here the plain way (its
        sample to core.on_imu, then the loop's advance) and counted."""
        sim = self.sim
        plant = sim.plant
        per = sim.period_us
        t_us = sim.t_us
        n = plant.kept_steps(per * 1e-6)
        y, c, dt, prm, out, tv = plant.truth_arrays()
        st, draws, n_max = self._imu.kernel_state()
        z, i = draws.ahead(n_max)  # refilled as the plain first tick would (span: the others fit)
        w = self.w
        k, done, taken = imu_intake_advance(
            z, i, t_us, per, ticks, st, tv, self.wire, self.est._s, y, c, n, dt, prm, out, self.imu, w
        )
        draws.skip_to(k)
        sampled = done + (not taken)  # ticks whose IMU sample was drawn
        self._gi.next_us = t_us + sampled * per
        tl = t_us + (sampled - 1) * per  # the last sampled tick
        sim.faults.update(tl * 1e-6)  # FaultBoard.quiet's clock at that tick (idle: nothing else)
        v = self.imu.copy()
        sim.faults.keep_imu(ImuSample(tl * 1e-6, v[0:3], v[3:6], v[6:9], False, True))  # as sense does
        events = self._events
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
