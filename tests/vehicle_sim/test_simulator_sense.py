"""SimulatorCore.sense against the plain sense it replaced (kept here as the oracle): the same frames, truth
and truth gate, bit for bit, tick by tick over long runs with every sensor rate, faults scheduled, active
and cleared, dropouts, resets, both plants (rigid body, multicopter), a plant without the rigid-body state
and the air barometer; and the same error where the plain code raises.

The oracle is the code as it stood before the sensors read the truth as one vector: Truth built of four
views of the plant's truth vector, the fault board updated and filtering every frame, each sensor sampled
from the Truth's fields (the IMU through imu_tick, the pressure through PressureSpec.pressure_at, the fix's
attitude in Python). It runs on a twin core (same vehicle, seeds, commands), so every draw is compared too.
"""

from __future__ import annotations

import math
import struct
from dataclasses import fields, replace

import numpy as np
import pytest

from common.frames import quat_mul4, quat_to_rot_into, quat_unit4
from vehicle_sim.faults.board import FaultSpec
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.gps import GpsSample
from vehicle_sim.sensors.imu import ImuSample, imu_tick
from vehicle_sim.sensors.navfix import NavFixSample, navfix_arith
from vehicle_sim.sensors.pressure import PressureSample, isa_temperature_c
from vehicle_sim.sensors.suite import SensorConfig, SensorFrame, SensorSuite
from vehicle_sim.sensors.truth import Truth
from vehicle_sim.simulator import SimulatorCore


# --------------------------------------------------------------------------------------------- the oracle
def plain_truth(core) -> Truth:
    if core._rigid:
        v = core.plant.truth_vector()
        return Truth(core.t_us * 1e-6, v[0:3], v[3:7], v[7:13], v[13:16])
    return core.truth()


def plain_imu(imu, truth: Truth, with_mag: bool) -> ImuSample:
    zs = imu._z
    i = zs._i
    if i + imu._n_max > zs._buf.shape[0]:
        zs._refill(imu._n_max)
        i = 0
    out = np.empty(9)
    t = truth.t_s
    mb = imu._no_mag
    if with_mag:
        quat_to_rot_into(np.asarray(truth.q_wxyz, dtype=np.float64), imu._r)
        mb = imu._field_ned @ imu._r
    zs._i = imu_tick(zs._buf, i, t, with_mag, imu._st, truth.specific_force_body, truth.nu, mb, out)
    return ImuSample(t, out[0:3], out[3:6], out[6:9], with_mag, True)


def plain_pressure(ps, truth: Truth) -> PressureSample:
    s = ps.spec
    zs = ps._z
    z = truth.depth_m if not ps._has_lever else truth.depth_m + float(truth.r_nb[2] @ ps._lever)
    p = s.pressure_at(z) + s.noise_std_pa * zs.one()
    step = ps._step_pa
    if step > 0.0:
        p = s.atmosphere_pa + round((p - s.atmosphere_pa) / step) * step
    t0 = isa_temperature_c(s.home_alt_m - z) if s.medium == "air" else s.temperature_c
    return PressureSample(truth.t_s, p, t0 + s.temperature_noise_std_c * zs.one())


def plain_quat_perturb(q_wxyz, dtheta) -> np.ndarray:
    w, x, y, z = quat_unit4(*(float(v) for v in q_wxyz))
    d0, d1, d2 = (float(v) for v in dtheta)
    ang = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    k = 0.5 - ang * ang / 48.0 + ang**4 / 3840.0 if ang <= 1e-3 else math.sin(ang / 2) / ang
    out = np.array(quat_mul4(w, x, y, z, math.cos(ang / 2), k * d0, k * d1, k * d2))
    return -out if out[0] < 0.0 else out


def plain_navfix(nf, truth: Truth) -> NavFixSample:
    s = nf.spec
    buf, i = nf._z.reserve(12)
    out = np.empty(12)
    p, nu = np.asarray(truth.p_ned, dtype=np.float64), np.asarray(truth.nu, dtype=np.float64)
    navfix_arith(buf, i, p, nu, nf._std, out)
    q = plain_quat_perturb(truth.q_wxyz, out[9:12])
    return NavFixSample(
        truth.t_s, out[0:3], out[3:6], q, out[6:9], nf._pos_std.copy(), s.velocity_noise_std_m_s,
        s.attitude_noise_std_rad, s.rate_noise_std_rad_s,
    )  # fmt: skip


def plain_gps(gps, truth: Truth) -> GpsSample | None:
    if not truth.depth_m < gps.spec.max_depth_m:
        return None
    s = gps.spec
    z = gps._z.take(6)
    std = np.array([s.horizontal_std_m, s.horizontal_std_m, s.vertical_std_m])
    pos = truth.p_ned + std * z[0:3]
    vel = truth.v_ned + s.velocity_std_m_s * z[3:6]
    return GpsSample(truth.t_s, pos, vel, s.horizontal_std_m, s.vertical_std_m, s.satellites)


def plain_suite(suite: SensorSuite, t_us: int, truth: Truth) -> SensorFrame:
    gi, gm, gp, gn, gg = suite._g
    imu = None
    if t_us >= gi.next_us and gi.due(t_us):
        if t_us < suite.slow_next_us:
            return SensorFrame(t_us, plain_imu(suite.imu, truth, False), None, None, None)
        imu = plain_imu(suite.imu, truth, t_us >= gm.next_us and gm.due(t_us))
    pressure = plain_pressure(suite.pressure, truth) if t_us >= gp.next_us and gp.due(t_us) else None
    navfix = plain_navfix(suite.navfix, truth) if t_us >= gn.next_us and gn.due(t_us) else None
    gps = plain_gps(suite.gps, truth) if t_us >= gg.next_us and gg.due(t_us) else None
    suite.slow_next_us = min(gm.next_us, gp.next_us, gn.next_us, gg.next_us)
    return SensorFrame(t_us, imu, pressure, navfix, gps)


def plain_sense(core) -> tuple[SensorFrame, Truth, bool]:
    t_us = core.t_us
    truth = plain_truth(core)
    core.faults.update(t_us * 1e-6)
    frame = core.faults.filter_frame(plain_suite(core.sensors, t_us, truth))
    gate = core.truth_gate
    return frame, truth, t_us >= gate.next_us and gate.due(t_us)


# --------------------------------------------------------------------------------------------- comparing
def bits(x):
    """What must be equal: an array's dtype, shape and bytes; a float's type and bytes; else the value."""
    if isinstance(x, np.ndarray):
        return ("array", x.dtype.str, x.shape, x.tobytes())
    if isinstance(x, float):
        return (type(x), struct.pack("<d", x))
    return (type(x), x)


def sample_bits(s):
    if s is None:
        return None
    return (type(s), tuple((f.name, bits(getattr(s, f.name))) for f in fields(s)))


def frame_bits(frame: SensorFrame, truth: Truth, due: bool):
    return (
        frame.t_us,
        sample_bits(frame.imu),
        sample_bits(frame.pressure),
        sample_bits(frame.navfix),
        sample_bits(frame.gps),
        bits(truth.t_s),
        tuple(bits(np.asarray(getattr(truth, n))) for n in ("p_ned", "q_wxyz", "nu", "specific_force_body")),
        bits(truth.depth_m),
        bits(truth.r_nb),
        due,
    )


def core_bits(core):
    """The state a sense leaves: gates, draws (the values still to come), IMU state, fault board."""
    su = core.sensors
    draws = [s._z for s in (su.imu, su.pressure, su.navfix, su.gps)]
    return (
        tuple(g.next_us for g in su._g),
        su.slow_next_us,
        core.truth_gate.next_us,
        su.imu._st.tobytes(),
        tuple(
            (d._i, len(d._buf), d._buf[d._i : d._i + 16].tobytes(), str(d.rng.bit_generator.state))
            for d in draws
        ),
        core.faults._t,
        tuple(sorted((k, sample_bits(v)) for k, v in core.faults.last.items() if not isinstance(v, tuple))),
        tuple(core.faults.log),
    )


# --------------------------------------------------------------------------------------------- rigs
FAULTS = (  # (at_s, spec): every sensor target and mode, overlapping, ended by duration or clear
    (0.6, FaultSpec("imu", "spike", duration_s=0.5, magnitude=3.0)),
    (0.9, FaultSpec("pressure", "freeze", duration_s=0.7)),
    (1.3, FaultSpec("nav", "dropout", duration_s=0.5)),
    (1.5, FaultSpec("imu", "freeze", duration_s=0.4)),
    (2.1, FaultSpec("imu", "dropout", duration_s=0.3)),
    (2.2, FaultSpec("pressure", "spike")),
    (2.9, FaultSpec("pressure", "clear")),
    (3.0, FaultSpec("nav", "spike", duration_s=0.8, magnitude=4.0)),
    (3.3, FaultSpec("nav", "freeze", duration_s=0.6)),
    (4.1, FaultSpec("imu", "bias", magnitude=0.2)),
    (4.3, FaultSpec("pressure", "dropout", duration_s=0.2)),
    (4.6, FaultSpec("nav", "bias", duration_s=0.3)),
    (4.8, FaultSpec("pressure", "bias", duration_s=0.4)),
    (5.0, FaultSpec("thruster", "dead", index=2, duration_s=0.5)),
    (5.5, FaultSpec("all", "clear")),
    (6.0, FaultSpec("leak", "on", duration_s=0.3)),
)


def twin(make_plant, cfg: SensorConfig, n: int, seed: int = 7, truth_hz: float = 50.0):
    """Two cores alike in every number: (the plain one, the one under test)."""
    return tuple(
        SimulatorCore(make_plant(), SensorSuite(cfg, seed=seed), n, truth_rate_hz=truth_hz, fault_seed=seed)
        for _ in range(2)
    )


def run_twins(
    a, b, ticks: int, rng, faults=True, resets=(), truth_rates=(), live=(), mean=0.0, std=0.5, level=False
) -> dict:
    """Drive both cores tick by tick (random commands at a control rate, the same for every thruster when
    ``level``), comparing every sense. Returns counts of what the run covered."""
    if faults:
        for at, spec in FAULTS:
            for core in (a, b):
                core.faults.schedule(spec, at)
    n = a.n
    cmds = np.zeros(n)
    seen = {"imu": 0, "mag": 0, "pressure": 0, "navfix": 0, "gps": 0, "due": 0, "faulty": 0, "quiet": 0}
    for k in range(ticks):
        if k in resets:
            for core in (a, b):
                core.plant.reset(eta0=[0.0, 0.0, 0.05, 0.0, 0.0, 0.3])
        if k in truth_rates:
            for core in (a, b):
                core.set_truth_rate(truth_rates[k])
        if k in live:  # a fault applied between ticks (the live command port's way)
            for core in (a, b):
                core.faults.apply(live[k], core.t_s)
        fa, ta, da = plain_sense(a)
        fb, tb, db = b.sense()
        assert frame_bits(fa, ta, da) == frame_bits(fb, tb, db), f"tick {k} t_us {a.t_us}"
        assert core_bits(a) == core_bits(b), f"tick {k}"
        seen["imu"] += fb.imu is not None
        seen["mag"] += fb.imu is not None and fb.imu.mag_fresh
        seen["pressure"] += fb.pressure is not None
        seen["navfix"] += fb.navfix is not None
        seen["gps"] += fb.gps is not None
        seen["due"] += db
        seen["faulty"] += bool(b.faults.active)
        seen["quiet"] += b.faults.idle
        if k % 5 == 0:
            cmds = np.clip(rng.normal(mean, std, 1 if level else n) * np.ones(n), -1.0, 1.0)
            if k % 35 == 0:
                cmds[:] = 0.0
        for core in (a, b):
            core.set_commands(cmds)
            core.advance()
        if a._rigid:
            assert a.plant._y.tobytes() == b.plant._y.tobytes()
    return seen


def _rov_cfg(veh):
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    return cfg


# --------------------------------------------------------------------------------------------- tests
def test_sense_equals_the_plain_sense_with_faults_resets_and_the_surface_gps(rov):
    """bluerov2-heavy from 5 cm deep (GPS fixes until it dives), 2000 ticks (8 s): every fault mode, two
    resets (the kept truth invalid), truth rates changed and switched off, a fault applied between ticks."""
    cfg = _rov_cfg(rov)

    def plant():
        p = Plant(rov)
        p.reset(eta0=[0.0, 0.0, 0.05, 0.0, 0.0, 0.3])
        return p

    a, b = twin(plant, cfg, len(rov.thrusters))
    rng = np.random.default_rng(3)
    live = {1200: FaultSpec("imu", "spike", duration_s=0.2), 1260: FaultSpec("nav", "freeze", duration_s=0.3)}
    seen = run_twins(
        a, b, 2000, rng, resets=(700, 701, 1500), truth_rates={300: 7.0, 900: 0.0, 1100: 50.0}, live=live
    )
    # every tick samples the IMU, the IMU dropout (0.3 s) clears 15 of 400 magnetometer ticks, the pressure
    # dropout (0.2 s) 10 of 400 pressure ticks, the nav dropout 2-3 of 40 fixes
    assert seen["imu"] == 2000 and seen["mag"] == 385 and seen["pressure"] == 390
    assert 36 <= seen["navfix"] <= 38
    assert seen["gps"] > 0 and seen["due"] > 0 and seen["faulty"] > 500 and seen["quiet"] > 400


@pytest.mark.parametrize(
    "rates",
    [
        dict(imu_hz=200.0, pressure_hz=7.0, navfix_hz=3.0, gps_hz=2.0),  # periods that share no tick
        dict(imu_hz=333.0, pressure_hz=50.0, navfix_hz=10.0, gps_hz=5.0),  # a period of 3003 us
        dict(imu_hz=100.0, pressure_hz=100.0, navfix_hz=100.0, gps_hz=100.0),  # every sensor every tick
        dict(imu_hz=250.0, pressure_hz=400.0, navfix_hz=1.0, gps_hz=0.5),  # faster than the IMU tick
    ],
)
def test_sense_equals_the_plain_sense_at_every_sensor_rate(rov, rates):
    """Other rates, a magnetometer at 33 Hz with a bias walk, a pressure port off the centre (lever arm),
    no quantisation: 1500 ticks with faults."""
    cfg = _rov_cfg(rov).with_rates(**rates)
    cfg = replace(
        cfg,
        imu=replace(cfg.imu, mag_rate_hz=33.0, mag_bias_rw=1e-4),
        pressure=replace(cfg.pressure, position_body_m=(0.2, -0.1, 0.15), resolution_m=0.0),
    )

    def plant():
        p = Plant(rov)
        p.reset(eta0=[1.0, -2.0, 0.1, 0.1, -0.05, 2.0], nu0=[0.2, 0.0, 0.1, 0.0, 0.05, 0.1])
        return p

    a, b = twin(plant, cfg, len(rov.thrusters), seed=11, truth_hz=rates["navfix_hz"])
    seen = run_twins(a, b, 1500, np.random.default_rng(5))
    assert seen["imu"] > 0 and seen["mag"] > 0 and seen["pressure"] > 0 and seen["navfix"] > 0


def test_sense_equals_the_plain_sense_for_the_multicopter_in_air():
    """quad-x (MulticopterPlant, a rigid body of its own): the ISA barometer, GPS at every height."""
    from vehicle_sim import multicopter_sim as ms
    from vehicle_sim.physics.multicopter import MulticopterPlant
    from vehicles.multicopter import load_multicopter

    quad = load_multicopter("quad-x")
    cfg, _ = ms.air_sensor_config(quad, home_alt_m=120.0)

    def plant():
        p = MulticopterPlant(quad)
        p.reset(eta0=[0, 0, -5.0, 0, 0, 0])
        return p

    a, b = twin(plant, cfg, 4, seed=2)
    seen = run_twins(a, b, 800, np.random.default_rng(9), mean=0.5, std=0.1, level=True)  # no torque
    assert seen["gps"] > 0 and seen["pressure"] > 0


class _EulerPlant:
    """A plant without the rigid-body state: eta (ZYX angles), nu and the specific force as numbers."""

    def __init__(self, values=None) -> None:
        self.k = 0
        self.values = values

    def set_thruster_commands(self, c) -> None:
        self.c = np.asarray(c, dtype=float)

    def advance(self, duration_s: float) -> None:
        self.k += 1

    def eta(self):
        if self.values is not None:
            return np.array(self.values)
        k = self.k
        return np.array([0.1 * k, -0.02 * k, 0.3 - 0.001 * k, 0.01 * k, -0.02, 0.05 * k])

    def nu(self):
        return np.array([0.1, 0.0, -0.05, 0.01, 0.02, 0.03 * (self.k % 7)])

    def specific_force_body(self):
        return np.array([0.01 * self.k, 0.0, -9.81])


def test_sense_equals_the_plain_sense_for_a_plant_without_the_rigid_body_state(rov):
    cfg = _rov_cfg(rov)
    a, b = twin(_EulerPlant, cfg, 8, seed=4)
    seen = run_twins(a, b, 600, np.random.default_rng(1))
    assert seen["gps"] > 0 and seen["navfix"] > 0


@pytest.mark.parametrize("depth", [math.inf, -math.inf, math.nan])
def test_sense_raises_or_answers_as_the_plain_sense_on_a_non_finite_truth(rov, depth):
    """An infinite depth: the plain pressure quantisation raises OverflowError (round of inf), and so does
    the new one; a NaN or -inf depth reads the atmosphere in both (max(0, depth))."""
    cfg = _rov_cfg(rov)
    values = [0.0, 0.0, depth, 0.0, 0.0, 0.0]
    a, b = twin(lambda: _EulerPlant(values), cfg, 8)
    errors = []
    for core, sense in ((a, plain_sense), (b, SimulatorCore.sense)):
        try:
            got = frame_bits(*sense(core))
        except (OverflowError, ValueError) as e:
            got = type(e)
        errors.append(got)
    assert errors[0] == errors[1]
    assert (errors[0] is OverflowError) == (depth == math.inf)


def test_vector_truth_reads_as_a_truth():
    """The Truth sense hands out: its fields the vector's numbers, its derived values Truth's, copies and
    pickles whole; the vector not copied (the core hands it a fresh one per tick)."""
    import copy
    import pickle

    from vehicle_sim.sensors.truth import VectorTruth

    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    v = np.concatenate(([1.0, -2.0, 3.5], q, np.linspace(-1, 1, 6), [0.1, 0.2, -9.8]))
    t = VectorTruth(0.25, v)
    ref = Truth(0.25, v[0:3].copy(), v[3:7].copy(), v[7:13].copy(), v[13:16].copy())
    assert isinstance(t, Truth) and t.vector() is v
    assert ref.vector().tobytes() == v.tobytes()
    for other in (t, copy.copy(t), copy.deepcopy(t), pickle.loads(pickle.dumps(t))):
        for name in ("p_ned", "q_wxyz", "nu", "specific_force_body", "r_nb", "v_ned"):
            assert getattr(other, name).tobytes() == getattr(ref, name).tobytes(), name
        assert other.depth_m == ref.depth_m == 3.5 and other.t_s == 0.25
    assert "VectorTruth(t_s=0.25" in repr(t)
