"""The sensor source seam (autopilot.io.source): a toy SensorSource written here, an IMU + pressure sensor at
a fixed rate in lockstep, drives the real autopilot loop (AutopilotApp over assembled parts, no simulator, no
CAN bus); the estimator sees its samples (the estimated depth follows the pressure it serves) and every frame
is answered through the answer sink."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.app import AppConfig, AutopilotApp
from autopilot.assemble import assemble
from autopilot.io.samples import ImuSample, PressureSample, SensorFrame
from bridge.mavlink.hil_contract import LOCKSTEP

RATE_HZ = 100.0
G = 9.80665


class ToySource:
    """A vehicle at rest at depth(t) m: IMU and pressure every 1/RATE_HZ s, FRAMES_PER_POLL frames a poll."""

    FRAMES_PER_POLL = 50

    def __init__(self, depth_of_t, pressure_of_depth, n_frames: int, when_done) -> None:
        self.endpoint = "toy:imu+pressure"
        self.peer = "the toy"
        self.depth_of_t, self.pressure_of_depth = depth_of_t, pressure_of_depth
        self.n_frames, self.when_done = n_frames, when_done
        self.k = 0
        self.polls = 0
        self.connected = False

    def connect(self, timeout_s: float) -> None:
        self.connected = True

    def fds(self) -> list[int]:
        return []

    def poll(self, now: float) -> list:
        self.polls += 1
        out: list = []
        for _ in range(self.FRAMES_PER_POLL):
            if self.k >= self.n_frames:
                self.when_done()
                break
            us = round(self.k * 1e6 / RATE_HZ)
            t = us * 1e-6
            out.append(ImuSample(t, np.array([0.0, 0.0, -G]), np.zeros(3), np.array([0.2, 0.0, 0.4])))
            out.append(PressureSample(t, self.pressure_of_depth(self.depth_of_t(t))))
            out.append(SensorFrame(t, us))
            self.k += 1
        return out

    def counters(self) -> dict:
        return {"messages": 3 * self.k, "bad_bytes": 0, "reconnects": 0}

    def close(self) -> None:
        self.connected = False


class RecordingSink:
    """An answer sink that keeps (time_usec, n commands, flags) of every answer, and what `probe()` says
    then."""

    def __init__(self, probe=lambda: None) -> None:
        self.sent: list[tuple[int, int, int]] = []
        self.probed: list = []
        self.probe = probe

    def send(self, time_usec: int, commands, flags: int) -> int:
        self.sent.append((time_usec, len(commands), flags))
        self.probed.append(self.probe())
        return flags


@pytest.fixture
def app_parts(free_udp_port, tmp_path):
    config = AppConfig(
        bus="none",
        lockstep=True,
        gcs=[f"udpin:127.0.0.1:{free_udp_port}"],
        param_file=str(tmp_path / "p.json"),
    )
    parts = assemble(config)
    yield config, parts
    parts.gcs.close()


def test_toy_source_drives_the_loop_and_the_estimator(app_parts):
    config, parts = app_parts
    est = parts.core.estimator

    def depth(t: float) -> float:  # 2 m, then 3 m after 10 s
        return 2.0 if t < 10.0 else 3.0

    n = int(20.0 * RATE_HZ)
    app = None
    source = ToySource(depth, est.pressure_pa, n, lambda: app.request_stop())
    answer = RecordingSink(probe=lambda: (app.core.steps, float(est.estimate()[0][2])))
    parts.source, parts.answer = source, answer
    app = AutopilotApp(config, parts)
    assert app.run() == 0
    assert source.k == n and not source.connected
    # every frame answered in lockstep, with its own time, the commands of the last step
    assert [s[0] for s in answer.sent] == [round(k * 1e6 / RATE_HZ) for k in range(n)]
    assert all(flags & LOCKSTEP for _, _, flags in answer.sent)
    assert answer.sent[-1][1] == len(parts.vehicle.thrusters)
    # control steps at the vehicle's rate (50 Hz) on the frames' time; the depth estimate follows the pressure
    assert answer.probed[-1][0] == pytest.approx(20.0 * config.loop_rate_hz, abs=2)
    depth_at = {round(us * 1e-6, 2): z for (us, _, _), (_, z) in zip(answer.sent, answer.probed)}
    assert depth_at[9.9] == pytest.approx(2.0, abs=0.05)
    assert depth_at[19.9] == pytest.approx(3.0, abs=0.05)
    assert {"imu", "pressure"} <= app.intake.seen and app.intake.bad_values == 0
    assert app.last_sensor_t == pytest.approx((n - 1) / RATE_HZ)


def test_refused_samples_are_counted_not_fatal(app_parts):
    config, parts = app_parts
    parts.source = ToySource(lambda t: 1.0, lambda d: float("nan"), 10, lambda: None)
    parts.answer = RecordingSink()
    app = AutopilotApp(config, parts)
    app.intake.feed(parts.source.poll(0.0))
    assert app.intake.bad_values == 10 and "pressure" not in app.intake.seen
    assert len(parts.answer.sent) == 10


def test_wait_set_follows_the_descriptors_without_rebuilding(app_parts):
    """The loop's select set (AutopilotApp._fds): the same list object while nothing changed; a new source
    descriptor (a reconnect) or another GCS endpoint list gives a new one with the new descriptors."""
    config, parts = app_parts
    source = ToySource(lambda t: 1.0, lambda d: 1e5, 1, lambda: None)
    fds = [7]
    source.fds = lambda: list(fds)
    parts.source, parts.answer = source, RecordingSink()
    app = AutopilotApp(config, parts)
    gcs_fd = parts.gcs.link.endpoints[0].sock.fileno()
    first, alone = app._fds(gcs=True), app._fds(gcs=False)
    assert first == [7, gcs_fd] and alone == [7]
    assert app._fds(gcs=True) is first and app._fds(gcs=False) is alone  # not rebuilt per wait
    fds[0] = 9  # the source reconnected on another descriptor
    assert app._fds(gcs=True) == [9, gcs_fd] and app._fds(gcs=False) == [9]
    eps, parts.gcs.link.endpoints = parts.gcs.link.endpoints, []  # no GCS endpoints any more
    assert app._fds(gcs=True) == [9]
    parts.gcs.link.endpoints = eps  # (closed by the fixture)
