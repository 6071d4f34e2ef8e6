"""A short scenario with a timed fault, a kick and a position-triggered buoyancy change, for the run
engine tests."""

from __future__ import annotations

BASE = {
    "name": "fast-paths",
    "vehicle": "bluerov2-heavy",
    "duration_s": 2.0,
    "warmup_s": 0.3,
    "seed": 4,
    "initial": {"eta": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]},
    "mission": {"waypoints": [[0.6, 0.0, 1.2]], "speed_m_s": 0.3},
    "events": [
        {"type": "fault", "target": "thruster", "mode": "dead", "index": 2, "at_s": 0.508, "duration_s": 0.4},
        {"type": "kick", "wrench_body": [20.0, 0, 0, 0, 0, 2.0], "duration_s": 0.2,
         "trigger": {"at_time_s": 1.2}},
        {"type": "buoyancy", "delta_n": 3.0,
         "trigger": {"at_position_ned": [0.0, 0.0, 1.0], "radius_m": 0.5}},
    ],
}  # fmt: skip
