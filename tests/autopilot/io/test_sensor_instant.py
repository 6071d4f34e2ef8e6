"""The one-object HIL_SENSOR path (autopilot.io.hil_source -> SensorInstant -> SensorIntake._instant ->
AutopilotCore.on_imu_pressure) against the three-sample path it replaced (kept here as the oracle): the same
estimator state bit for bit, the same bookkeeping, the same frames, sample by sample, over regular instants
and every case the one-call update hands back (first samples, gaps, time jumps, the surface, refused
values, rejected depths, a lever arm, an estimator subclass)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.core import AutopilotCore, CoreConfig
from autopilot.estimation.air import AirNavigationEstimator
from autopilot.estimation.navigation import NavigationEstimator
from autopilot.io import hil_source as hs
from autopilot.io.intake import SensorIntake
from autopilot.io.samples import ImuSample, PressureSample, SensorFrame, SensorRun
from bridge.mavlink import hil_contract as hc
from bridge.mavlink.codec import MavCodec, accept_mask
from bridge.mavlink.hil_frames import HIL_TYPES
from vehicles import load

RHO_G = 997.0 * 9.80665


def _plain_hil_sensor(row, t_us: int, out: list) -> None:
    """The decoder this path replaced: ImuSample, PressureSample, then the SensorFrame (the oracle)."""
    t = t_us * 1e-6
    bits = int(row[hs._BITS])
    if bits & (hc.ACCEL_BITS | hc.GYRO_BITS):
        out.append(ImuSample(t, row[hs._ACC], row[hs._GYR], row[hs._MAG] if bits & hc.MAG_BITS else None))
    if bits & hc.ABS_PRESSURE_BIT:
        out.append(PressureSample(t, float(row[hs._ABS_P]) * 100.0))
    out.append(SensorFrame(t, t_us))


def _wire(msgs) -> tuple:
    codec = MavCodec()
    data = b"".join(codec.encode(m) for m in msgs)
    frames, _ = MavCodec().decode_frames(data, accept_mask(HIL_TYPES))
    return frames


def _sensor(t_us, acc, gyr, depth_m, bits=None, mag=(0.2, 0.0, 0.4)):
    hpa = (101325.0 + RHO_G * depth_m) / 100.0 if math.isfinite(depth_m) else depth_m
    bits = (hc.ACCEL_BITS | hc.GYRO_BITS | hc.MAG_BITS | hc.ABS_PRESSURE_BIT) if bits is None else bits
    return M.MAVLink_hil_sensor_message(t_us, *acc, *gyr, *mag, hpa, 0.0, 0.0, 20.0, bits, 0)


def _stream(rng, n=400, t0_us=1_000_000, pressure_every=1):
    """A HIL_SENSOR stream with the cases the one-call path must hand back: a start at the surface, a dive,
    a gap, a repeated stamp, a time jump, NaN and full-scale samples, missing parts, depth outliers."""
    msgs = []
    t_us, depth = t0_us, 0.0
    for k in range(n):
        t_us += 4000
        depth = min(depth + 0.01, 3.0) if k > 20 else 0.0  # at the surface first, then below the band
        acc = tuple(0.05 * rng.standard_normal(3) + (0.0, 0.0, -9.80665))
        gyr = tuple(0.01 * rng.standard_normal(3))
        d = depth + 0.005 * rng.standard_normal()
        bits = None if k % pressure_every == 0 else hc.ACCEL_BITS | hc.GYRO_BITS | hc.MAG_BITS
        if k == 60:
            t_us += 700_000  # a gap beyond 0.5 s: no IMU step
        if k == 80:
            t_us -= 4000  # a repeated stamp
        if k == 100:
            acc = (math.nan, 0.0, -9.8)  # refused IMU sample
        if k == 110:
            acc = (400.0, 0.0, -9.8)  # beyond full scale
        if k == 120:
            bits = hc.ACCEL_BITS | hc.GYRO_BITS  # no pressure
        if k == 130:
            bits = hc.ABS_PRESSURE_BIT  # pressure only
        if k == 140:
            bits = 0
        if 150 <= k < 160:
            d = depth + 5.0  # depth outliers: rejected, then taken after 5
        if k == 170:
            d = math.nan
        if k == 180:
            t_us += 8_000_000  # a time jump beyond 5 s (refused until it resyncs)
        if k == 200:
            d = -1.0  # above the surface again
        msgs.append(_sensor(t_us, acc, gyr, d, bits))
    return msgs


def _state(core: AutopilotCore, it: SensorIntake) -> tuple:
    e = core.estimator
    arrays = tuple(a.copy() for a in (e.q, e.gyro_bias, e.omega, e.x, e.P, e.pos_init))
    scalars = (
        dict(e.t_last), e.t_now, dict(e.rejects), dict(e._consecutive), e.rejected_total, e._time_jumps,
        e._t_coast, e.attitude_init, it.bad_values, dict(it.last), set(it.seen),
    )  # fmt: skip
    return arrays, scalars


def _pair(core_factory):
    out = []
    for _ in range(2):
        core = core_factory()
        frames: list = []
        it = SensorIntake(core, lambda s: {}, lambda f, fr=frames: fr.append((f.t, f.time_usec)), True)
        out.append((core, it, frames))
    return out


def _run(core_factory, msgs):
    """Feed msgs one frame at a time through both paths; compare after every frame."""
    (c_new, it_new, f_new), (c_old, it_old, f_old) = _pair(core_factory)
    frames = _wire(msgs)
    fused = 0
    for k, p in enumerate(frames.plans):
        new: list = []
        old: list = []
        hs._BY_PLAN[p](frames.vals[k], frames.time_usec[k], new)
        _plain_hil_sensor(frames.vals[k], frames.time_usec[k], old)
        before = c_new.estimator.t_last["imu"]
        it_new.feed(new)
        it_old.feed(old)
        fused += c_new.estimator.t_last["imu"] != before
        a_new, s_new = _state(c_new, it_new)
        a_old, s_old = _state(c_old, it_old)
        for x, y in zip(a_new, a_old, strict=True):
            assert x.tobytes() == y.tobytes(), f"frame {k}"
        assert s_new == s_old, f"frame {k}"
        assert f_new == f_old
    return fused


def test_instants_match_the_three_sample_path_bit_for_bit():
    vehicle = load("bluerov2-heavy")
    n = _run(lambda: AutopilotCore(vehicle, config=CoreConfig()), _stream(np.random.default_rng(3)))
    assert n > 300  # most instants took the one-call path (the rest the two calls)


def test_lever_arm_and_subclass_take_the_two_calls_with_the_same_result():
    vehicle = load("bluerov2-heavy")

    def lever():
        core = AutopilotCore(vehicle, config=CoreConfig())
        core.estimator.pressure_lever = np.array([0.1, 0.0, -0.05])
        return core

    _run(lever, _stream(np.random.default_rng(4), n=120))

    class Tweaked(NavigationEstimator):
        def update_pressure(self, t, abs_pressure_pa):
            super().update_pressure(t, abs_pressure_pa + 1.0)

    assert NavigationEstimator._fuse_imu_pressure and not Tweaked._fuse_imu_pressure
    assert not AirNavigationEstimator._fuse_imu_pressure


def test_one_call_update_refuses_without_change_where_it_cannot_stand_for_the_two():
    e = NavigationEstimator()
    acc, gyr = np.array([0.0, 0.0, -9.80665]), np.zeros(3)
    assert not e.update_imu_pressure(0.0, acc, gyr, None, 101325.0 + RHO_G)  # nothing levelled yet
    e.update_imu(0.0, acc, gyr)
    e.update_imu(0.004, acc, gyr)
    e.update_pressure(0.004, 101325.0 + RHO_G)
    snap = (e.q.copy(), e.x.copy(), e.P.copy(), dict(e.t_last))
    for t, a, pa in (
        (0.008, acc, 101325.0),  # at the surface: the one-sided update
        (0.008, acc, math.nan),
        (0.008, acc, -5.0),
        (0.008, np.array([math.nan, 0.0, -9.8]), 101325.0 + RHO_G),  # IMU refused: nothing changed
        (0.6, acc, 101325.0 + RHO_G),  # IMU gap beyond 0.5 s
        (0.004, acc, 101325.0 + RHO_G),  # repeated stamp
        (9.0, acc, 101325.0 + RHO_G),  # time jump
    ):
        assert not e.update_imu_pressure(t, a, gyr, None, pa)
        assert e.q.tobytes() == snap[0].tobytes() and e.x.tobytes() == snap[1].tobytes()
        assert e.P.tobytes() == snap[2].tobytes() and e.t_last == snap[3]
    assert e.update_imu_pressure(0.008, acc, gyr, None, 101325.0 + RHO_G)
    assert e.t_last["imu"] == e.t_last["pressure"] == 0.008 == e.t_now


class _Grid:
    """A control grid of `period` s as AutopilotCore's (the first frame starts it): on_frame at a due time
    records the estimator's state, as a control step would read it."""

    def __init__(self, core, period: float = 0.02) -> None:
        self.core, self.period, self.next = core, period, None
        self.seen: list = []

    def may_read(self, t: float) -> bool:
        return self.next is None or t + 1e-9 >= self.next

    def on_frame(self, f) -> None:
        if self.next is None:
            self.next = f.t
        if f.t + 1e-9 >= self.next:
            while self.next <= f.t + 1e-9:
                self.next += self.period
            e = self.core.estimator
            self.seen.append((f.time_usec, e.x.tobytes(), e.P.tobytes(), e.q.tobytes(), dict(e.t_last)))


class _Client:
    endpoint = "test"

    def __init__(self, reads) -> None:
        self.reads = reads

    def poll(self):
        out, self.reads = self.reads, []
        return out


def _reads(msgs, rng, with_odometry: bool):
    """The messages as TCP reads of 1-7 instants each (with the truth, and ODOMETRY now and then, between
    them, as the simulator sends them)."""
    reads, k = [], 0
    truth = M.MAVLink_hil_state_quaternion_message(0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    odo = M.MAVLink_odometry_message(
        0, 1, 12, 1.0, 2.0, 2.5, [1.0, 0, 0, 0], 0.1, 0.0, 0.0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0
    )
    while k < len(msgs):
        n = int(rng.integers(1, 8))
        part = []
        for m in msgs[k : k + n]:
            part.append(m)
            if rng.random() < 0.3:
                truth.time_usec = m.time_usec
                part.append(truth)
            if with_odometry and rng.random() < 0.1:
                odo.time_usec = m.time_usec
                part.append(odo)
        reads.append(_wire(part))
        k += n
    return reads


@pytest.mark.parametrize("seed,with_odometry,pressure_every", [(5, False, 1), (6, True, 1), (7, True, 5)])
def test_runs_match_the_three_sample_path_at_every_control_frame(seed, with_odometry, pressure_every):
    """A read's HIL_SENSORs as SensorRuns (HilSource.poll) against the three samples per message fed one by
    one: the same estimator state and bookkeeping after every read, and at every frame a control step would
    read it (the stretches stop there), the same state bit for bit."""
    rng = np.random.default_rng(seed)
    vehicle = load("bluerov2-heavy")
    reads = _reads(
        _stream(np.random.default_rng(seed), n=400, pressure_every=pressure_every), rng, with_odometry
    )
    c_new, c_old = AutopilotCore(vehicle, config=CoreConfig()), AutopilotCore(vehicle, config=CoreConfig())
    g_new, g_old = _Grid(c_new), _Grid(c_old)
    it_new = SensorIntake(c_new, lambda s: {}, g_new.on_frame, True, g_new.may_read)
    it_old = SensorIntake(c_old, lambda s: {}, g_old.on_frame, True)
    src = hs.HilSource(_Client([]))
    runs = 0
    taken = [0]
    batch = c_new.on_imu_pressure_run

    def counted(run, k, stop):
        n = batch(run, k, stop)
        taken[0] += n
        return n

    it_new._imu_pressure_run = counted
    for frames in reads:
        src.client.reads = [frames]
        new = src.poll(0.0)
        runs += sum(isinstance(s, SensorRun) for s in new)
        it_new.feed(new)
        old: list = []
        for k, p in enumerate(frames.plans):
            decode = _plain_hil_sensor if p == hs._SENSOR_PLAN else hs._BY_PLAN[p]
            if decode is not None:
                decode(frames.vals[k], frames.time_usec[k], old)
        it_old.feed(old)
        a_new, s_new = _state(c_new, it_new)
        a_old, s_old = _state(c_old, it_old)
        for x, y in zip(a_new, a_old, strict=True):
            assert x.tobytes() == y.tobytes()
        assert s_new == s_old
    assert runs > 30
    assert len(g_new.seen) == len(g_old.seen) > 70 and g_new.seen == g_old.seen
    assert taken[0] > 250  # most instants went through the one call


def test_the_run_kernel_is_warmed_for_the_views_the_source_hands_it():
    """warm_up compiles (or loads) imu_pressure_run for the SensorRun's strided views: no other signature
    appears at the first run of a live link."""
    from autopilot.estimation import kernels

    kernels.warm_up()
    test_runs_match_the_three_sample_path_at_every_control_frame(7, True, 5)
    assert len(kernels.imu_pressure_run.signatures) == 1
