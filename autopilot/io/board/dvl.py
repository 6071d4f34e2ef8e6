"""DvlFusion: a DVL's MAVLink messages (as the Water Linked driver sends them) -> navigation fixes.

The Water Linked A50/A125 driver (BlueOS extension) sends, from component 197, one of three forms, plus
DISTANCE_SENSOR (the altitude above the bottom, looking down):
- VISION_POSITION_DELTA (its default): the displacement in the body frame since the last report and its
  time span, with a confidence; time_usec = 0.
- GLOBAL_VISION_POSITION_ESTIMATE: the DVL's dead-reckoned NED position and its attitude.
- VISION_SPEED_ESTIMATE: the DVL's body velocity.

What we make of them (pure: records in, NavFixSamples out, autopilot.io.samples):
- a position estimate gives a fix at its time: that position, the freshest body velocity (from a delta or a
  speed report no older than `vel_max_age_s`) and the DVL's attitude when it sends one.
- without position estimates (none for `position_max_age_s`), deltas and speeds are dead-reckoned: the
  body displacement is rotated into NED with the latest attitude (the board's ATTITUDE, or the DVL's own)
  and added up from the last position (or the origin), and each report gives a fix. Depth is not
  dead-reckoned: the fix's z is `depth_of()` (the water pressure sensor's depth) when given, as the DVL
  measures no depth; without it, the dead-reckoned z.
- deltas with a confidence below `min_confidence` and reports while no attitude is known are dropped
  (counted in `rejected`).
- DISTANCE_SENSOR looking down sets `altitude_m` (the board's counters); the source also hands it to the
  estimator as a RangeSample (autopilot.io.board.source).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from autopilot.io.board.decode import SENSOR_ROTATION_DOWN, DvlDelta, DvlPosition, DvlSpeed, Range
from autopilot.io.samples import NavFixSample
from common.frames import quat_to_rot

MIN_CONFIDENCE = 50.0  # %: the driver reports 100 with bottom lock and 0 without
VEL_MAX_AGE_S = 0.5  # a body velocity older than this (s, ~2 DVL periods at 4 Hz) is not put in a fix
POSITION_MAX_AGE_S = 2.0  # no position estimate for this long (s): dead-reckon the deltas / speeds
DR_MAX_DT_S = 0.5  # a speed report after a longer gap (s) restarts the integration instead of jumping


class DvlFusion:
    """DVL records -> NavFixSamples (module docstring)."""

    def __init__(
        self,
        depth_of: Callable[[], float | None] | None = None,
        min_confidence: float = MIN_CONFIDENCE,
        vel_max_age_s: float = VEL_MAX_AGE_S,
        position_max_age_s: float = POSITION_MAX_AGE_S,
    ) -> None:
        self.depth_of = depth_of
        self.min_confidence = float(min_confidence)
        self.vel_max_age_s = float(vel_max_age_s)
        self.position_max_age_s = float(position_max_age_s)
        self.attitude: np.ndarray | None = None  # the board's q (set_attitude), for dead reckoning
        self._dvl_q: np.ndarray | None = None  # the DVL's own q (from its position estimates)
        self._vel: tuple[float, np.ndarray] | None = None  # (t, body velocity)
        self._pos_t = -math.inf  # time of the last position estimate
        self._pos: np.ndarray | None = None  # position: the last estimate, advanced by dead reckoning
        self._speed_t: float | None = None
        self.altitude_m: float | None = None
        self.rejected = 0
        self.fixes = 0

    def set_attitude(self, q: np.ndarray) -> None:
        """The board's attitude estimate (q body FRD -> NED), used to dead-reckon."""
        self.attitude = np.asarray(q, dtype=float)

    def feed(self, rec) -> list[NavFixSample]:
        """One DVL record (autopilot.io.board.decode) -> the fixes it makes (zero or one)."""
        if isinstance(rec, DvlPosition):
            return self._position(rec)
        if isinstance(rec, DvlDelta):
            if rec.confidence < self.min_confidence:
                self.rejected += 1
                return []
            vel = rec.dpos_body / rec.dt_s
            self._vel = (rec.t, vel)
            return self._reckon(rec.t, rec.dpos_body, vel)
        if isinstance(rec, DvlSpeed):
            last, self._speed_t = self._speed_t, rec.t
            self._vel = (rec.t, rec.vel_body)
            dt = None if last is None else rec.t - last
            if dt is None or not 0.0 < dt <= DR_MAX_DT_S:
                return []  # the first report (or one after a gap) only starts the integration
            return self._reckon(rec.t, rec.vel_body * dt, rec.vel_body)
        if isinstance(rec, Range):
            if rec.orientation == SENSOR_ROTATION_DOWN:
                self.altitude_m = rec.distance_m
            return []
        return []

    def _position(self, rec: DvlPosition) -> list[NavFixSample]:
        self._pos_t, self._pos = rec.t, rec.pos_ned.copy()
        if rec.q is not None:
            self._dvl_q = rec.q
        vel = None
        if self._vel is not None and rec.t - self._vel[0] <= self.vel_max_age_s:
            vel = self._vel[1]
        self.fixes += 1
        q = None if rec.q is None else np.array(rec.q, dtype=float)  # a float64 copy: the one-call path
        return [NavFixSample(rec.t, rec.pos_ned, vel, q)]

    def _reckon(self, t: float, dpos_body: np.ndarray, vel: np.ndarray) -> list[NavFixSample]:
        if t - self._pos_t <= self.position_max_age_s:
            return []  # position estimates arrive: the velocity goes into their fixes
        q = self.attitude if self.attitude is not None else self._dvl_q
        if q is None:
            self.rejected += 1
            return []
        if self._pos is None:
            self._pos = np.zeros(3)
        self._pos = self._pos + quat_to_rot(q) @ dpos_body
        pos = self._pos.copy()
        depth = self.depth_of() if self.depth_of is not None else None
        if depth is not None and math.isfinite(depth):
            pos[2] = self._pos[2] = depth
        self.fixes += 1
        return [NavFixSample(t, pos, np.asarray(vel, dtype=float), None)]
