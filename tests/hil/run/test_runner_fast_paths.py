"""The in-process runner's per-tick shortcuts (hil.run.inprocess, hil.run.sim_side,
vehicle_sim.physics.events)
give the numbers of the plain code they replace: set_commands left out when it would change nothing, the
recorder's eta/nu built from
the plant state after the loop, the position trigger's distance."""

from __future__ import annotations

import math

import numpy as np

from hil.scenarios.model import parse_scenario

SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 0.0, 3.4028235e38, 3.4028236e38, 1e-46, -1e300]


def _f32_ref(a) -> np.ndarray:
    with np.errstate(over="ignore"):
        return np.asarray(a, dtype=np.float32).astype(float)


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()  # bit for bit (NaN, -0.0 included)


class _Inputs:
    """An AutopilotCore stand-in that keeps what the feeder hands it."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def on_imu(self, t, a, g, m=None):
        self.calls.append(("imu", t, np.array(a), np.array(g), None if m is None else np.array(m)))

    def on_pressure(self, t, p):
        self.calls.append(("pressure", t, p))

    def on_navfix(self, t, p, v, q=None):
        self.calls.append(("navfix", t, np.array(p), np.array(v), np.array(q)))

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
        assert _same(a, _f32_ref(acc)) and _same(g, _f32_ref(gyr))
        assert (m is None) if not mag_fresh else _same(m, _f32_ref(mag))
        assert fake.calls[1] == ("pressure", 0.004, float(np.float32(p / 100.0)) * 100.0)
    dropped = ImuSample(0.008, np.zeros(3), np.zeros(3), np.zeros(3), mag_fresh=False, fresh=False)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    nav = NavFixSample(
        0.008, rng.standard_normal(3), rng.standard_normal(3), q, np.zeros(3), np.ones(3), 0.1, 0.1, 0.1
    )
    fake = _Inputs()
    runner.feed_frame(fake, SensorFrame(8000, dropped, None, nav, None), DEFAULT_ORIGIN)
    assert [c[0] for c in fake.calls] == ["navfix"]  # an IMU dropout: no accel/gyro reach the autopilot
    assert _same(fake.calls[0][2], _f32_ref(nav.position_ned))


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
    assert all(_same(ra[k], rb[k]) for k in ra)
    assert ra["eta"].shape == (40, 6) and np.all(np.isnan(ra["eta_ref"]))
    assert _Recorder(8).arrays()["eta"].shape == (0,)


def test_position_trigger_decides_like_linalg_norm():
    from vehicle_sim.physics.events import Trigger

    rng = np.random.default_rng(11)
    target = np.array([6.0, 0.0, 3.0])
    for _ in range(2000):
        pos = target + rng.standard_normal(3) * rng.choice([1e-3, 0.1, 1.0])
        d = float(np.linalg.norm(pos - target))
        for r in (d, np.nextafter(d, 0.0), np.nextafter(d, 1.0), 0.1):
            trig = Trigger(at_position_ned=target, radius_m=float(r))
            assert trig.is_met(0.0, pos, set()) == (d <= r)


BASE = {
    "name": "fast-paths",
    "vehicle": "bluerov2-heavy",
    "duration_s": 2.0,
    "warmup_s": 0.3,
    "seed": 4,
    "initial": {"eta": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]},
    "mission": {"waypoints": [[0.6, 0.0, 1.2]], "speed_m_s": 0.3},
    "events": [
        {"type": "fault", "target": "thruster", "mode": "dead", "index": 2, "at_s": 0.508, "duration_s": 0.4},
        {"type": "kick", "wrench_body": [20.0, 0, 0, 0, 0, 2.0], "duration_s": 0.2,
         "trigger": {"at_time_s": 1.2}},
        {"type": "buoyancy", "delta_n": 3.0,
         "trigger": {"at_position_ned": [0.0, 0.0, 1.0], "radius_m": 0.5}},
    ],
}  # fmt: skip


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
        assert _same(fast.arrays[k], plain.arrays[k]), k
    dead = fast.arrays["forces"][:, 2]
    t = fast.arrays["t"]
    w = dead[(t > 0.52) & (t < 0.9)]  # the dead thruster winds down (its motor lag) in the fault window
    assert abs(w[0]) > 0.1 and abs(w[-1]) < 0.01 * abs(w[0]) and np.all(np.diff(np.abs(w)) <= 0)


def test_sense_gate_runs_once_at_the_start_tick():
    from hil.run.sim_side import build_sim_core
    from vehicle_sim.simulator import SimulatorCore

    sc = parse_scenario(BASE)
    core = build_sim_core(sc, 1.0 / sc.loop_rate_hz)
    seen = []
    core.gate = lambda: seen.append(core.t_us)
    while core.t_us < core.start_us + 3 * core.period_us:
        core.sense()
        core.set_commands(np.zeros(core.n))
        core.advance()
    assert seen == [core.start_us]
    assert core.sense.__func__ is SimulatorCore.sense  # after the start: no gate check per tick


def test_progress_prints_every_percentage_once():
    import io
    import re

    from hil.run.result import Progress

    for total, step in ((150.0, 0.02), (3.0, 0.02), (7.3, 0.004)):
        buf = io.StringIO()
        bar = Progress(total, stream=buf)
        n = round(total / step)
        for k in range(n + 1):
            bar.update(k * step)
        pcts = [int(m) for m in re.findall(r"\]\s+(\d+)%", buf.getvalue())]
        expected = sorted({int(100 * min(max(k * step / total, 0.0), 1.0)) for k in range(n + 1)})
        assert pcts == expected
