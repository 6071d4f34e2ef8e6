"""SensorIntake: samples from a SensorSource (autopilot.io.samples) into the core's estimator, with the
bookkeeping the failsafes and the GCS face read: each source's last arrival, the sources heard so far, the
leak probe, the samples the estimator refused.

Arrival times are on the loop clock: the sample's sensor time in lockstep, monotonic s since `loop_start` in
real time. A SensorFrame goes to `on_frame` (the loop's clock and control step).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from autopilot.io.samples import (
    GpsSample,
    ImuSample,
    LeakSample,
    NavFixSample,
    PressureSample,
    RangeSample,
    SensorFrame,
    SensorInstant,
    SensorRun,
)


class SensorIntake:
    """Feeds `core` (on_imu, on_pressure, on_navfix, on_gps); `gps_kwargs(sample)` gives the kind's
    update_gps keywords; `on_frame(frame)` is called for each SensorFrame."""

    def __init__(
        self,
        core,
        gps_kwargs: Callable,
        on_frame: Callable,
        lockstep: bool,
        frame_reads_core: Callable[[float], bool] | None = None,
    ) -> None:
        self.core = core
        self.gps_kwargs = gps_kwargs
        self.lockstep = lockstep
        self.loop_start = time.monotonic()  # real time: arrivals are stamped in s since this
        self.last: dict[str, float] = {}  # source ("imu", "pressure", "nav") -> last arrival, loop s
        self.seen: set[str] = set()  # sources heard: "imu", "pressure", "navfix", "gps", "range", "leak"
        self.leak = False
        self.bad_values = 0  # samples the estimator refused (NaN/inf, malformed)
        self._feed = {
            ImuSample: self._imu,
            PressureSample: self._pressure,
            NavFixSample: self._navfix,
            GpsSample: self._gps,
            RangeSample: self._range,
            LeakSample: self._leak,
            SensorFrame: on_frame,
            SensorInstant: self._instant,
            SensorRun: self._run,
        }
        # True when on_frame at that time may read the core's estimate (a lockstep control step): a run's
        # instants go to the estimator in one call up to such a frame, never past it; None: never
        self.frame_reads_core = frame_reads_core
        self._imu_pressure_run = getattr(core, "on_imu_pressure_run", None)
        self.on_frame = on_frame
        # the core's one-call IMU + pressure update (autopilot.core.AutopilotCore.on_imu_pressure); a core
        # without it gets the two calls
        self._imu_pressure = getattr(core, "on_imu_pressure", None)

    def feed(self, samples: list) -> None:
        """Hand samples (in time order) on; a ValueError (a value refused) counts in bad_values."""
        feed = self._feed
        for s in samples:
            try:
                feed[s.__class__](s)
            except ValueError:
                self.bad_values += 1

    def _instant(self, s: SensorInstant) -> None:
        """An IMU + pressure instant: what an ImuSample, a PressureSample and a SensorFrame of its parts would
        do, in that order, with the two estimator updates in one call where the core can (each part's
        ValueError counted on its own, as for separate samples)."""
        imu = s.accel is not None
        prs = s.pressure_pa is not None
        fused = self._imu_pressure
        if imu and prs and fused is not None and fused(s.t, s.accel, s.gyro, s.mag, s.pressure_pa):
            seen = self.seen
            seen.add("imu")
            seen.add("pressure")
            self._stamp("imu", s.t)
            self._stamp("pressure", s.t)
        else:
            if imu:
                try:
                    self._imu(s)
                except ValueError:
                    self.bad_values += 1
            if prs:
                try:
                    self._pressure(s)
                except ValueError:
                    self.bad_values += 1
        self.on_frame(s)

    def _run(self, run: SensorRun) -> None:
        """A SensorRun: each instant as _instant would take it, in order, with stretches of regular instants
        handed to the estimator in one call (the core's on_imu_pressure_run) before their frames; a stretch
        ends at the first frame that may read the estimate (frame_reads_core), so that frame sees exactly
        the instants up to its own."""
        n = len(run)
        ts, us = run.ts, run.time_usec
        batch, reads, on_frame = self._imu_pressure_run, self.frame_reads_core, self.on_frame
        k = 0
        while k < n:
            stop = n
            if reads is not None:
                for r in range(k, n):
                    if reads(ts[r]):
                        stop = r + 1
                        break
            m = batch(run, k, stop) if batch is not None else 0
            if m:
                e = k + m - 1
                self.seen.add("imu")
                self._stamp("imu", ts[e])
                flags, mask = run.flags, run.pressure_mask
                for i in range(e, k - 1, -1):  # the last instant with a pressure: its stamp
                    if int(flags[i]) & mask:
                        self.seen.add("pressure")
                        self._stamp("pressure", ts[i])
                        break
                for i in range(k, k + m):
                    on_frame(SensorFrame(ts[i], us[i]))
                k += m
            if k < stop:  # an instant the one call does not take: alone, as the source would give it
                self._instant(run.instant(k))
                k += 1

    def _stamp(self, source: str, t_sample: float) -> None:
        t = t_sample if self.lockstep else time.monotonic() - self.loop_start
        if math.isfinite(t):
            self.last[source] = t

    def _imu(self, s: ImuSample) -> None:
        self.core.on_imu(s.t, s.accel, s.gyro, s.mag)
        self.seen.add("imu")
        self._stamp("imu", s.t)

    def _pressure(self, s: PressureSample) -> None:
        self.core.on_pressure(s.t, s.pressure_pa)
        self.seen.add("pressure")
        self._stamp("pressure", s.t)

    def _navfix(self, s: NavFixSample) -> None:
        self.core.on_navfix(s.t, s.pos_ned, s.vel_body, s.quat)
        self.seen.add("navfix")
        self._stamp("nav", s.t)

    def _gps(self, s: GpsSample) -> None:
        self.core.on_gps(s.t, s.lat_deg, s.lon_deg, s.alt_m, **self.gps_kwargs(s))
        self.seen.add("gps")

    def _range(self, s: RangeSample) -> None:
        self.core.on_range(s.t, s.range_m, s.sigma_m)
        self.seen.add("range")

    def _leak(self, s: LeakSample) -> None:
        self.leak = s.leak
        self.seen.add("leak")
