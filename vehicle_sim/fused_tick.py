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
tick's truth and the state check (vehicle_sim.physics.dynamics._run_truth, _state_ok). The same kernels on
the same arrays in the same order, so the same bits (tests/vehicle_sim/test_fused_tick.py holds the plain
path as the oracle).

It runs only where the plain path's outcome is known (``ready`` and ``span`` say so; else the loop takes the
plain path): the rigid-body Plant holding its kept truth, no fault active or scheduled and the board
unchanged, only the IMU due (no magnetometer, pressure, fix, GPS, truth), a connected HilServer whose leak
probe is not due, commands equal, bit for bit, to what the plant holds (the ESC bank only reads the bus at
waited ticks, so they change there), and a block stops where the IMU's draw stream would refill (so it
refills where the plain way does). The loop (SimulatorLoop._fused_span) adds its own limits: the command
port's, status and telemetry ticks, one write per block.

It reaches into the private arrays of the plant, the IMU, its NormalStream, the rate gates and the HIL
server on purpose: reading them through accessors would cost the Python calls this module exists to save.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bridge.mavlink.hil_contract import IMU_BITS
from bridge.mavlink.hil_frames import PLANS, encode_hil_sensor
from vehicle_sim.faces.px4_hil import _SENSOR_PLAN, LEAK_PERIOD_US, HilServer, pressure_fields
from vehicle_sim.physics.dynamics import NX, Plant, _run_truth, _state_ok
from vehicle_sim.sensors.imu import ImuSample, imu_tick
from vehicle_sim.sensors.suite import SensorFrame


@njit(cache=True, fastmath=False)
def imu_frames_advance(
    z, k0, t0_us, period_us, m, st, tv, buf, pos, plans, plan, seq, sysid, compid, pfields, bits, y, c,
    nsteps, dt, prm, out, imu,
):  # fmt: skip
    """m IMU-only ticks from t0_us, each: imu[0:9] = the IMU sample at t (s) of the kept truth tv (nu
    tv[7:13], specific force tv[13:16]; no magnetometer: the last mag again) from the draws z[k:]; its
    HIL_SENSOR (PLANS row plan, header seq/sysid/compid, pfields, bits) framed at buf[pos]; then nsteps RK4
    steps of y (which also write the next tick's truth into out, of which tv is a view) and the state check.
    Stops after a tick whose state is not finite or whose frame cannot be framed (imu then holds its sample).
    Returns (first unused draw, buffer end, ticks done, state finite, last frame framed)."""
    k = k0
    for j in range(m):
        t_us = t0_us + j * period_us
        k = imu_tick(z, k, t_us * 1e-6, False, st, tv[13:16], tv[7:13], st[3], imu)
        end = encode_hil_sensor(
            buf, pos, plans, plan, seq, sysid, compid, t_us, imu[0:3], imu[3:6], imu[6:9], pfields, bits
        )
        _run_truth(y, c, nsteps, dt, prm, out)
        ok = _state_ok(y, NX)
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
        self._gi = sensors._g[0]  # the IMU's rate gate
        self.imu = np.empty(9)  # the last fused tick's IMU sample (accel, gyro, mag), scratch
        self._warm()

    @staticmethod
    def make(core, hil) -> FusedTick | None:
        if isinstance(hil, HilServer) and isinstance(core.plant, Plant) and core._rigid:
            return FusedTick(core, hil)
        return None

    def _warm(self) -> None:
        """Load (or compile) the kernel with arrays of the real ones' types (copies: nothing changes)."""
        p, imu = self.core.plant, self._imu
        out = p._out.copy()
        n = p.n_thrusters
        imu_frames_advance(
            np.zeros(64), 0, 4000, 4000, 2, imu._st.copy(), out[n + 6 : n + 9 + NX], np.zeros(1024, np.uint8),
            0, PLANS, _SENSOR_PLAN, 0, 1, 1, np.zeros(3), IMU_BITS, p._y.copy(), p._c.copy(), 1, p.dt, p._prm,
            out, self.imu,
        )  # fmt: skip

    def ready(self, cmds: np.ndarray) -> bool:
        """Whether the tick at the core's time can be fused (module doc), the commands of this tick being
        ``cmds`` (what the loop hands set_commands). Changes nothing."""
        core, hil = self.core, self.hil
        plant = core.plant
        faults = core.faults
        t_us = core.t_us
        if (
            faults.active
            or faults._scheduled
            or not plant._tv_ok
            or plant._adv[0] != core.period_us * 1e-6  # the tick's RK4 step count not cached yet
            or plant._adv[1] <= 0  # (no step: advance() leaves the kept truth alone)
            or t_us != self._gi.next_us  # the IMU due at this very tick (its due() is then one period on)
            or t_us >= core.sensors._slow_next_us  # some slower sensor's time has come
            or t_us >= core._truth_gate.next_us
            or not hil._server.connected
        ):
            return False
        last = hil._leak_sent
        if last is None or last[1] != hil.leak or t_us - last[0] >= LEAK_PERIOD_US:
            return False
        cb = core._cmd_bytes  # the commands as set_commands left them: equal means set_commands does nothing
        return cmds.dtype == np.float64 and cmds.tobytes() == cb and plant._c.tobytes() == cb

    def span(self, most: int) -> int:
        """How many ticks from the core's time on, at most ``most``, pass the conditions that depend on time
        alone (after ``ready``): no slower sensor, truth or leak probe due; the IMU's gate steps one period a
        tick."""
        core = self.core
        t, per = core.t_us, core.period_us
        last = self.hil._leak_sent
        lim = min(core.sensors._slow_next_us, core._truth_gate.next_us, last[0] + LEAK_PERIOD_US)
        # the IMU's draws: the plain way refills its NormalStream at the first tick whose sample might not
        # fit (n_max draws); a block holds only ticks that fit, so the stream refills where it would
        zs, nm = self._imu._z, self._imu._n_max
        room = zs._buf.shape[0] - zs._i
        if room < nm:  # the first tick refills (NormalStream._refill: what is left and a new block)
            room += max(zs.block, nm)
        return max(1, min(most, (lim - t + per - 1) // per, room // nm))

    def run(self, ticks: int, hold: bool) -> tuple[int, bool]:
        """``ticks`` ticks (after ``ready`` and ``span``, their commands the plant's), each: sense, frame,
        advance one period; then the bytes sent unless ``hold``. Returns (ticks done, the last one's state
        check): fewer are done when a state is not finite (the caller resets the plant, as the plain path)."""
        core, hil = self.core, self.hil
        plant = core.plant
        per = core.period_us
        t_us = core.t_us
        imu = self._imu
        zs = imu._z
        i = zs._i
        if i + imu._n_max > zs._buf.shape[0]:  # as the plain first tick (span: the others fit)
            zs._refill(imu._n_max)
            i = 0
        hil._room(ticks)
        p, spec = hil._last_pressure, hil.pressure_spec
        if hil._pfields[0] is not p or hil._pfields[1] is not spec:
            hil._pfields = (p, spec, np.array(pressure_fields(p, spec, hil.baro), dtype=np.float64))
        seq, sysid, compid = hil._codec.header
        n = plant._adv[1]
        zs._i, end, done, ok, framed = imu_frames_advance(
            zs._buf, i, t_us, per, ticks, imu._st, plant._tv, hil._buf, hil._pos, PLANS, _SENSOR_PLAN, seq,
            sysid, compid, hil._pfields[2], IMU_BITS, plant._y, plant._c, n, plant.dt, plant._prm, plant._out,
            self.imu,
        )  # fmt: skip
        plant._steps += done * n  # (the kept truth stays valid: _run_truth wrote that of the new state)
        self._gi.next_us = t_us + done * per
        core.faults._t = (t_us + (done - 1) * per) * 1e-6  # FaultBoard.update's clock at the last tick
        hil._pos = end
        hil._held_count += done - (not framed)
        if not framed:  # values the compiled framing cannot take: pymavlink's way, as the plain path
            v = self.imu.copy()
            tl = t_us + (done - 1) * per
            hil._put_sensor(SensorFrame(tl, ImuSample(tl * 1e-6, v[0:3], v[3:6], v[6:9], False, True)))
        hil._send(hold, True)
        core.t_us = t_us + done * per
        return done, bool(ok)
