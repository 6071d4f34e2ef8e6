"""hil.run.inprocess: the frame feeder hands on the on-wire values, the recorder's columns and state rows,
and the runner's per-tick shortcuts against the plain path."""

from __future__ import annotations

import math

import numpy as np

from hil.scenarios.model import parse_scenario
from tests.bits import f32_oracle, same_bytes
from tests.hil.run._scenarios import BASE


def test_recorder_back_fills_columns_that_appear_or_pause():
    from hil.run.inprocess import _Recorder

    class Out:
        eta = nu = tau = np.zeros(6)
        commands = np.zeros(2)
        ref = None
        scale = 1.0

    rec = _Recorder(2)
    teles = [{"a": 1.0}, {"a": 2.0, "b": 20.0}, {"b": 30.0}, {"a": 4.0, "b": 40.0}, {"c": 5.0}]
    for k, tele in enumerate(teles):
        rec.add(0.02 * k, np.zeros(6), np.zeros(6), Out(), np.zeros(2), tele)
    arr = rec.arrays()
    nan = math.nan
    np.testing.assert_array_equal(arr["tele_a"], [1.0, 2.0, nan, 4.0, nan])
    np.testing.assert_array_equal(arr["tele_b"], [nan, 20.0, 30.0, 40.0, nan])
    np.testing.assert_array_equal(arr["tele_c"], [nan, nan, nan, nan, 5.0])


class _Inputs:
    """An AutopilotCore stand-in that keeps what the feeder hands it."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def on_imu(self, t, a, g, m=None):
        self.calls.append(("imu", t, np.array(a), np.array(g), None if m is None else np.array(m)))

    def on_pressure(self, t, p):
        self.calls.append(("pressure", t, p))

    def on_navfix(self, t, p, v, q=None):
        self.calls.append(("navfix", t, np.array(p), np.array(v), np.array(q), q))

    def on_gps(self, t, lat, lon, alt):
        self.calls.append(("gps", t, lat, lon, alt))


def test_frame_feeder_hands_on_the_wire_values():
    from common.geo import DEFAULT_ORIGIN
    from hil.run import inprocess as runner
    from vehicle_sim.sensors.imu import ImuSample
    from vehicle_sim.sensors.navfix import NavFixSample
    from vehicle_sim.sensors.pressure import PressureSample
    from vehicle_sim.sensors.suite import SensorFrame

    rng = np.random.default_rng(3)
    acc, gyr, mag = rng.standard_normal(3) * 9.8, rng.standard_normal(3) * 0.1, rng.standard_normal(3) * 0.4
    p = 101325.0 + 9806.65 * 2.123456789
    for mag_fresh in (True, False):
        imu = ImuSample(0.004, acc, gyr, mag, mag_fresh=mag_fresh)
        frame = SensorFrame(4000, imu, PressureSample(0.004, p, 15.0), None, None)
        fake = _Inputs()
        runner.frame_feeder(fake, DEFAULT_ORIGIN)(frame)
        kind, t, a, g, m = fake.calls[0]
        assert kind == "imu" and t == 0.004
        assert same_bytes(a, f32_oracle(acc)) and same_bytes(g, f32_oracle(gyr))
        assert (m is None) if not mag_fresh else same_bytes(m, f32_oracle(mag))
        assert fake.calls[1] == ("pressure", 0.004, float(np.float32(p / 100.0)) * 100.0)
    dropped = ImuSample(0.008, np.zeros(3), np.zeros(3), np.zeros(3), mag_fresh=False, fresh=False)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    nav = NavFixSample(
        0.008, rng.standard_normal(3), rng.standard_normal(3), q, np.zeros(3), np.ones(3), 0.1, 0.1, 0.1
    )
    fake = _Inputs()
    runner.feed_frame(fake, SensorFrame(8000, dropped, None, nav, None), DEFAULT_ORIGIN)
    assert [c[0] for c in fake.calls] == ["navfix"]  # an IMU dropout: no accel/gyro reach the autopilot
    assert same_bytes(fake.calls[0][2], f32_oracle(nav.position_ned))
    # the quaternion a float64 array as the position and velocity (the estimator's one compiled call; a list
    # made numba refuse it and the general path take every fix)
    quat = fake.calls[0][5]
    assert isinstance(quat, np.ndarray) and same_bytes(quat, f32_oracle(q))


def test_recorder_state_rows_equal_eta_nu_rows():
    from hil.run.inprocess import _Recorder
    from vehicle_sim.physics.dynamics import Plant
    from vehicles.model import load_vehicle

    class Out:
        eta = nu = tau = np.arange(6.0)
        commands = np.zeros(8)
        ref = None
        scale = 1.0

    plant = Plant(load_vehicle("bluerov2-heavy"))
    rng = np.random.default_rng(9)
    a, b = _Recorder(8), _Recorder(8)
    for k in range(40):
        plant.reset(rng.uniform(-3, 3, 6), rng.standard_normal(6))
        a.add(0.02 * k, plant.eta(), plant.nu(), Out(), np.zeros(8), {"x": float(k)})
        b.add_state(0.02 * k, plant.x, Out(), np.zeros(8), {"x": float(k)})
    ra, rb = a.arrays(), b.arrays()
    assert sorted(ra) == sorted(rb)
    assert all(same_bytes(ra[k], rb[k]) for k in ra)
    assert ra["eta"].shape == (40, 6) and np.all(np.isnan(ra["eta_ref"]))
    assert _Recorder(8).arrays()["eta"].shape == (0,)


def test_the_recorder_s_compiled_state_rows_equal_the_conversion_row_by_row():
    """states_eta (every row an add_state) against unit_quat_to_euler per row, bit for bit: quaternions of
    any norm, near the pitch singularity, negative w, NaN and inf entries; a recorder mixing both kinds of
    row takes the row-by-row path and gives the same numbers."""
    from common.frames import unit_quat_to_euler
    from hil.run.inprocess import _Recorder

    class Out:
        eta = nu = tau = np.arange(6.0)
        commands = np.zeros(2)
        ref = None
        scale = 1.0

    rng = np.random.default_rng(4)
    xs = [rng.standard_normal(13) * rng.choice([1e-3, 1.0, 1e3]) for _ in range(200)]
    s = np.sqrt(0.5)
    for q in ([s, 0.0, s, 0.0], [s, 1e-17, s, 0.0], [-1.0, 0, 0, 0], [np.nan, 0, 0, 1], [1.0, np.inf, 0, 0]):
        xs.append(np.concatenate([[1.0, np.nan, -np.inf], q, rng.standard_normal(6)]))
    rec, mixed = _Recorder(2), _Recorder(2)
    for k, x in enumerate(xs):
        rec.add_state(0.02 * k, x.copy(), Out(), np.zeros(2), {})
        if k == 7:
            mixed.add(
                0.02 * k,
                np.concatenate([x[0:3], unit_quat_to_euler(x[3:7])]),
                x[7:13],
                Out(),
                np.zeros(2),
                {},
            )
        else:
            mixed.add_state(0.02 * k, x.copy(), Out(), np.zeros(2), {})
    r, m = rec.arrays(), mixed.arrays()
    ref_eta = np.array([np.concatenate([x[0:3], unit_quat_to_euler(x[3:7])]) for x in xs])
    assert same_bytes(r["eta"], ref_eta) and same_bytes(r["nu"], np.array([x[7:13] for x in xs]))
    assert sorted(r) == sorted(m) and all(same_bytes(r[k], m[k]) for k in r)
    assert r["eta"].flags.c_contiguous and r["nu"].flags.c_contiguous


def test_runner_shortcuts_change_no_number(monkeypatch):
    """The same run with the shortcuts off (set_commands every tick, eta and nu from the plant each step):
    bit for bit the same arrays and events; with them on, set_commands is left out on most ticks."""
    import hil.run.inprocess as inprocess
    from hil.run.inprocess import run_inprocess
    from hil.run.sim_side import ScenarioSimCore

    calls = {"n": 0}
    plain_set = ScenarioSimCore.set_commands

    def counting(self, c):
        calls["n"] += 1
        plain_set(self, c)

    monkeypatch.setattr(ScenarioSimCore, "set_commands", counting)
    sc = parse_scenario(BASE)
    fast = run_inprocess(sc, progress=False)
    n_fast = calls["n"]

    class NotThisPlant:  # the runner then treats the plant as an unknown one: no shortcut
        pass

    with monkeypatch.context() as m:
        m.setattr(inprocess, "RigidBodyPlant", NotThisPlant)
        calls["n"] = 0
        plain = run_inprocess(sc, progress=False)
    n_plain = calls["n"]
    ticks = round((sc.duration_s + fast.info["warmup_s"]) / fast.info["imu_period_s"])
    assert n_plain == ticks
    assert n_fast < 0.5 * ticks  # every tick in the warm-up and the fault window, else per step
    assert [n for _, n in fast.events] == [n for _, n in plain.events] and len(fast.events) == 3
    assert sorted(fast.arrays) == sorted(plain.arrays)
    for k in fast.arrays:
        assert same_bytes(fast.arrays[k], plain.arrays[k]), k
    dead = fast.arrays["forces"][:, 2]
    t = fast.arrays["t"]
    w = dead[(t > 0.52) & (t < 0.9)]  # the dead thruster winds down (its motor lag) in the fault window
    assert abs(w[0]) > 0.1 and abs(w[-1]) < 0.01 * abs(w[0]) and np.all(np.diff(np.abs(w)) <= 0)
