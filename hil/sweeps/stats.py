"""The report's numbers, pure: the pass rate with its Wilson score interval, the percentiles of each
metric, the worst cases. Wilson rather than the normal approximation: sweeps often pass (or fail) all or
nearly all of their runs, where p +- z sqrt(p (1 - p) / n) collapses to a zero-width interval."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

Z95 = 1.959963984540054  # the two-sided 95 % normal quantile
PERCENTILES = (5, 50, 95)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval (low, high) of a proportion k / n (0, 1 when n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def status_counts(rows: list[dict[str, Any]]) -> dict[str, int]:
    out = {"ok": 0, "failed": 0, "diverged": 0, "error": 0}
    for r in rows:
        out[r["status"]] = out.get(r["status"], 0) + 1
    return out


def criterion_shares(rows: list[dict[str, Any]], criteria) -> dict[str, tuple[int, int]]:
    """{criterion text: (runs where it holds, runs)} (a run without the metric's value does not hold it)."""
    return {str(c): (sum(c.holds(r["metrics"].get(c.metric)) for r in rows), len(rows)) for c in criteria}


def metric_values(rows: list[dict[str, Any]], name: str) -> np.ndarray:
    """The finite values of one metric over the rows."""
    v = [r["metrics"].get(name) for r in rows]
    a = np.array([x for x in v if x is not None], dtype=float)
    return a[np.isfinite(a)]


def percentiles(rows: list[dict[str, Any]], name: str) -> dict[str, float | int]:
    """n, mean, p5, p50, p95, max of one metric (NaN where there is no value)."""
    a = metric_values(rows, name)
    out: dict[str, float | int] = {"n": int(a.size)}
    out["mean"] = float(a.mean()) if a.size else math.nan
    for q in PERCENTILES:
        out[f"p{q}"] = float(np.percentile(a, q)) if a.size else math.nan
    out["max"] = float(a.max()) if a.size else math.nan
    return out


def worst(rows: list[dict[str, Any]], name: str, n: int) -> list[dict[str, Any]]:
    """The n rows with the largest value of a metric; runs without a value (errors, diverged) first."""

    def key(r):
        v = r["metrics"].get(name)
        return (0, 0.0) if v is None or not math.isfinite(v) else (1, -v)

    return sorted(rows, key=lambda r: (*key(r), r["run"]))[:n]
