"""bridge.dronecan.esc_wire: the int14 RawCommand rule, scalar and array forms agreeing to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.dronecan import esc_wire as w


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


def test_array_forms_equal_the_scalar_forms():
    rng = np.random.default_rng(3)
    t = _ties()
    for c in (rng.uniform(-1.5, 1.5, 500), t, np.nextafter(t, np.inf), np.nextafter(t, -np.inf)):
        raw = w.raw_from_commands(c)
        assert raw.tolist() == [float(w.raw_from_command(float(x))) for x in c]
        back = w.commands_from_raw(raw)
        assert back.tolist() == [w.command_from_raw(int(r)) for r in raw]
        assert np.array_equal(w.quantize(c), back)
    assert w.commands_from_raw(np.array([w.RAW_CMD_MIN])).tolist() == [-1.0]


def test_quantize_keeps_nan_and_signed_zero():
    q = w.quantize(np.array([np.nan, -0.0, 1e-9]))
    assert np.isnan(q[0]) and np.signbit(q[1]) and q[2] == 0.0
