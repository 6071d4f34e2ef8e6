"""Judge a flown track against its waypoints, from the simulator's truth log (pure numpy).

Positions are NED metres relative to the simulator origin (truth log `eta[:, :3]`); waypoints are
converted with the same origin (`common.geo`). The tracking error of a sample is its 3-D distance to
the planned path (the polyline through the waypoints), counted from the first time the vehicle is
within the acceptance radius of waypoint 1 to the last time it is within that of the last waypoint.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from common.geo import DEFAULT_ORIGIN, GeoOrigin


@dataclass(frozen=True)
class TrackMetrics:
    """closest_m: closest approach (m) to each waypoint; reached: how many came within accept_m;
    rms_m / max_m: tracking error (m) along the path; max_depth_m: deepest truth depth (m)."""

    closest_m: list[float]
    reached: int
    rms_m: float
    max_m: float
    max_depth_m: float
    duration_s: float


def waypoints_ned(waypoints, origin: GeoOrigin = DEFAULT_ORIGIN) -> np.ndarray:
    """(n, 3) NED metres of hil.missions.files.Waypoint items (down = depth)."""
    out = []
    for w in waypoints:
        n, e, _ = origin.to_ned(w.lat_deg, w.lon_deg, origin.alt_m)
        out.append((n, e, w.depth_m))
    return np.array(out, dtype=float).reshape(-1, 3)


def distance_to_polyline(p: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) of each row of p (k, 3) to the polyline through path (n, 3) rows."""
    p = np.atleast_2d(p)
    if len(path) == 1:
        return np.linalg.norm(p - path[0], axis=1)
    best = np.full(len(p), np.inf)
    for a, b in itertools.pairwise(path):
        ab = b - a
        denom = float(ab @ ab)
        s = np.zeros(len(p)) if denom == 0 else np.clip((p - a) @ ab / denom, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + s[:, None] * ab), axis=1))
    return best


def track_metrics(t: np.ndarray, pos: np.ndarray, wps: np.ndarray, accept_m: float = 0.5) -> TrackMetrics:
    """Metrics of truth samples (t (k,) s, pos (k, 3) NED m) against waypoints wps (n, 3) NED m."""
    if len(pos) == 0 or len(wps) == 0:
        raise ValueError("track_metrics needs at least one truth sample and one waypoint")
    d = np.linalg.norm(pos[:, None, :] - wps[None, :, :], axis=2)  # (k, n)
    closest = d.min(axis=0)
    # reached in order: waypoint i counts only after waypoint i-1 was reached
    reached, k0 = 0, 0
    for i in range(len(wps)):
        hits = np.nonzero(d[k0:, i] <= accept_m)[0]
        if len(hits) == 0:
            break
        k0 += int(hits[0])
        reached += 1
    near_first = np.nonzero(d[:, 0] <= accept_m)[0]
    near_last = np.nonzero(d[:, -1] <= accept_m)[0]
    if len(near_first) and len(near_last) and near_last[-1] > near_first[0]:
        sl = slice(int(near_first[0]), int(near_last[-1]) + 1)
    else:
        sl = slice(0, len(pos))
    err = distance_to_polyline(pos[sl], wps)
    return TrackMetrics(
        closest_m=[float(c) for c in closest],
        reached=reached,
        rms_m=float(np.sqrt(np.mean(err**2))),
        max_m=float(err.max()),
        max_depth_m=float(pos[:, 2].max()),
        duration_s=float(t[sl][-1] - t[sl][0]) if len(t[sl]) else 0.0,
    )
