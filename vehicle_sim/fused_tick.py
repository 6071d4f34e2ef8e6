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
sends the bytes and steps the plain way after the answer. A waited control tick (every waited tick with
``lockstep_every`` 5: the magnetometer, the pressure and the truth due too) runs the same way where the
plain path would sample just those and frame them as HilServer._put_tick does (no fix or GPS due, the usual
water pressure sensor, a server with the truth stream sending the pressure as water): ``control_frame``
samples the IMU with the magnetometer and the pressure (vehicle_sim.sensors.pressure.water_sample) and
frames SCALED_PRESSURE, HIL_STATE_QUATERNION and HIL_SENSOR (tick_frames) in one call; the magnetometer's
body field and v_ned stay numpy's products and the geodetic position Python's between the calls (a kernel
could round them otherwise), and the samples are kept where the plain path keeps them (the fault board, the
server's last pressure).

The owners hand out their arrays through one accessor each, once per block: the plant's
``truth_steps``/``count_steps``, the IMU's ``kernel_state`` with its NormalStream's ``ahead``/``skip_to``/
``fits``, the HIL server's ``sensor_block``/``end_block``/``leak_due_us``, the suite's ``imu_gate`` and
``slow_next_us``, the core's ``truth_gate`` and ``cmd_bytes``, the fault board's ``idle``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bridge.mavlink.hil_contract import BARO_BITS, IMU_BITS, MAG_BITS
from bridge.mavlink.hil_frames import PLANS, encode_hil_sensor
from vehicle_sim.faces.px4_hil import SENSOR_PLAN, HilServer, tick_frames
from vehicle_sim.physics.dynamics import NX, Plant, run_truth, state_finite
from vehicle_sim.sensors.imu import ImuSample, imu_tick
from vehicle_sim.sensors.pressure import G_STANDARD, PressureSample, water_sample
from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.sensors.truth import VectorTruth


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
def control_frame(
    z, k, t_us, st, tv, mag_body, imu, zp, kp, pprm, ps, water, pf, buf, pos, plans, seq, sysid, compid, lat,
    lon, alt, v_ned, g, bits,
):  # fmt: skip
    """A control tick's sensing and framing: imu[0:9] = the IMU sample with the magnetometer (mag_body,
    numpy's R^T m_ned) at t_us of the kept truth tv from the draws z[k:], ps = the water pressure sample
    (water_sample: pressure Pa, temperature degC) of tv's depth from zp[kp:], pf = its HIL_SENSOR fields
    (hPa, pressure_alt = -(p - water[0]) / water[1], degC; pressure_fields' water case), then SCALED_PRESSURE,
    HIL_STATE_QUATERNION (lat/lon/alt and v_ned given) and HIL_SENSOR framed at buf[pos] (tick_frames).
    Returns (first unused IMU draw, the frames' end; -1: they cannot be framed, -2: the pressure's
    quantisation is not finite, ps and pf then unset)."""
    t = t_us * 1e-6
    k = imu_tick(z, k, t, True, st, tv[13:16], tv[7:13], mag_body, imu)
    if not water_sample(zp, kp, tv[2], pprm, ps):
        return k, -2
    p = ps[0]
    pf[0] = p / 100.0
    pf[1] = -((p - water[0]) / water[1])
    pf[2] = ps[1]
    end = tick_frames(
        buf, pos, plans, seq, sysid, compid, t, p, ps[1], t, tv[3:7], tv[7:13], lat, lon, alt, v_ned,
        tv[13:16], g, t_us, imu[0:3], imu[3:6], imu[6:9], pf, bits,
    )  # fmt: skip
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
        self._pressure = sensors.pressure
        self._gi = sensors.imu_gate
        self.imu = np.empty(9)  # the last fused tick's IMU sample (accel, gyro, mag), scratch
        self._ps = np.empty(2)  # the last control tick's pressure sample (Pa, degC), scratch
        self._t_us = 0  # the time of the last ``sense``
        self._control: SensorFrame | None = None  # the last ``sense``'s frame when it was a control tick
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
        prm, _ = self._pressure.kernel_state()
        if prm is not None:
            z3 = np.zeros(3)
            control_frame(
                np.zeros(64), 0, 4000, st.copy(), out[n + 6 : n + 9 + NX], z3, self.imu, np.zeros(4), 0, prm,
                self._ps, np.ones(2), np.empty(3), np.zeros(1024, np.uint8), 0, PLANS, 0, 1, 1, 63.4, 10.4,
                0.0, z3, G_STANDARD, IMU_BITS | MAG_BITS | BARO_BITS,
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
            or not hil.connected
        ):
            return False
        truth = t_us >= core.truth_gate.next_us
        if t_us < core.sensors.slow_next_us:  # no slower sensor's time has come: an IMU-only tick
            if truth:
                return False
        elif not (truth and self._controls(t_us)):
            return False
        leak = hil.leak_due_us()
        if leak < 0 or t_us >= leak:
            return False
        # the kept truth valid and the tick's RK4 step count cached, at least one (no step: advance() leaves
        # the kept truth alone)
        return core.plant.kept_steps(core.period_us * 1e-6) > 0

    def _controls(self, t_us: int) -> bool:
        """At t_us, a tick at or after the suite's ``slow_next_us`` with the IMU on time and the truth due:
        whether it is a control tick ``sense`` frames in one call (module doc: the magnetometer and the
        pressure due, no fix or GPS, the usual water pressure sensor with its two draws left in the buffer
        (one() would refill between them: ahead(2) refills before), a HIL server framing it as _put_tick)."""
        prm, draws = self._pressure.kernel_state()
        return (
            prm is not None
            and self.core.sensors.imu_pressure_instant(t_us) is True
            and draws.left() >= 2
            and self.hil.control_block_ok()
        )

    def ready(self, cmds: np.ndarray) -> bool:
        """Whether the tick at the core's time can be fused (module doc), the commands of this tick being
        ``cmds`` (what the loop hands set_commands). Changes nothing."""
        core = self.core
        if core.t_us >= core.sensors.slow_next_us or not self.senses():  # (an IMU-only tick: no control tick)
            return False
        cb = core.cmd_bytes  # the commands as set_commands left them: equal means set_commands does nothing
        return (
            cmds.dtype == np.float64 and cmds.tobytes() == cb and core.plant.truth_arrays()[1].tobytes() == cb
        )

    def sense(self) -> None:
        """A waited tick's sensing and framing (after ``senses``) in one compiled call (imu_frame): the IMU
        sample and its HIL_SENSOR queued in the HIL server's buffer, the IMU's gate and draws and the fault
        board's clock moved as the plain sense() moves them; the physics stays the loop's (after the answer).
        ``frame()`` gives the sample as a SensorFrame. A control tick (the pressure, magnetometer and truth
        due) goes to ``_sense_control``."""
        core, hil = self.core, self.hil
        t_us = self._t_us = core.t_us
        if t_us >= core.sensors.slow_next_us:
            self._sense_control(t_us)
            return
        self._control = None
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

    def _sense_control(self, t_us: int) -> None:
        """``sense`` of a control tick (after ``senses``): the IMU sample with the magnetometer, the pressure
        sample and the tick's SCALED_PRESSURE, HIL_STATE_QUATERNION and HIL_SENSOR in one compiled call
        (control_frame), the rest as the plain sense() and send_frame do it: the rate gates stepped
        (SensorSuite.due_slow, the truth gate's due), the fault board's clock and filter_frame (idle: the
        samples kept), the magnetometer's body field and v_ned numpy's products (a kernel's may round
        otherwise), the geodetic position HilServer.geodetic's. What the compiled framing refuses goes
        through send_frame (its general builders judge it), a pressure whose quantisation is not finite
        through PressureSensor.sample_v (which raises, as the plain sense does)."""
        core, hil = self.core, self.hil
        core.sensors.due_slow(t_us)  # IMU, magnetometer and pressure due (senses): their gates stepped
        core.truth_gate.due(t_us)
        t = t_us * 1e-6
        tv = core.plant.truth_arrays()[5]
        imu = self._imu
        st, draws, n_max = imu.kernel_state()
        z, i = draws.ahead(n_max)  # refilled as the plain sample would
        q = tv[3:7]
        mb, r = imu.mag_body_r(q)  # (r: Truth.r_nb of q)
        # Truth.v_ned's product r @ nu[:3] as r.dot: the same BLAS gemv, without matmul's dispatch
        v_ned = r.dot(tv[7:10])
        prm, pdraws = self._pressure.kernel_state()
        zp, j = pdraws.ahead(2)  # (senses: both in the buffer, no refill)
        n, e, d = tv[0:3].tolist()
        lat, lon, alt = hil.geodetic(n, e, d)
        buf, pos, seq, sysid, compid, water = hil.control_block()
        pf = np.empty(3)  # the pressure sample's HIL_SENSOR fields (the server keeps them, as send_frame)
        ps = self._ps
        k, end = control_frame(
            z, i, t_us, st, tv, mb, self.imu, zp, j, prm, ps, water, pf, buf, pos, PLANS, seq, sysid, compid,
            lat, lon, alt, v_ned, G_STANDARD, IMU_BITS | MAG_BITS | BARO_BITS,
        )  # fmt: skip
        draws.skip_to(k)
        if end == -2:  # the plain sample's round() raises for it: the same draws, the same error
            self._pressure.sample_v(t, tv)
        pdraws.skip_to(j + 2)
        v = self.imu.copy()
        sample = ImuSample(t, v[0:3], v[3:6], v[6:9], True, True)
        frame = SensorFrame(t_us, sample, PressureSample(t, float(ps[0]), float(ps[1])))
        self._control = frame
        faults = core.faults
        faults.quiet(t)
        faults.filter_frame(frame)  # (no fault active: the samples kept, the frame as it is)
        if end < 0:  # values the compiled framing cannot take: send_frame's builders, as the plain path
            hil.send_frame(frame, VectorTruth(t, tv.copy()), hold=True)
        else:
            hil.end_control(end, frame.pressure, pf)

    def frame(self) -> SensorFrame:
        """The last ``sense``'s sample as the plain sense() returns it (for a client that connects while the
        loop waits, HilServer.resend_sensor, and for what the compiled framing refused)."""
        if self._control is not None:
            return self._control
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
