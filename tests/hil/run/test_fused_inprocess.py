"""The in-process loops' fused IMU-only ticks (hil.run.fused_inprocess) against the plain ticks they stand
for, bit for bit: the scenario runner (faults, events, a reference path, the truth-feedback mode) and the
bench loop with the fused path and with it off (FusedImuTicks.make -> None: the plain loop, the oracle), the
whole final state compared (plant, estimator, IMU, draw stream, clocks); a sample the estimator's intake
refuses inside a block; and the parts it must not take (another plant, a wrapped core, another
estimator)."""

from __future__ import annotations

import numpy as np
import pytest

import hil.commands.bench as bench
import hil.run.fused_inprocess as fused_inprocess
import hil.run.inprocess as inprocess
from autopilot.commander import Commander
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.estimation.navigation import NavigationEstimator
from hil.run.fused_inprocess import FusedImuTicks
from hil.scenarios.model import parse_scenario
from tests.bits import same_bytes
from tests.hil.run._scenarios import BASE
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.physics.multicopter import MulticopterPlant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.model import load_vehicle
from vehicles.multicopter import load_multicopter

QUIET = {k: v for k, v in BASE.items() if k != "events"} | {"name": "quiet", "duration_s": 3.0}
REFERENCE = {k: v for k, v in QUIET.items() if k != "mission"} | {
    "name": "reference",
    "reference": {"type": "steps", "steps": [{"at_s": 0.5, "eta": [0.0, 0.0, 1.3, 0.0, 0.0, 0.0]}]},
}


def _final(sim, core) -> list:
    """Everything a tick changes, as bytes and numbers (the draw streams as the draws not handed out)."""
    est = core.estimator
    est = getattr(est, "_est", est)
    sensors = sim.sensors
    st, draws, _ = sensors.imu.kernel_state()
    _, pdraws = sensors.pressure.kernel_state()
    last = sim.faults.last
    imu, pr = last["imu"], last.get("pressure")
    return [
        sim.plant.x.tobytes(), sim.plant.t, est._s.tobytes(), st.tobytes(), draws._buf[draws._i :].tobytes(),
        pdraws._buf[pdraws._i :].tobytes(), sim.t_us, [g.next_us for g in sensors._g], sensors.slow_next_us,
        sim.truth_gate.next_us, sim.faults._t, sim.cmd_bytes,
        imu.t_s, imu.accel.tobytes(), imu.gyro.tobytes(), imu.mag.tobytes(), imu.mag_fresh,
        None if pr is None else (pr.t_s, pr.abs_pressure_pa, pr.temperature_c, type(pr.abs_pressure_pa)),
    ]  # fmt: skip


def _runner(monkeypatch, sc, fused: bool, feedback: str):
    made, sims = [], []
    make, build = FusedImuTicks.make, inprocess.build_sim_core

    def keep_sim(*a):
        sims.append(build(*a))
        return sims[-1]

    def keep_fused(sim, core, wire):
        made.append((make(sim, core, wire) if fused else None, core))
        return made[-1][0]

    with monkeypatch.context() as m:
        m.setattr(inprocess, "build_sim_core", keep_sim)
        m.setattr(FusedImuTicks, "make", staticmethod(keep_fused))
        r = inprocess.run_inprocess(sc, progress=False, feedback=feedback)
    f, core = made[0]
    counts = (f.ticks, f.instants, f.heads) if f is not None else (0, 0, 0)
    return r, _final(sims[0], core), *counts


@pytest.mark.parametrize(
    ("data", "feedback"), [(BASE, "estimate"), (QUIET, "estimate"), (QUIET, "truth"), (REFERENCE, "estimate")]
)
def test_the_runner_with_fused_ticks_equals_the_plain_runner_bit_for_bit(monkeypatch, data, feedback):
    sc = parse_scenario(data)
    a, fa, n, inst, heads = _runner(monkeypatch, sc, True, feedback)
    b, fb, n_plain, _, _ = _runner(monkeypatch, sc, False, feedback)
    assert n_plain == 0
    assert a.events == b.events
    assert sorted(a.arrays) == sorted(b.arrays)
    for k in a.arrays:
        assert same_bytes(a.arrays[k], b.arrays[k]), k
    assert fa == fb
    ticks = round(sc.duration_s / a.info["imu_period_s"])
    if data is BASE:  # a fault, a kick and a position trigger pending most of the run: fused only after
        assert 0 < n < 0.5 * ticks and heads > 0
    else:  # 4 of 5 ticks after the start (250 Hz IMU, 50 Hz control, slower sensors on control ticks)
        assert 0.75 * ticks <= n <= 0.8 * ticks
        # the control ticks but the fix's (5 Hz): 9 in 10 instants sensed fused
        assert 0.85 * ticks / 5 <= inst <= 0.9 * ticks / 5
        # every control tick's advance (a fix's too) at the head of the block after it
        assert 0.95 * ticks / 5 <= heads <= ticks / 5


def _bench_run(monkeypatch, fused: bool, secs: float) -> tuple[dict, bytes]:
    plants = []

    class Kept(Plant):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            plants.append(self)

    with monkeypatch.context() as m:
        m.setattr(bench, "Plant", Kept)
        if not fused:
            m.setattr(FusedImuTicks, "make", staticmethod(lambda *a, **k: None))
        r = bench.run_inprocess("bluerov2-heavy", secs)
    return r, plants[0].x.tobytes()


def test_the_bench_loop_with_fused_ticks_equals_the_plain_loop(monkeypatch):
    a, xa = _bench_run(monkeypatch, True, 3.0)
    b, xb = _bench_run(monkeypatch, False, 3.0)
    assert xa == xb and a["depth_m"] == b["depth_m"]
    assert a["fused_us_per_s"] > 0.0 and b["fused_us_per_s"] == 0.0


def _pair(seed: int = 3):
    """A SimulatorCore and AutopilotCore as the bench loop builds them."""
    veh = load_vehicle("bluerov2-heavy")
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    sim = SimulatorCore(Plant(veh), SensorSuite(cfg, seed=seed), len(veh.thrusters))
    return sim, AutopilotCore(veh, Commander(), CoreConfig(loop_rate_hz=50.0))


def _drive(sim, ap, fused, end_us: int, poke, at_us: int = 600_000) -> None:
    """The bench loop's ticks up to end_us (fused where it can from at_us on, when fused is given);
    poke(sim, ap) before the tick at at_us."""
    sensed = False
    while sim.t_us < end_us:
        if sim.t_us == at_us:
            poke(sim, ap)
        if fused is not None and sim.t_us >= at_us and not sensed:
            m = fused.span(None, end_us)
            if m:
                fused.run(m)
                sensed = fused.sensed
                if not sensed:
                    continue
        t = sim.t_us * 1e-6
        if not sensed:
            frame, _, _ = sim.sense()
            if frame.imu is not None:
                imu = frame.imu
                ap.on_imu(t, imu.accel, imu.gyro, imu.mag if imu.mag_fresh else None)
            if frame.pressure is not None:
                ap.on_pressure(t, frame.pressure.abs_pressure_pa)
            if frame.navfix is not None:
                fx = frame.navfix
                ap.on_navfix(fx.t_s, fx.position_ned, fx.velocity_body, fx.q_wxyz)
        if ap.control_due(t):
            sim.set_commands(ap.step(t).commands)
        sensed = False
        if fused is not None and sim.t_us >= at_us:
            m = fused.span(None, end_us, after=True)
            if m:
                fused.run(m)
                sensed = fused.sensed
                continue
        sim.advance()


def _unlevel(sim, ap) -> None:
    ap.estimator.attitude_init = False  # the next IMU sample is not the intake's regular case


def test_a_refused_sample_inside_a_block_takes_the_general_path():
    """The estimator unlevelled mid-run: the next sample is refused by the compiled intake inside a block
    and finished the plain way (the general path re-levels): the same state as the plain loop's."""
    out = []
    for use in (True, False):
        sim, ap = _pair()
        f = FusedImuTicks(sim, ap, ap.estimator, False) if use else None
        _drive(sim, ap, f, 1_200_000, _unlevel)
        out.append((_final(sim, ap), (f.ticks, f.heads) if f is not None else (0, 0)))
    assert out[0][0] == out[1][0]
    assert min(out[0][1]) > 0 and ap.estimator.attitude_init


def _surface(sim, ap) -> None:
    sim.plant.truth_arrays()[5][2] = -0.5  # the kept truth's depth: the instant's pressure at the surface


@pytest.mark.parametrize(("poke", "with_mag"), [(_unlevel, True), (_unlevel, False), (_surface, True)])
def test_a_refused_intake_at_the_instant_takes_the_general_path(poke, with_mag):
    """At a control instant (0.62 s: IMU, pressure and the magnetometer due, no fix; without the
    magnetometer too) the IMU sample the intake refuses (an unlevelled filter) or the pressure it refuses (at
    the surface: the one-sided update) is finished the plain way: the same state as the plain loop's."""
    out = []
    for use in (True, False):
        sim, ap = _pair()
        if not with_mag:
            sim.sensors._g[1].next_us = 1 << 62  # the magnetometer never due
        f = FusedImuTicks(sim, ap, ap.estimator, False) if use else None
        _drive(sim, ap, f, 1_000_000, poke, at_us=620_000)
        out.append((_final(sim, ap), f.instants if f is not None else 0))
    assert out[0][0] == out[1][0]
    assert out[0][1] > 0 and ap.estimator.attitude_init


def test_the_instant_is_sensed_only_where_the_plain_sense_takes_imu_and_pressure():
    sim, ap = _pair()
    f = FusedImuTicks(sim, ap, ap.estimator, False)
    _drive(sim, ap, None, 620_000, lambda *a: None)  # the plain ticks up to a control instant
    assert sim.sensors.imu_pressure_instant(620_000) is True  # the magnetometer due too
    assert f.span(None, 10**9) == 1 and f.span(None, 620_000) == 0  # the instant alone; none at the end
    assert sim.sensors.imu_pressure_instant(600_000) is None  # before the gates' next times
    assert sim.sensors.imu_pressure_instant(800_000) is None  # a fix due (5 Hz)
    f.span(None, 10**9)
    assert f.run(1) == 0 and f.sensed and f.instants == 1 and sim.t_us == 620_000
    assert sim.sensors.slow_next_us == 640_000 and sim.sensors.imu_gate.next_us == 624_000
    assert sim.sensors.imu_pressure_instant(624_000) is None  # the pressure's next tick is 640_000


def test_a_pressure_the_sensor_raises_for_is_left_to_the_plain_tick():
    """An infinite depth at a control instant: the quantisation of the plain sensor raises (round(inf)),
    the fused instant leaves the tick to it, so the same error at the same tick."""
    msgs = []
    for use in (True, False):
        sim, ap = _pair()
        f = FusedImuTicks(sim, ap, ap.estimator, False) if use else None

        def deep(sim, ap) -> None:
            sim.plant.truth_arrays()[5][2] = np.inf

        with pytest.raises(OverflowError) as err:
            _drive(sim, ap, f, 1_000_000, deep, at_us=620_000)
        msgs.append((str(err.value), sim.t_us, sim.sensors.imu.kernel_state()[0].tobytes()))
        assert f is None or f.instants == 0
    assert msgs[0] == msgs[1]


def test_a_non_finite_sample_raises_as_the_plain_tick_does():
    msgs = []
    for use in (True, False):
        sim, ap = _pair()
        f = FusedImuTicks(sim, ap, ap.estimator, False) if use else None

        def blow_up(sim, ap) -> None:
            sim.plant.truth_arrays()[5][13] = np.nan  # the kept truth's specific force: the next IMU sample

        with pytest.raises(ValueError) as err:
            _drive(sim, ap, f, 1_200_000, blow_up)
        msgs.append((str(err.value), sim.t_us))
    assert msgs[0] == msgs[1]
    assert msgs[0][0].startswith("accel is not finite")


def test_unknown_parts_are_never_fused():
    """Only a rigid Plant in a plain SimulatorCore (or ScenarioSimCore) with the plain estimator intake."""
    sim, ap = _pair()
    assert FusedImuTicks.make(sim, ap, True) is not None
    quad = load_multicopter("quad-x")
    veh = load_vehicle("bluerov2-heavy")
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    other = SimulatorCore(MulticopterPlant(quad), SensorSuite(cfg, seed=1), 4)
    assert FusedImuTicks.make(other, ap, True) is None  # not the Plant whose arrays it knows

    sim, ap = _pair()
    sim.plain_tick = False  # an instance's wrapper (hil.run.scenario_sim's recorder)
    assert FusedImuTicks.make(sim, ap, True) is None
    sim, ap = _pair()
    sim.advance = lambda: SimulatorCore.advance(sim)
    assert FusedImuTicks.make(sim, ap, True) is None

    class Mine(NavigationEstimator):
        def update_imu(self, *a, **k) -> None:
            super().update_imu(*a, **k)

    sim, ap = _pair()
    ap.estimator = Mine()
    assert FusedImuTicks.make(sim, ap, True) is None
    sim, ap = _pair()
    ap.on_imu = lambda *a: None
    assert FusedImuTicks.make(sim, ap, True) is None
    sim, ap = _pair()
    ap.estimator = inprocess.TruthFeedback(ap.estimator, sim.plant)
    assert FusedImuTicks.make(sim, ap, True).est is ap.estimator._est
    assert fused_inprocess.imu_intake_advance.signatures  # warmed at make
