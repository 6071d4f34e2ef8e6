"""The estimator's fast calls (update_imu, update_pressure, update_imu_pressure, update_navfix) choose the
compiled intake by an explicit test of their inputs (float64 ndarrays of the right shape, writable; float
stamps and pressures), never by catching numba's TypeError: a foreign input reaches the general path without
a failed dispatch, and both branches give the plain estimator's numbers bit for bit (plain_navigation, the
oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation import navigation
from autopilot.estimation.navigation import NavigationEstimator
from tests.autopilot.estimation.plain_navigation import NavigationEstimator as PlainEstimator
from tests.bits import same_bits

RHO_G = 997.0 * 9.80665
P_ATM = 101325.0


def _state(e) -> list:
    eta, nu = e.estimate()
    return [e.q, e.gyro_bias, e.omega, e.x, e.P, eta, nu, dict(e.t_last), dict(e.rejects), e.t_now]


def _same(a, b, where) -> None:
    for u, v in zip(_state(a), _state(b), strict=True):
        if isinstance(u, np.ndarray):
            assert same_bits(u, v), where
        else:
            assert u == v, where


def _kinds(v: np.ndarray, rng) -> object:
    """v as one input kind, the regular one half of the time; the rest every foreign kind in turn."""
    u = rng.random()
    if u < 0.5:
        return v
    w = np.empty(2 * v.shape[0])
    w[::2] = v
    ro = v.copy()
    ro.flags.writeable = False
    kinds = [list(v), tuple(v), v.astype(np.float32), w[::2], ro, v.reshape(-1, 1), v.astype(">f8"), v.copy()]
    return kinds[int(rng.integers(len(kinds)))]


def _stamp(t: float, rng) -> object:
    u = rng.random()
    if u < 0.8:
        return t
    return [np.float64(t), np.float32(t), t, float(t)][int(rng.integers(4))]


class _Guard:
    """Stands for a compiled intake: records its calls, fails the test when handed anything the numba
    signatures do not take (a foreign input must never reach the dispatcher), then calls the kernel."""

    def __init__(self, kernel, vec_args: tuple[int, ...], float_args: tuple[int, ...]) -> None:
        self.kernel, self.vec_args, self.float_args, self.calls = kernel, vec_args, float_args, 0

    def __call__(self, *args):
        for i in self.vec_args:
            a = args[i]
            if a is None:
                continue
            assert isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 1 and a.flags.writeable
        for i in self.float_args:
            assert isinstance(args[i], float)
        self.calls += 1
        return self.kernel(*args)


@pytest.fixture
def guards(monkeypatch):
    g = {
        "imu_intake": _Guard(navigation.imu_intake, (1, 2, 3), (4,)),
        "pressure_intake": _Guard(navigation.pressure_intake, (), (1, 2, 3)),
        "imu_pressure_intake": _Guard(navigation.imu_pressure_intake, (1, 2, 3), (4, 5, 6)),
        "navfix_intake": _Guard(navigation.navfix_intake, (1, 2, 3, 4), (5, 6)),
    }
    for name, guard in g.items():
        monkeypatch.setattr(navigation, name, guard)
    return g


@pytest.mark.parametrize(("seed", "k_quat"), [(1, 0.0), (2, 0.3)])
def test_foreign_inputs_take_the_general_path_with_the_plain_numbers(guards, seed, k_quat):
    """A 250 Hz IMU, 50 Hz pressure (half of them as the fused instant) and 5 Hz fix with attitude, every
    input in every kind: after each sample the state equals the plain estimator's bit for bit, the compiled
    intakes are only ever handed float64 vectors and floats, and both branches are taken."""
    rng = np.random.default_rng(seed)
    new, old = NavigationEstimator(k_quat=k_quat), PlainEstimator(k_quat=k_quat)
    t, depth = 0.0, 2.0
    for k in range(2500):
        t += 0.004
        acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.3, 3)
        gyr = rng.normal(0, 0.05, 3)
        mag = np.array([0.2, 0.02, 0.45]) + rng.normal(0, 0.01, 3) if rng.random() < 0.5 else None
        a, g, m = _kinds(acc, rng), _kinds(gyr, rng), None if mag is None else _kinds(mag, rng)
        ts = _stamp(t, rng)
        if k % 5 == 0:
            depth += rng.normal(0, 0.01)
            pa = P_ATM + RHO_G * depth + rng.normal(0, 20.0)
            pk = [pa, pa, np.float64(pa), int(pa), np.float32(pa)][int(rng.integers(5))]
            old.update_imu(ts, a, g, m), old.update_pressure(ts, pk)
            if rng.random() < 0.5 or not new.update_imu_pressure(ts, a, g, m, pk):
                new.update_imu(ts, a, g, m), new.update_pressure(ts, pk)
        else:
            old.update_imu(ts, a, g, m), new.update_imu(ts, a, g, m)
        if k % 50 == 25:
            pos = np.array([1.0, 2.0, depth]) + rng.normal(0, 0.1, 3)
            vel = rng.normal(0, 0.1, 3)
            quat = np.array([1.0, 0.01, -0.02, 0.03]) + rng.normal(0, 0.01, 4)
            quat /= np.linalg.norm(quat)
            args = (ts, _kinds(pos, rng), _kinds(vel, rng), _kinds(quat, rng) if rng.random() < 0.7 else None)
            old.update_navfix(*args), new.update_navfix(*args)
        _same(new, old, (seed, k))
    assert new.attitude_init and all(new.pos_init)
    # the compiled branch taken: the fused instant, the rarest, is tried at ~250 of the 500 pressure instants
    # and finds every input regular at ~1 in 7 of them (a vector is regular 9 times in 16, the stamp 19 in 20,
    # the pressure 3 in 5, the magnetometer None or regular 25 in 32): ~35 calls; the bound is half of that
    for name in ("imu_intake", "pressure_intake", "imu_pressure_intake"):
        assert guards[name].calls > 17, name
    assert guards["navfix_intake"].calls > 4  # 50 fixes, ~1 in 5 all regular: ~10 calls, half of that


def test_a_list_quaternion_gives_the_array_quaternions_numbers():
    """The in-process feeder hands the fix's quaternion as an array (the compiled branch); the HIL intake
    hands the wire's list (the general path): the same fix gives the same state."""
    a, b = NavigationEstimator(), NavigationEstimator()
    rng = np.random.default_rng(7)
    t = 0.0
    for k in range(600):
        t += 0.004
        acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.3, 3)
        gyr = rng.normal(0, 0.05, 3)
        for e in (a, b):
            e.update_imu(t, acc, gyr, None)
        if k % 50 == 10:
            pos, vel = rng.normal(0, 1.0, 3), rng.normal(0, 0.1, 3)
            q = np.array([1.0, 0.0, 0.0, 0.1]) / math.hypot(1.0, 0.1)
            a.update_navfix(t, pos, vel, q)
            b.update_navfix(t, pos, vel, list(q))
            _same(a, b, k)
    assert a.t_last["navfix"] is not None and all(a.pos_init)


@pytest.mark.parametrize(
    "bad",
    [[0.0, 0.0], np.zeros(2), np.zeros((3, 1)), "abc", np.array([0.0, math.nan, 0.0]), np.zeros(3, int)],
)
def test_refused_inputs_name_the_problem_as_the_plain_estimator_does(bad):
    """Errors come from the general path's checks, the same messages as the plain estimator's."""
    out = []
    for e in (NavigationEstimator(), PlainEstimator()):
        e.update_imu(0.0, np.array([0.0, 0.0, -9.8]), np.zeros(3))
        try:
            e.update_imu(0.004, bad, np.zeros(3))
            out.append("ok")
        except ValueError as err:
            out.append(str(err))
    assert out[0] == out[1]
