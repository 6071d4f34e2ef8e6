"""bridge.dronecan.esc_wire: the int14 RawCommand rule; the compiled quantiser against the numpy expression of
the rule (its oracle, here) and against the scalar forms, to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.dronecan import esc_wire as w
from tests.bits import same_bytes


def _ties() -> np.ndarray:
    return (np.arange(-8195, 8195) + 0.5) / w.RAW_CMD_MAX  # c * 8191 at (or one rounding from) a half


def test_scalar_rule():
    assert [w.raw_from_command(c) for c in (0.0, 1.0, -1.0, 0.5, 2.0, -3.0)] == [
        0,
        8191,
        -8191,
        4096,
        8191,
        -8191,
    ]
    assert w.raw_from_command(0.5 / 8191) == 0 and w.raw_from_command(1.5 / 8191) == 2  # half to even
    assert w.command_from_raw(w.RAW_CMD_MIN) == -1.0 and w.command_from_raw(w.RAW_CMD_MAX) == 1.0
    assert w.command_from_raw(4096) == 4096 / 8191


def test_raw_command_checks():
    assert w.raw_command([0.25, -0.25]) == [2048, -2048]
    with pytest.raises(ValueError, match="not finite"):
        w.raw_command([0.0, float("nan")])
    with pytest.raises(ValueError, match="at most 20"):
        w.raw_command([0.0] * (w.RAW_COMMAND_MAX_LEN + 1))


SPECIAL = [np.nan, np.inf, -np.inf, -0.0, 0.0, 3.4028235e38, 1e-46, -1e300]


def _oracle(c) -> np.ndarray:
    """The rule in numpy: clip(round(c * 8191), -8191, 8191) / 8191."""
    with np.errstate(invalid="ignore"):
        return np.clip(np.round(np.asarray(c, dtype=float) * 8191), -8191, 8191) / 8191


def test_quantize_is_the_numpy_rule_and_the_scalar_rule():
    rng = np.random.default_rng(3)
    t = _ties()
    cases = [rng.uniform(-1.5, 1.5, 500), t, np.nextafter(t, np.inf), np.nextafter(t, -np.inf)]
    for c in cases:
        q = w.quantize(c)
        assert same_bytes(q, _oracle(c)) and q is not c
        assert q.tolist() == [w.command_from_raw(w.raw_from_command(float(x))) for x in c]
    assert same_bytes(w.quantize(np.array(SPECIAL)), _oracle(SPECIAL))
    assert same_bytes(w.quantize(list(t)), _oracle(t))  # a list is taken as float64 first


def test_quantize_keeps_nan_and_signed_zero():
    q = w.quantize(np.array([np.nan, -0.0, 1e-9]))
    assert np.isnan(q[0]) and np.signbit(q[1]) and q[2] == 0.0
