"""The lockstep simulator's usual unwaited ticks in one compiled call: IMU samples, HIL_SENSORs, physics.

With ``lockstep_every`` N > 1 the simulator runs N - 1 ticks per lockstep period that nobody waits for; at
250 Hz IMU / 50 Hz control those are IMU-only ticks (the magnetometer, pressure, truth and fix rates fall
on the waited tick). The plain path spends ~12 us per such tick (in process, of which ~4.3 us is the RK4
kernel) plus ~7 us of the loop's layers, mostly on objects nothing reads (Truth, ImuSample, SensorFrame and
their arrays), layer checks that are all "no" (faults, rate gates, fresh commands) and three compiled calls.
``FusedTick.run`` does the same work for a block of such ticks (up to the waited one) in one compiled call
(``imu_frames_advance``, ~6.2 us a tick) over the arrays the owners already keep: the IMU sample of the kept
truth (vehicle_sim.sensors.imu.imu_tick, the pre-drawn NormalStream draws), its HIL_SENSOR framed into the
HIL server's outgoing buffer (bridge.mavlink.hil_frames.encode_hil_sensor) and the RK4 steps with the next
tick's truth and the state check (vehicle_sim.physics.dynamics.run_truth, state_finite). The same kernels on
the same arrays in the same order, so the same bits (tests/vehicle_sim/test_fused_tick.py holds the plain
path as the oracle).

It runs only where the plain path's outcome is known (``ready`` and ``span`` say so; else the loop takes the
plain path): the rigid-body Plant holding its kept truth, no fault active or scheduled and the board
unchanged, only the IMU due (no magnetometer, pressure, fix, GPS, truth), a connected HilServer whose leak
probe is not due, commands equal, bit for bit, to what the plant holds (the ESC bank only reads the bus at
waited ticks, so they change there), and a block stops where the IMU's draw stream would refill (so it
refills where the plain way does). The loop (SimulatorLoop._fused_span) adds its own limits: the command
port's, status and telemetry ticks, one write per block.

A waited IMU-only tick (every tick with ``lockstep_every`` 1, PX4's lockstep: 4 of 5 at 250 Hz IMU / 50 Hz
rest) cannot run whole: its physics waits for the answer. ``FusedTick.sense`` does its sensing and framing
in one compiled call (``imu_frame``, the first half of the unwaited tick's kernel) where ``senses`` says the
plain sense() and send_frame would do just that (``ready``'s conditions without the commands); the loop then
sends the bytes and steps the plain way after the answer.

The owners hand out their arrays through one accessor each, once per block: the plant's
``truth_steps``/``count_steps``, the IMU's ``kernel_state`` with its NormalStream's ``ahead``/``skip_to``/
``fits``, the HIL server's ``sensor_block``/``end_block``/``leak_due_us``, the suite's ``imu_gate`` and
``slow_next_us``, the core's ``truth_gate`` and ``cmd_bytes``, the fault board's ``idle``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bridge.mavlink.hil_contract import IMU_BITS
from bridge.mavlink.hil_frames import PLANS, encode_hil_sensor
from vehicle_sim.faces.px4_hil import SENSOR_PLAN, HilServer
from vehicle_sim.physics.dynamics import NX, Plant, run_truth, state_finite
from vehicle_sim.sensors.imu import ImuSample, imu_tick
from vehicle_sim.sensors.suite import SensorFrame


@njit(cache=True, fastmath=False)
def imu_frame(z, k, t_us, st, tv, buf, pos, plans, plan, seq, sysid, compid, pfields, bits, imu):
    """One IMU-only tick's sensing and framing: imu[0:9] = the IMU sample at t_us of the kept truth tv (nu
    tv[7:13], specific force tv[13:16]; no magnetometer: the last mag again) from the draws z[k:], its
    HIL_SENSOR (PLANS row plan, header seq/sysid/compid, pfields, bits) framed at buf[pos]. Returns (first
    unused draw, the frame's end or -1 when it cannot be framed)."""
    k = imu_tick(z, k, t_us * 1e-6, False, st, tv[13:16], tv[7:13], st[3], imu)
    end = encode_hil_sensor(
        buf, pos, plans, plan, seq, sysid, compid, t_us, imu[0:3], imu[3:6], imu[6:9], pfields, bits
    )
    return k, end


@njit(cache=True, fastmath=False)
def imu_frames_advance(
    z, k0, t0_us, period_us, m, st, tv, buf, pos, plans, plan, seq, sysid, compid, pfields, bits, y, c,
    nsteps, dt, prm, out, imu,
):  # fmt: skip
    """m IMU-only ticks from t0_us, each: its IMU sample and HIL_SENSOR at buf[pos] (imu_frame), then
    nsteps RK4 steps of y (which also write the next tick's truth into out, of which tv is a view) and the
    state check.
    Stops after a tick whose state is not finite or whose frame cannot be framed (imu then holds its sample).
    Returns (first unused draw, buffer end, ticks done, state finite, last frame framed)."""
    k = k0
    for j in range(m):
        t_us = t0_us + j * period_us
        k, end = imu_frame(z, k, t_us, st, tv, buf, pos, plans, plan, seq, sysid, compid, pfields, bits, imu)
        run_truth(y, c, nsteps, dt, prm, out)
        ok = state_finite(y, NX)
        if end >= 0:
            pos = end
        if end < 0 or not ok:
            return k, pos, j + 1, ok, end >= 0
    return k, pos, m, True, True


class FusedTick:
    """The fused unwaited tick of one SimulatorCore and HilServer (module doc). ``make`` returns None when
    the parts are not the ones it knows (another plant or HIL face: the plain path only)."""

    def __init__(self, core, hil: HilServer) -> None:
        self.core, self.hil = core, hil
        sensors = core.sensors
        self._imu = sensors.imu
        self._gi = sensors.imu_gate
        self.imu = np.empty(9)  # the last fused tick's IMU sample (accel, gyro, mag), scratch
        self._t_us = 0  # the time of the last ``sense``
        self._warm()

    @staticmethod
    def make(core, hil) -> FusedTick | None:
        if isinstance(hil, HilServer) and isinstance(core.plant, Plant):
            return FusedTick(core, hil)
        return None

    def _warm(self) -> None:
        """Load (or compile) the kernels with arrays of the real ones' types (copies: nothing changes)."""
        y, c, dt, prm, out, _ = self.core.plant.truth_arrays()
        y, c, out = y.copy(), c.copy(), out.copy()
        n = c.shape[0]
        st, _, _ = self._imu.kernel_state()
        imu_frames_advance(
            np.zeros(64), 0, 4000, 4000, 2, st.copy(), out[n + 6 : n + 9 + NX], np.zeros(1024, np.uint8),
            0, PLANS, SENSOR_PLAN, 0, 1, 1, np.zeros(3), IMU_BITS, y, c, 1, dt, prm, out, self.imu,
        )  # fmt: skip
        imu_frame(
            np.zeros(64), 0, 4000, st.copy(), out[n + 6 : n + 9 + NX], np.zeros(1024, np.uint8), 0, PLANS,
            SENSOR_PLAN, 0, 1, 1, np.zeros(3), IMU_BITS, self.imu,
        )  # fmt: skip

    def senses(self) -> bool:
        """Whether the tick at the core's time is an IMU-only tick whose sensing and framing ``sense`` does
        exactly as the plain sense() and send_frame would (module doc: the fault board idle, only the IMU
        due, no truth, a connected client, no leak probe due, the kept truth valid). Changes nothing."""
        core, hil = self.core, self.hil
        t_us = core.t_us
        if (
            not core.faults.idle
            or t_us != self._gi.next_us  # the IMU due at this very tick (its due() is then one period on)
            or t_us >= core.sensors.slow_next_us  # some slower sensor's time has come
            or t_us >= core.truth_gate.next_us
            or not hil.connected
        ):
            return False
        leak = hil.leak_due_us()
        if leak < 0 or t_us >= leak:
            return False
        # the kept truth valid and the tick's RK4 step count cached, at least one (no step: advance() leaves
        # the kept truth alone)
        return core.plant.kept_steps(core.period_us * 1e-6) > 0

    def ready(self, cmds: np.ndarray) -> bool:
        """Whether the tick at the core's time can be fused (module doc), the commands of this tick being
        ``cmds`` (what the loop hands set_commands). Changes nothing."""
        if not self.senses():
            return False
        core = self.core
        cb = core.cmd_bytes  # the commands as set_commands left them: equal means set_commands does nothing
        return (
            cmds.dtype == np.float64 and cmds.tobytes() == cb and core.plant.truth_arrays()[1].tobytes() == cb
        )

    def sense(self) -> None:
        """A waited tick's sensing and framing (after ``senses``) in one compiled call (imu_frame): the IMU
        sample and its HIL_SENSOR queued in the HIL server's buffer, the IMU's gate and draws and the fault
        board's clock moved as the plain sense() moves them; the physics stays the loop's (after the answer).
        ``frame()`` gives the sample as a SensorFrame."""
        core, hil = self.core, self.hil
        t_us = self._t_us = core.t_us
        st, draws, n_max = self._imu.kernel_state()
        z, i = draws.ahead(n_max)  # refilled as the plain tick would
        buf, pos, pfields, seq, sysid, compid = hil.sensor_block(1)
        k, end = imu_frame(
            z, i, t_us, st, core.plant.truth_arrays()[5], buf, pos, PLANS, SENSOR_PLAN, seq, sysid, compid,
            pfields, IMU_BITS, self.imu,
        )  # fmt: skip
        draws.skip_to(k)
        self._gi.next_us = t_us + core.period_us
        core.faults.update(t_us * 1e-6)  # FaultBoard.quiet's clock (idle: nothing else)
        if end < 0:  # values the compiled framing cannot take: pymavlink's way, as the plain path
            hil.end_block(pos, 0, True, self.frame())
        else:
            hil.end_block(end, 1, True)

    def frame(self) -> SensorFrame:
        """The last ``sense``'s sample as the plain sense() returns it (for a client that connects while the
        loop waits, HilServer.resend_sensor, and for what the compiled framing refused)."""
        v, t_us = self.imu.copy(), self._t_us
        return SensorFrame(t_us, ImuSample(t_us * 1e-6, v[0:3], v[3:6], v[6:9], False, True))

    def span(self, most: int) -> int:
        """How many ticks from the core's time on, at most ``most``, pass the conditions that depend on time
        alone (after ``ready``): no slower sensor, truth or leak probe due; the IMU's gate steps one period a
        tick; a block holds only ticks whose draws fit, so the IMU's draw stream refills where the plain way
        refills it (at the first tick whose sample might not fit)."""
        core = self.core
        t, per = core.t_us, core.period_us
        lim = min(core.sensors.slow_next_us, core.truth_gate.next_us, self.hil.leak_due_us())
        _, draws, n_max = self._imu.kernel_state()
        return max(1, min(most, (lim - t + per - 1) // per, draws.fits(n_max)))

    def run(self, ticks: int, hold: bool) -> tuple[int, bool]:
        """``ticks`` ticks (after ``ready`` and ``span``, their commands the plant's), each: sense, frame,
        advance one period; then the bytes sent unless ``hold``. Returns (ticks done, the last one's state
        check): fewer are done when a state is not finite (the caller resets the plant, as the plain path)."""
        core, hil = self.core, self.hil
        plant = core.plant
        per = core.period_us
        t_us = core.t_us
        n = plant.kept_steps(per * 1e-6)
        y, c, dt, prm, out, tv = plant.truth_arrays()
        st, draws, n_max = self._imu.kernel_state()
        z, i = draws.ahead(n_max)  # refilled as the plain first tick would (span: the others fit)
        buf, pos, pfields, seq, sysid, compid = hil.sensor_block(ticks)
        k, end, done, ok, framed = imu_frames_advance(
            z, i, t_us, per, ticks, st, tv, buf, pos, PLANS, SENSOR_PLAN, seq, sysid, compid, pfields,
            IMU_BITS, y, c, n, dt, prm, out, self.imu,
        )  # fmt: skip
        draws.skip_to(k)
        plant.count_steps(done * n)
        self._gi.next_us = t_us + done * per
        tl = t_us + (done - 1) * per
        core.faults.update(tl * 1e-6)  # FaultBoard.update's clock at the last tick (idle: nothing else)
        rest = None
        if not framed:  # values the compiled framing cannot take: pymavlink's way, as the plain path
            v = self.imu.copy()
            rest = SensorFrame(tl, ImuSample(tl * 1e-6, v[0:3], v[3:6], v[6:9], False, True))
        hil.end_block(end, done - (not framed), hold, rest)
        core.t_us = t_us + done * per
        return done, bool(ok)
