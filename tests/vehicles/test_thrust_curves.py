"""Thrust curves: monotonicity, inverse, and agreement of the compiled kernel with the Python curves."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle_sim.physics.dynamics import Plant
from vehicles.model import parse_vehicle
from vehicles.thrust_curves import (
    T200_V_PEAK,
    LinearCurve,
    PropellerCurve,
    T200Curve,
    TanhCurve,
    curve_from_dict,
)

CURVES = [
    LinearCurve(1 / 12, 12.0),
    PropellerCurve(0.04, 0.4, 50.0),
    T200Curve(),
    TanhCurve(9.49, 3.0),
]


def test_t200_polynomial_peak_and_monotone():
    """F'(V) = 0 at V* (the published fit turns down near V = 1); our curve is held flat beyond V*."""
    raw = np.poly1d([-140.3, 0, 389.9, 0, -404.1, 0, 176.0, 0, 8.9, 0])
    assert raw.deriv()(T200_V_PEAK) == pytest.approx(0.0, abs=1e-9)
    assert raw.deriv()(1.0) < 0  # the raw polynomial is not monotone on [0, 1]
    c = np.linspace(-1, 1, 4001)
    f = T200Curve().force(c)
    assert np.all(np.diff(f) >= -1e-12)
    assert np.allclose(f, -f[::-1])  # odd
    assert T200Curve().max_forward_n == pytest.approx(30.62, abs=0.01)


@pytest.mark.parametrize("curve", CURVES, ids=lambda c: c.kind)
def test_inverse_roundtrip(curve):
    c = np.linspace(-0.95, 0.95, 39)
    if isinstance(curve, T200Curve):
        c = np.clip(c, -T200_V_PEAK, T200_V_PEAK)
    assert np.allclose(curve.inverse(curve.force(c)), c, atol=1e-7)
    # forces beyond the limits map to full command, never outside [-1, 1]
    big = curve.inverse(np.array([1e6, -1e6]))
    assert np.all(np.abs(big) <= 1.0) and big[0] > 0.9 and big[1] < -0.9


def test_propeller_advance_speed_and_inverse():
    """Seed 000 eq. 8: f = K1|n|n - K2|n|va; forward motion (va > 0) reduces thrust."""
    pc = PropellerCurve(0.04, 0.4, 50.0)
    assert pc.force(1.0) == pytest.approx(100.0)
    assert pc.force(1.0, 1.0) == pytest.approx(100.0 - 0.4 * 50.0)
    for va in (-1.0, 0.0, 0.5, 1.5):
        for c in (-0.8, -0.2, 0.3, 0.9):
            f = pc.force(c, va)
            # the inverse returns a command producing f (unique when f != 0 away from windmilling)
            assert pc.force(pc.inverse(f, va), va) == pytest.approx(f, abs=1e-9)
            if abs(f) > 5.0:
                assert pc.inverse(f, va) == pytest.approx(c, abs=1e-9)


@pytest.mark.parametrize("curve", CURVES, ids=lambda c: c.kind)
def test_kernel_matches_python_curve(curve):
    """A thruster with no lag in the compiled plant produces curve.force(c) (va = 0 at rest)."""
    d = {
        "rigid_body": {"mass_kg": 10.0, "inertia_kg_m2": [1, 1, 1], "volume_m3": 0.0},
        "hydrodynamics": {"added_mass": [0] * 6, "damping_linear": [1] * 6},
        "thrusters": [
            {
                "direction": [1, 0, 0],
                "curve": {"type": curve.kind, **curve.__dict__},
                "max_forward_n": 1e9,
                "max_reverse_n": 1e9,
            }
        ],
    }
    p = Plant(parse_vehicle(d))
    for c in (-0.9, -0.3, 0.0, 0.4, 1.0):
        p.reset()
        p.set_thruster_commands([c])
        p.advance(0.001)  # moves the un-lagged state to c
        p.reset(nu0=[0] * 6)  # clear motion, keep nothing: states are reset too
        p.set_thruster_commands([c])
        p._y[13] = c  # exact state for the check
        assert p.thruster_forces()[0] == pytest.approx(float(curve.force(c)), rel=1e-12, abs=1e-12)


def test_curve_from_dict_errors_are_one_line():
    for bad in (
        {},
        {"type": "nope"},
        {"type": "linear", "k_n_per_v": 1.0},
        {"type": "t200", "scale": -1},
        {"type": "tanh", "u_max": 1.0, "bogus": 2},
    ):
        with pytest.raises(ValueError) as e:
            curve_from_dict(bad)
        assert "\n" not in str(e.value)
