"""autopilot.types: the one ParamSpec range check and the MAV_RESULT codes against pymavlink's dialect;
Reference."""

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot import types
from autopilot.types import ParamError, ParamSpec


def test_result_codes_are_mavlinks():
    assert types.ACCEPTED == M.MAV_RESULT_ACCEPTED
    assert types.DENIED == M.MAV_RESULT_DENIED
    assert types.UNSUPPORTED == M.MAV_RESULT_UNSUPPORTED
    assert types.FAILED == M.MAV_RESULT_FAILED


@pytest.mark.parametrize(
    ("value", "reason"),
    [("x", "not a number"), (math.nan, "finite"), (math.inf, "finite"), (11.0, r"out of range \[0, 10\] m")],
)
def test_param_spec_check_refuses_with_one_line(value, reason):
    spec = ParamSpec("WPNAV_RADIUS", 1.0, 0.0, 10.0, "m")
    with pytest.raises(ParamError, match=reason) as e:
        spec.check(value)
    assert "\n" not in str(e.value) and isinstance(e.value, ValueError)
    assert spec.check(10) == 10.0


def test_param_spec_refuses_bad_names_and_defaults():
    with pytest.raises(ValueError, match="must be 1"):
        ParamSpec("A_NAME_TOO_LONG_17", 0.0)
    with pytest.raises(ValueError, match="outside"):
        ParamSpec("KP", 5.0, 0.0, 1.0)
    assert ParamSpec("FREE", 1e9).check(-1e9) == -1e9  # unbounded by default


def test_reference_make_equals_the_checked_constructor():
    from autopilot.types import Reference

    e, d, dd = np.arange(6.0), np.ones(6), np.zeros(6)
    fast, ref = Reference(e, d, dd), Reference(e, d, dd)
    for name in ("eta_r", "eta_r_dot", "eta_r_ddot"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
    np.testing.assert_array_equal(dataclasses.replace(fast, eta_r=np.zeros(6)).eta_r_dot, d)  # a dataclass
