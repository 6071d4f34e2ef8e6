"""Stochastic environment processes: seed 003 Markov bias and the slowly varying current."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle_sim.physics.environment import Current, MarkovBias

A_N = [0.35, 0.47, 0.47, 0.05, 0.24, 0.24]  # seed 003 case 2


def test_markov_bias_reproducible_with_seed():
    a = MarkovBias(1.0, A_N, seed=42)
    b = MarkovBias(1.0, A_N, seed=42)
    c = MarkovBias(1.0, A_N, seed=43)
    xa = np.array([a.step(0.01) for _ in range(100)])
    xb = np.array([b.step(0.01) for _ in range(100)])
    xc = np.array([c.step(0.01) for _ in range(100)])
    assert np.array_equal(xa, xb)
    assert not np.allclose(xa, xc)
    a.reset()
    assert np.array_equal(np.array([a.step(0.01) for _ in range(100)]), xa)


def test_markov_bias_stationary_std_and_decay():
    """Exact OU discretisation: stationary std a_n / sqrt(2 T_b), mean decay e^(-T_b t) from b0."""
    mb = MarkovBias(2.0, A_N, b0=-np.array(A_N), seed=1)
    xs = np.array([mb.step(0.05) for _ in range(40000)])[2000:]
    assert np.allclose(xs.std(axis=0), mb.stationary_std, rtol=0.06)
    zero = MarkovBias(2.0, 0.0, b0=[1, 2, 3, 4, 5, 6], seed=1)
    for _ in range(10):
        zero.step(0.1)
    assert np.allclose(zero.b, np.exp(-2.0) * np.arange(1, 7), rtol=1e-12)


def test_markov_bias_bad_input():
    with pytest.raises(ValueError):
        MarkovBias([1.0, 2.0], A_N)
    with pytest.raises(ValueError):
        MarkovBias(-1.0, A_N)
    mb = MarkovBias(1.0, A_N)
    b = mb.b.copy()
    with pytest.raises(ValueError):
        mb.step(float("nan"))
    assert np.array_equal(mb.b, b)
    with pytest.raises(ValueError):
        MarkovBias.from_dict({"amplitude": A_N})


def test_current_constant_and_varying():
    c = Current([0.3, 0.4, 0.0])
    assert np.allclose(c.step(1.0), [0.3, 0.4, 0.0])
    v1 = Current([0.3, 0.4, 0.0], mu_per_s=0.01, speed_noise=0.01, direction_noise=0.01, seed=5)
    v2 = Current([0.3, 0.4, 0.0], mu_per_s=0.01, speed_noise=0.01, direction_noise=0.01, seed=5)
    s1 = np.array([v1.step(0.1) for _ in range(500)])
    s2 = np.array([v2.step(0.1) for _ in range(500)])
    assert np.array_equal(s1, s2)
    assert not np.allclose(s1[-1], [0.3, 0.4, 0.0], atol=1e-4)
    assert np.all(np.linalg.norm(s1[:, :2], axis=1) >= 0)
