"""vehicle_sim.simulator: SimulatorCore.set_commands (its checks, repeated commands, faults) and
esc_telemetry against its numpy form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim.simulator import PowerModel, esc_telemetry


def test_simulator_core_set_commands_keeps_its_checks(rov):
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.simulator import SimulatorCore

    n = len(rov.thrusters)
    core = SimulatorCore(Plant(rov), SensorSuite(), n)
    c = np.full(n, 0.25)
    c[0], c[1], c[2] = math.nan, 3.0, -math.inf
    core.set_commands(c)
    want = np.full(n, 0.25)
    want[0], want[1], want[2] = 0.0, 1.0, 0.0
    np.testing.assert_array_equal(core.commands, want)
    np.testing.assert_array_equal(core.plant.thruster_commands(), want)
    with pytest.raises(ValueError, match="thruster commands"):
        core.set_commands(np.zeros(n + 1))
    with pytest.raises(ValueError, match="finite"):
        core.plant.set_thruster_commands(np.full(n, math.nan))


def test_simulator_core_repeated_commands_reach_a_reset_plant_and_keep_their_bits(rov):
    """The same-commands shortcut: nothing changes while the plant holds them; a reset plant (zeros), other
    bits (-0.0), a list or float32 input and an active fault all go the full way."""
    from vehicle_sim.faults.board import FaultSpec
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.simulator import SimulatorCore

    n = len(rov.thrusters)
    core = SimulatorCore(Plant(rov), SensorSuite(), n)
    c = np.linspace(-0.5, 0.5, n)
    core.set_commands(c)
    c[0] = 0.9  # the caller's array: the core and the plant keep their own copies
    np.testing.assert_array_equal(core.plant.thruster_commands(), np.linspace(-0.5, 0.5, n))
    core.set_commands(np.linspace(-0.5, 0.5, n))
    core.plant.reset()
    assert not core.plant.thruster_commands().any()
    core.set_commands(np.linspace(-0.5, 0.5, n))  # the same commands again: the reset plant gets them
    np.testing.assert_array_equal(core.plant.thruster_commands(), np.linspace(-0.5, 0.5, n))
    core.set_commands(np.zeros(n))
    core.set_commands(np.full(n, -0.0))  # equal to 0.0 but other bits: set, as before
    assert np.signbit(core.commands).all() and np.signbit(core.plant.thruster_commands()).all()
    core.set_commands([0.25] * n)
    core.set_commands(np.full(n, 0.25, dtype=np.float32))
    np.testing.assert_array_equal(core.plant.thruster_commands(), np.full(n, 0.25))
    core.faults.apply(FaultSpec("thruster", "dead", index=1), 0.0)
    core.set_commands(np.full(n, 0.25))  # the same commands, but a fault shapes them
    assert core.plant.thruster_commands()[1] == 0.0 and core.commands[1] == 0.0


def _esc_telemetry_reference(forces, states, commands, pm, f_max_n):
    """The numpy form (nan_to_num and clip on every call)."""
    f = np.nan_to_num(np.abs(np.asarray(forces, dtype=float)))
    fmax = np.full(f.shape, pm.f_max_n) if f_max_n is None else np.maximum(np.asarray(f_max_n, float), 1e-6)
    p = pm.p_max_w * np.minimum(f / fmax, 1.5) ** 1.5
    i = p / pm.v_nominal
    v = max(0.0, pm.v_nominal - pm.r_internal_ohm * float(i.sum()))
    i = p / max(v, 1.0)
    s = np.clip(np.nan_to_num(np.asarray(states, dtype=float)), -1.0, 1.0)
    pct = np.clip(np.abs(np.asarray(commands, dtype=float)) * 100.0, 0.0, 100.0)
    return [
        (
            float(pm.rpm_max * s[k]),
            v,
            float(i[k]),
            pm.water_temp_k + pm.k_per_amp * float(i[k]),
            float(pct[k]),
        )
        for k in range(len(f))
    ]


def test_esc_telemetry_equals_the_numpy_form_also_for_non_finite_inputs():
    pm = PowerModel()
    rng = np.random.default_rng(5)
    for trial in range(500):
        f, s, c = rng.normal(0, 40, 8), rng.normal(0, 0.8, 8), rng.normal(0, 0.7, 8)
        if trial % 3 == 0:
            f[trial % 8] = (np.nan, np.inf, -np.inf)[trial % 9 // 3]
        if trial % 5 == 0:
            s[(trial + 1) % 8] = (np.nan, np.inf, -np.inf)[trial % 3]
        fmax = None if trial % 2 else np.abs(rng.normal(40, 5, 8))
        got = esc_telemetry(f, s, c, pm, fmax)
        assert repr(got) == repr(_esc_telemetry_reference(f, s, c, pm, fmax)), trial
        assert all(math.isfinite(x) for row in got for x in row)


def test_esc_telemetry_rows_equal_esc_telemetry_bit_for_bit():
    """EscTelemetry (the loop's compiled rows) against esc_telemetry (the plain function): the same bits
    over random forces, states and commands of 1..20 thrusters, with non-finite forces and states, forces
    beyond full thrust, f_max None, given (and with a NaN or tiny entry) and the rotors' rpm as the rpm."""
    from vehicle_sim.simulator import EscTelemetry

    rng = np.random.default_rng(11)
    for trial in range(1500):
        n = 1 + trial % 20
        pm = PowerModel() if trial % 4 else PowerModel(v_nominal=25.0, r_internal_ohm=0.5, rpm_max=9000.0)
        f = rng.normal(0, 40, n) * (10.0 if trial % 11 == 0 else 1.0)
        s, c = rng.normal(0, 0.8, n), np.clip(rng.normal(0, 0.7, n), -1, 1)
        if trial % 3 == 0:
            f[trial % n] = (np.nan, np.inf, -np.inf)[trial % 9 // 3]
        if trial % 5 == 0:
            s[(trial + 1) % n] = (np.nan, np.inf, -np.inf)[trial % 3]
        fmax = None if trial % 2 else np.abs(rng.normal(40, 5, n))
        if fmax is not None and trial % 13 == 1:
            fmax[0] = (np.nan, 0.0, 1e-9)[trial % 3]
        rpms = np.abs(rng.normal(6000, 2000, n)) if trial % 7 == 0 else None
        tm = EscTelemetry(n, pm, fmax)
        tm.x[0], tm.x[1], tm.x[2] = f, s, c
        got = tm.compute(rpms).tolist()
        want = [list(row) for row in esc_telemetry(f, s, c, pm, fmax)]
        if rpms is not None:
            for k in range(n):
                want[k][0] = float(rpms[k])
        assert repr(got) == repr(want), trial


class _FakePlant:
    """Thruster figures only: forces, lagged states (or a richer layout, or none) and rotor rpm (or none)."""

    def __init__(self, rng, n: int, states: str, rpm: bool) -> None:
        self.rng, self.n, self.kind = rng, n, states
        if rpm:
            self.rotor_rpm = lambda: np.abs(self.rng.normal(5000.0, 1500.0, self.n))
        if states != "none":
            self.thruster_states = self._states

    def _states(self):
        s = self.rng.normal(0, 0.8, self.n if self.kind == "plain" else 2 * self.n)
        s[0] = np.nan if self.rng.random() < 0.2 else s[0]
        return s

    def thruster_forces(self):
        f = self.rng.normal(0, 40, self.n)
        f[-1] = np.inf if self.rng.random() < 0.2 else f[-1]
        return f


@pytest.mark.parametrize(
    "states, rpm", [("plain", False), ("plain", True), ("richer", False), ("none", True)]
)
def test_loop_telemetry_stores_what_esc_telemetry_and_set_telemetry_store(states, rpm):
    """SimulatorLoop._telemetry (EscTelemetry into EscBank.set_telemetry_rows) against the plain way
    (esc_telemetry, then set_telemetry per ESC with the rotor rpm where the plant has it) on a twin bank and
    twin plant: the same stored figures bit for bit, for lagged states, a richer state layout (the commands
    instead), no states, rotor rpm, non-finite forces and states."""
    from bridge.can import open_bus
    from tests.vehicle_sim._esc_rigs import bus_name
    from vehicle_sim.faces.esc_nodes import EscBank
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.simulator import SimulatorCore, SimulatorLoop

    n = 6
    escs = [(i, 20 + i, f"e{i}") for i in range(n)]
    name = bus_name("tel")
    bus_a, bus_b = open_bus(name + "a"), open_bus(name + "b")
    bank_a, bank_b = EscBank(bus_a, escs), EscBank(bus_b, escs)
    fmax = np.linspace(30.0, 50.0, n)
    pm = PowerModel(rpm_max=5000.0)
    plant = _FakePlant(np.random.default_rng(4), n, states, rpm)
    twin = _FakePlant(np.random.default_rng(4), n, states, rpm)
    core = SimulatorCore(plant, SensorSuite(), n)
    loop = SimulatorLoop(core, esc=bank_a, lockstep=True, power=pm, f_max_n=fmax, out=lambda s: None)
    rng = np.random.default_rng(9)
    for _ in range(200):
        core.commands = rng.uniform(-1, 1, n)
        loop._telemetry()
        f = twin.thruster_forces()
        s = twin.thruster_states() if states != "none" else core.commands
        s = s if s.shape[0] == n else core.commands
        rpms = twin.rotor_rpm() if rpm else None
        for k, (r, v, i, tk, pct) in enumerate(esc_telemetry(f, s, core.commands, pm, fmax)):
            bank_b.set_telemetry(k, r if rpms is None else float(rpms[k]), v, i, tk, pct)
        np.testing.assert_array_equal(bank_a._iv, bank_b._iv)
        assert bank_a._fv.tobytes() == bank_b._fv.tobytes()
    for x in (bank_a, bank_b, bus_a, bus_b):
        x.close()
