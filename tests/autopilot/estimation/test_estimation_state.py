"""NavigationEstimator with its state in one array (the compiled intake: imu_intake, pressure_intake,
imu_pressure_intake, imu_pressure_run, estimate_state) against the estimator as it was before
(plain_navigation, the oracle: each attribute its own object, the compiled pieces called one by one), bit
for bit: long random sequences of IMU, pressure, nav-fix, GPS and range samples with gaps, dropouts (no
magnetometer, no IMU for a while: coasting), stale, repeated and jumping stamps, refused values of every
kind, other input types (lists, float32, strided views, numpy scalars), resets and gain changes; after
every sample the whole state, the bookkeeping, the estimate and any error message must agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation import kernels
from autopilot.estimation.navigation import NavigationEstimator
from autopilot.io.samples import SensorRun
from tests.autopilot.estimation.plain_navigation import NavigationEstimator as PlainEstimator
from tests.bits import same_bits

RHO_G = 997.0 * 9.80665
P_ATM = 101325.0
IMU_MASK, MAG_MASK, P_MASK = 1, 2, 4


def _arrays(e) -> list[np.ndarray]:
    return [e.q, e.gyro_bias, e.omega, e.x, e.P, *e.estimate()]


def _book(e) -> tuple:
    return (
        dict(e.t_last), e.t_now, dict(e.rejects), dict(e._consecutive), e.rejected_total, e._time_jumps,
        e._t_coast, e.attitude_init, [bool(v) for v in e.pos_init], e.bottom, e.range_used, e.range_rejects,
    )  # fmt: skip


def _same(new, old, where) -> None:
    for a, b in zip(_arrays(new), _arrays(old), strict=True):
        assert same_bits(a, b), where
    assert _book(new) == _book(old), where
    assert all(v in (0.0, 1.0) for v in new.pos_init), where


def _call(e, name, *args):
    """The outcome of e.name(*args): 'ok' or the ValueError's message."""
    try:
        getattr(e, name)(*args)
        return "ok"
    except ValueError as err:
        return str(err)


class _Stream:
    """A random sensor stream: mostly the regular 250 Hz IMU with a 50 Hz pressure and a 5 Hz fix, with every
    irregular case now and then."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self.k = 0
        self.depth = 1.5
        self.dropout = 0  # IMU samples still to leave out
        self.outliers = 0  # fixes still to fling far off

    def _vec(self, v: np.ndarray):
        """v (float64) as one of the input kinds the callers hand: mostly the array itself."""
        u = self.rng.random()
        if u < 0.85:
            return v
        if u < 0.9:
            return list(v)
        if u < 0.93:
            return v.astype(np.float32)
        if u < 0.97:
            w = np.empty(2 * v.shape[0])
            w[::2] = v
            return w[::2]  # a strided view
        return v.reshape(-1, 1) if u < 0.985 else np.frombuffer(v.tobytes())  # 2-D; read-only

    def imu(self):
        rng = self.rng
        acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.3, 3)
        gyr = rng.normal(0, 0.05, 3)
        mag = np.array([0.2, 0.02, 0.45]) + rng.normal(0, 0.01, 3) if rng.random() < 0.2 else None
        u = rng.random()
        if u < 0.01:
            acc[rng.integers(3)] = [math.nan, math.inf, 1e4][rng.integers(3)]
        elif u < 0.015:
            gyr[rng.integers(3)] = [math.nan, -math.inf, 40.0][rng.integers(3)]
        elif u < 0.02 and mag is not None:
            mag[rng.integers(3)] = math.nan
        elif u < 0.025:
            acc = acc[:2]
        elif u < 0.03:
            acc = acc * 0.01  # free fall: nothing to level on
        elif u < 0.035:
            acc[:] = 0.0
            gyr[:] = -0.0
        return self._vec(acc), self._vec(gyr), None if mag is None else self._vec(mag)

    def pressure(self):
        rng = self.rng
        self.depth += rng.normal(0, 0.01)
        d = self.depth if rng.random() > 0.05 else rng.choice([0.0, 0.02, -0.3, 0.021, -0.0])
        pa = P_ATM + RHO_G * d + rng.normal(0, 20.0)
        u = rng.random()
        if u < 0.01:
            return [math.nan, 0.0, -5.0, 1.3e8, math.inf][rng.integers(5)]
        if u < 0.015:
            return "abc"
        if u < 0.04:
            return np.float64(pa)
        if u < 0.05:
            return int(pa)
        return pa

    def stamp(self) -> float:
        """The next IMU instant's time: mostly 4 ms on; now and then a gap, a repeat, one back, a jump."""
        rng = self.rng
        u = rng.random()
        if u < 0.003:
            self.t += 0.6  # a gap beyond 0.5 s
        elif u < 0.006:
            return self.t  # a repeated stamp
        elif u < 0.009:
            return self.t - 0.002  # out of order
        elif u < 0.0105:
            return self.t + 9.0  # a bogus stamp (a time jump, refused)
        elif u < 0.011:
            self.t += 20.0  # a real new time base: refused until TIME_RESYNC_SAMPLES in a row
        self.t += 0.004
        return self.t

    def events(self, n: int):
        """(name, args) of the estimator's updates, in order; ('reset',), ('gain', name, value) between."""
        rng = self.rng
        for _ in range(n):
            self.k += 1
            t = self.stamp()
            if rng.random() < 0.002:
                self.dropout = int(rng.integers(30, 150))  # the IMU lost for 0.12-0.6 s: coasting
            if self.dropout:
                self.dropout -= 1
            elif rng.random() < 0.01:
                yield "update_imu", (t, *self.imu()[:2])  # no magnetometer argument at all
            else:
                yield "update_imu", (t, *self.imu())
            if self.k % 5 == 0:
                yield "update_pressure", (t if rng.random() > 0.01 else math.nan, self.pressure())
            if self.k % 50 == 0 or rng.random() < 0.003:
                if rng.random() < 0.04:
                    self.outliers = 7  # beyond 5 in a row: the filter re-anchors
                off = 100.0 if self.outliers else 0.0
                self.outliers = max(self.outliers - 1, 0)
                pos = np.array([1.0, 2.0, self.depth]) + rng.normal(0, 0.1, 3) + off
                vel = rng.normal(0, 0.1, 3)
                quat = None
                if rng.random() < 0.3:
                    quat = np.array([1.0, 0.01, -0.02, 0.03]) + rng.normal(0, 0.01, 4)
                    quat /= np.linalg.norm(quat)
                u = rng.random()
                if u < 0.05:
                    pos = None
                elif u < 0.1:
                    vel = None
                elif u < 0.12:
                    pos[0] = math.nan
                yield "update_navfix", (t, None if pos is None else self._vec(pos), vel, quat)
            if rng.random() < 0.004:
                lat, lon = 47.397742 + rng.normal(0, 1e-5), 8.545594 + rng.normal(0, 1e-5)
                vn = rng.normal(0, 0.1, 3) if rng.random() < 0.5 else None
                yield "update_gps", (t, lat, lon, 0.0, 2.0, vn)
            if rng.random() < 0.004:
                yield "update_range_down", (t, float(rng.uniform(0.5, 10.0)), 0.05)
            if rng.random() < 0.0007:
                yield "reset", ()
            if rng.random() < 0.001:
                yield "gain", ("k_p", float(rng.uniform(0.2, 1.0)))


def _estimators(kind: str):
    kw = {
        "default": {},
        "quat": {"k_quat": 0.5, "k_mag": 0.0},
        "lever": {"pressure_lever_body": (0.1, 0.0, 0.2), "surface_band_m": 0.0},
        "timeouts": {"timeouts": {"imu": 0.05, "navfix": 0.3}, "mag_declination_rad": 0.1},
    }[kind]
    return NavigationEstimator(**kw), PlainEstimator(**kw)


@pytest.mark.parametrize(("kind", "seed"), [("default", 1), ("quat", 3), ("lever", 4), ("timeouts", 5)])
def test_every_update_equals_the_plain_estimator_bit_for_bit(kind, seed):
    """One sample at a time through the public updates; the new estimator also tries the fused instant
    (update_imu_pressure) where an IMU sample and a pressure share a stamp, as the HIL intake does."""
    new, old = _estimators(kind)
    rng = np.random.default_rng(100 + seed)
    events = list(_Stream(seed).events(3000))
    i = 0
    fused = 0
    seen = set()  # the outcomes (the start of each error message)
    refused_fix = False
    while i < len(events):
        name, args = events[i]
        where = (kind, seed, i, name)
        if name == "reset":
            new.reset(), old.reset()
        elif name == "gain":
            setattr(new, *args), setattr(old, *args)
        elif (
            name == "update_imu"
            and len(args) == 4
            and i + 1 < len(events)
            and events[i + 1][0] == "update_pressure"
            and events[i + 1][1][0] == args[0]
            and rng.random() < 0.5
        ):
            pa = events[i + 1][1][1]
            want = (_call(old, "update_imu", *args), _call(old, "update_pressure", args[0], pa))
            if new.update_imu_pressure(*args, pa):
                fused += 1
                got = ("ok", "ok")
            else:
                got = (_call(new, "update_imu", *args), _call(new, "update_pressure", args[0], pa))
            assert got == want, where
            i += 1
        else:
            out = _call(new, name, *args)
            assert out == _call(old, name, *args), where
            seen.add(out if out == "ok" else " ".join(out.split(" ")[:2]) + " / " + name)
        _same(new, old, where)
        refused_fix |= new.rejects["navfix"] > 0
        i += 1
    assert fused == 0 if kind == "lever" else fused > 100  # the fused instant exercised (never with a lever)
    assert refused_fix and new.attitude_init
    assert len(seen) >= 10  # the refused values named: accel, gyro, mag, full scale, times, pressures, fixes


def _run_of(instants) -> SensorRun:
    """A SensorRun of (t, acc, gyr, mag or None, pa or None) instants, its columns strided views of one
    matrix as the HIL source reads them."""
    k = len(instants)
    m = np.zeros((k, 12))  # k >= 2: the columns strided (a one-row matrix's would be contiguous)
    flags = m[:, 9]
    for i, (_, acc, gyr, mag, pa) in enumerate(instants):
        m[i, 0:3], m[i, 3:6] = acc, gyr
        f = IMU_MASK
        if mag is not None:
            m[i, 6:9] = mag
            f |= MAG_MASK
        if pa is not None:
            m[i, 10] = pa / 100.0
            f |= P_MASK
        flags[i] = f
    ts = [float(v[0]) for v in instants]
    us = [round(v * 1e6) for v in ts]
    return SensorRun(np.array(ts), ts, us, m[:, 0:3], m[:, 3:6], m[:, 6:9], m[:, 10], 100.0, flags, IMU_MASK,
                     MAG_MASK, P_MASK)  # fmt: skip


def _regular_instants(stream: _Stream, n: int):
    """n instants as the HIL source reads them: float64 rows, now and then a refused value or a gap."""
    rng = stream.rng
    out = []
    for _ in range(n):
        t = stream.stamp()
        acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.3, 3)
        if rng.random() < 0.02:
            acc[rng.integers(3)] = math.nan
        gyr = rng.normal(0, 0.05, 3)
        mag = np.array([0.2, 0.02, 0.45]) + rng.normal(0, 0.01, 3) if rng.random() < 0.2 else None
        pa = stream.pressure() if rng.random() < 0.3 else None
        out.append((t, acc, gyr, mag, pa if isinstance(pa, float) else None))
    return out


@pytest.mark.parametrize("seed", [11, 12])
def test_runs_equal_the_plain_estimator_instant_by_instant(seed):
    """update_imu_pressure_run over stretches of instants (the rest one at a time, as the HIL intake does)
    against the plain estimator's update_imu then update_pressure per instant."""
    new, old = _estimators("default")
    stream = _Stream(seed)
    for name, args in stream.events(300):  # levelled and anchored (and whatever else the start brings)
        if name not in ("reset", "gain"):
            _call(new, name, *args), _call(old, name, *args)
    taken = 0
    for r in range(150):
        inst = _regular_instants(stream, int(stream.rng.integers(2, 12)))
        run = _run_of(inst)
        k = 0
        while k < len(run):
            m = new.update_imu_pressure_run(run, k, len(run))
            taken += m
            k += m
            if k < len(run):
                s = run.instant(k)
                if s.accel is not None and s.pressure_pa is not None:
                    if not new.update_imu_pressure(s.t, s.accel, s.gyro, s.mag, s.pressure_pa):
                        _call(new, "update_imu", s.t, s.accel, s.gyro, s.mag)
                        _call(new, "update_pressure", s.t, s.pressure_pa)
                else:
                    _call(new, "update_imu", s.t, s.accel, s.gyro, s.mag)
                k += 1
        for i in range(len(run)):
            s = run.instant(i)
            _call(old, "update_imu", s.t, s.accel, s.gyro, s.mag)
            if s.pressure_pa is not None:
                _call(old, "update_pressure", s.t, s.pressure_pa)
        _same(new, old, (seed, r))
        if r % 20 == 0:  # a fix between reads, on both
            for e in (new, old):
                _call(e, "update_navfix", stream.t, np.array([1.0, 2.0, stream.depth]), np.zeros(3), None)
    assert taken > 500


def test_the_intake_kernels_take_only_float64_vectors_and_never_compile_more():
    """imu_intake & co. are compiled for their listed signatures only: other inputs (a strided view too) raise
    numba's TypeError (the estimator's general path then converts them), so an odd caller cannot make a
    float32 or integer copy of the step that would compute other numbers."""
    s = np.zeros(kernels.N_STATE)
    v = np.zeros(3)
    n = len(kernels.imu_intake.signatures)
    for acc in (
        v.astype(np.float32),
        [0.0, 0.0, 0.0],
        np.zeros(3, dtype=int),
        np.zeros((3, 1)),
        np.zeros(6)[::2],
    ):
        with pytest.raises(TypeError):
            kernels.imu_intake(s, acc, v, None, 0.0)
    with pytest.raises(TypeError):
        kernels.pressure_intake(s, "1.0", 1e5, 0.1)
    assert len(kernels.imu_intake.signatures) == n == 2  # contiguous vectors, the magnetometer or None
    assert not kernels.imu_intake(s, v, v, None, 0.0)  # a new state: no time yet, not levelled
    assert s.tobytes() == np.zeros(kernels.N_STATE).tobytes()


def test_a_deep_copied_estimator_keeps_its_own_state():
    """The attributes are views of the state array made at each reading, so a copy (the sweeps deep-copy
    scenario objects) owns its state and the original is left alone."""
    import copy

    e = NavigationEstimator()
    stream = _Stream(3)
    for name, args in stream.events(400):
        if name not in ("reset", "gain"):
            _call(e, name, *args)
    c = copy.deepcopy(e)
    before = [a.copy() for a in _arrays(e)]
    for name, args in stream.events(200):
        if name not in ("reset", "gain"):
            _call(c, name, *args)
    assert all(same_bits(a, b) for a, b in zip(_arrays(e), before, strict=True))
    assert c.t_last is not e.t_last and c.t_last._a is c._s and not np.shares_memory(c._s, e._s)
    assert c.t_now > e.t_now and not same_bits(c.x, e.x)


@pytest.mark.parametrize("has_mag", [True, False])
def test_the_fused_instant_kernel_equals_its_two_kernels(has_mag):
    """imu_pressure_intake on random levelled states: True with the state imu_intake then pressure_intake
    leave, bit for bit; False with the state untouched."""
    rng = np.random.default_rng(7)
    e = NavigationEstimator()
    took = 0
    for _ in range(300):
        s = e._s.copy()
        q = rng.standard_normal(4)
        s[kernels.S_Q : kernels.S_Q + 4] = q / np.linalg.norm(q)
        s[kernels.S_BIAS : kernels.S_BIAS + 3] = 0.01 * rng.standard_normal(3)
        s[kernels.S_X : kernels.S_X + 9] = rng.standard_normal(9)
        s[kernels.S_P : kernels.S_P + 27] = np.tile(np.diag(rng.uniform(0.1, 2.0, 3)), (3, 1, 1)).reshape(-1)
        s[kernels.S_ATT_INIT], s[kernels.S_POS_INIT + 2] = 1.0, float(rng.random() < 0.95)
        s[kernels.S_T_IMU], s[kernels.S_T_NOW] = 1.0, 1.0 + rng.choice([0.0, 0.002, 6.0], p=[0.6, 0.35, 0.05])
        s[kernels.S_CONS + kernels.K_PRESSURE] = float(rng.integers(7))
        acc = np.array([0.0, 0.0, -9.8]) + 0.3 * rng.standard_normal(3)
        if rng.random() < 0.05:
            acc[0] = math.nan
        gyr, mag = 0.1 * rng.standard_normal(3), rng.standard_normal(3) if has_mag else None
        t = 1.0 + rng.choice([0.004, 0.0, 0.6], p=[0.9, 0.05, 0.05])
        pa = P_ATM + RHO_G * rng.choice([rng.normal(1.0, 2.0), 0.01, -1.0], p=[0.9, 0.05, 0.05])
        a, b = s.copy(), s.copy()
        to = float(rng.choice([0.1, -1.0], p=[0.95, 0.05]))
        got = kernels.imu_pressure_intake(a, acc, gyr, mag, t, pa, to)
        if got:
            took += 1
            assert kernels.imu_intake(b, acc, gyr, mag, t) and kernels.pressure_intake(b, t, pa, to)
            assert a.tobytes() == b.tobytes()
        else:
            assert a.tobytes() == s.tobytes()
    assert 50 < took < 300
