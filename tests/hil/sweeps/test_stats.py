"""The report's numbers: the Wilson interval against published values, shares, percentiles, worst runs."""

from __future__ import annotations

import math

import pytest

from hil.sweeps.spec import parse_criterion
from hil.sweeps.stats import criterion_shares, percentiles, wilson, worst


def test_wilson_matches_the_textbook_values():
    # Wilson (1927) score interval, z = 1.96: 0/10 -> (0, 0.2775), 5/10 -> (0.2366, 0.7634),
    # 10/10 -> (0.7225, 1)
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


def _row(k, v, status="ok"):
    return {"run": k, "status": status, "metrics": {"e": v}, "values": {}}


def test_shares_percentiles_and_worst_runs_treat_missing_values_as_failures():
    rows = [_row(0, 0.1), _row(1, 0.3), _row(2, None, "error"), _row(3, 0.2)]
    c = parse_criterion("e <= 0.2", "x")
    assert criterion_shares(rows, [c]) == {"e <= 0.2": (2, 4)}  # the error row holds no criterion
    p = percentiles(rows, "e")
    assert p["n"] == 3 and p["p50"] == pytest.approx(0.2) and p["max"] == pytest.approx(0.3)
    assert [r["run"] for r in worst(rows, "e", 3)] == [2, 1, 3]  # no value first, then the largest
    assert math.isnan(percentiles([], "e")["p50"])
