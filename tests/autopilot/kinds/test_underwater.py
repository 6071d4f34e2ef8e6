"""autopilot.kinds.underwater: the failsafe step's home distance from the estimate."""

from __future__ import annotations

import math

import numpy as np

from autopilot.commander import Commander, Home
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.kinds.profile import KindParts
from autopilot.kinds.underwater import UnderwaterProfile
from vehicles.model import load_vehicle


def test_home_distance_is_the_horizontal_distance_of_the_estimate_from_home():
    """On Python floats: the number of math.hypot over the estimate's numpy scalars minus home's NED
    position; None without a home or with a non-finite position; a moved home is converted again."""
    veh = load_vehicle("bluerov2-heavy")
    cmd = Commander()
    core = AutopilotCore(veh, cmd, CoreConfig())
    prof = UnderwaterProfile(KindParts(veh, cmd, core, lambda sev, text: None, None, None))
    assert prof._home_distance(1.0, 2.0) is None
    origin = core.config.origin
    rng = np.random.default_rng(2)
    for k in range(200):
        if k % 50 == 0:
            lat, lon, _ = origin.to_geodetic(*rng.normal(0, 50, 2), 0.0)
            cmd.home = Home(lat, lon, 0.0)
        eta = rng.normal(0, 30, 6)
        n, e, _ = origin.to_ned(cmd.home.lat_deg, cmd.home.lon_deg, cmd.home.alt_m)
        want = float(math.hypot(eta[0] - n, eta[1] - e))
        north, east, _ = eta[:3].tolist()
        assert prof._home_distance(north, east) == want
    for bad in (math.nan, math.inf, -math.inf):
        assert prof._home_distance(bad, 0.0) is None and prof._home_distance(0.0, bad) is None
