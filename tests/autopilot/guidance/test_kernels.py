"""The compiled plan reference (autopilot.guidance.kernels.plan_reference) against a plain numpy evaluation
of the same formulas (its oracle), on random plans and at the window edges."""

from __future__ import annotations

import math

import numpy as np

from autopilot.guidance.kernels import N_PIECE, N_TURN, plan_reference


def _oracle(pieces, turns, psi_start, t):
    """Piecewise smoothstep velocity and quintic turns, written with numpy polynomials."""
    k = max(int(np.searchsorted(pieces[:, 0], t, side="right")) - 1, 0)
    t0, tt = pieces[k, 0], pieces[k, 1]
    p0, a, b = pieces[k, 2:5], pieces[k, 5:8], pieces[k, 8:11]
    x = 0.0 if t < t0 else min((t - t0) / tt, 1.0)
    s = np.polynomial.Polynomial([0, 0, 3, -2])  # smoothstep
    integral = s.integ()
    pos = p0 + tt * (a * x + b * integral(x))
    vel = a + b * s(x)
    acc = b * s.deriv()(x) / tt
    j = int(np.searchsorted(turns[:, 0], t, side="right")) - 1
    if j < 0:
        psi, r, ra = psi_start, 0.0, 0.0
    else:
        q = np.polynomial.Polynomial([0, 0, 0, 10, -15, 6])
        y = min((t - turns[j, 0]) / turns[j, 1], 1.0)
        d, ty = turns[j, 3], turns[j, 1]
        psi, r, ra = turns[j, 2] + d * q(y), d * q.deriv()(y) / ty, d * q.deriv(2)(y) / ty**2
        if y >= 1.0:
            r = ra = 0.0
    psi = (psi + math.pi) % (2 * math.pi) - math.pi
    z = np.zeros(2)
    return np.concatenate([pos, z, [psi]]), np.concatenate([vel, z, [r]]), np.concatenate([acc, z, [ra]])


def test_compiled_plan_reference_matches_the_numpy_oracle():
    rng = np.random.default_rng(3)
    for _ in range(60):
        n, m = int(rng.integers(1, 8)), int(rng.integers(1, 5))
        pieces = np.zeros((n, N_PIECE))
        pieces[:, 1] = rng.uniform(0.1, 5.0, n)
        pieces[:, 0] = rng.uniform(-5, 5) + np.concatenate([[0], np.cumsum(pieces[:-1, 1])])
        pieces[:, 2:] = rng.normal(0, 2, (n, 9))
        turns = np.zeros((m, N_TURN))
        turns[:, 1] = rng.uniform(0.1, 8.0, m)
        turns[:, 0] = pieces[0, 0] + np.cumsum(rng.uniform(0, 10, m))
        turns[:, 2:] = rng.normal(0, 2, (m, 2))
        psi0 = float(rng.normal())
        edges = np.concatenate(
            [pieces[:, 0], pieces[:, 0] + pieces[:, 1], turns[:, 0], turns[:, 0] + turns[:, 1]]
        )
        for t in np.concatenate([rng.uniform(pieces[0, 0] - 2, turns[-1, 0] + 20, 100), edges]):
            out = np.empty((3, 6))
            plan_reference(pieces, n, turns, m, psi0, float(t), out)
            for got, want in zip(out, _oracle(pieces, turns, psi0, float(t))):
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
