"""BoardClock (autopilot.io.board.clock): a board's stamps onto the host clock, through latency, drift,
reboots, jumps ahead and TIMESYNC."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.io.board.clock import BoardClock


def _stream(clock, boot_s, host0, n, period, latency, drift_ppm=0.0):
    """n stamps every `period` board s from boot_s, arriving host0 + elapsed + latency(k); mapped times."""
    out = []
    for k in range(n):
        board = boot_s + k * period
        host = host0 + k * period / (1.0 + drift_ppm * 1e-6) + latency(k)
        out.append((host, clock.observe(board, host)))
    return np.array(out)


def test_the_offset_is_the_least_delayed_message_not_the_queueing():
    c = BoardClock()
    rng = np.random.default_rng(1)
    lat = rng.uniform(0.002, 0.030, 500)  # 2..30 ms transport latency
    lat[::50] = 0.002  # some messages get through fast
    got = _stream(c, 100.0, 5000.0, 500, 0.02, lambda k: lat[k])
    true = 5000.0 + np.arange(500) * 0.02  # the instant each sample was taken, on the host clock
    err = got[50:, 1] - true[50:]
    assert np.all(err >= 0.0) and np.all(err <= 0.0021)  # within the fastest latency, not the mean (16 ms)
    assert np.all(np.diff(got[:, 1]) > 0) and c.jumps == 0


def test_drift_is_followed_within_the_window():
    c = BoardClock(window_s=5.0)
    got = _stream(c, 0.0, 10.0, 3000, 0.02, lambda k: 0.001, drift_ppm=200.0)  # 60 s, 12 ms of drift
    true = 10.0 + np.arange(3000) * 0.02 / (1 + 200e-6)
    assert np.max(np.abs(got[:, 1] - true - 0.001)) < 0.0015  # 5 s window * 200 ppm = 1 ms


def test_a_reboot_restarts_the_mapping_and_time_never_goes_back():
    c = BoardClock()
    a = _stream(c, 500.0, 20.0, 100, 0.02, lambda k: 0.003)
    b = _stream(c, 0.5, 22.0, 100, 0.02, lambda k: 0.003)  # booted again: stamps from 0.5 s
    assert c.jumps == 1
    assert b[0, 1] > a[-1, 1]
    assert b[-1, 1] == pytest.approx(22.0 + 0.003 + 99 * 0.02, abs=1e-6)  # latency is in a one-way offset


def test_a_stamp_jumping_ahead_is_a_new_time_base_but_a_late_message_is_not():
    c = BoardClock()
    _stream(c, 0.0, 0.0, 50, 0.02, lambda k: 0.001)
    c.observe(1.0 + 0.5, 1.0 + 1.2)  # 0.5 s late over the link: latency, the offset stays
    assert c.jumps == 0 and c.offset == pytest.approx(0.001)
    c.observe(1.04 + 10.0, 1.04)  # board time leapt 10 s forward (a clock set): new base
    assert c.jumps == 1 and c.offset == pytest.approx(-10.0)


def test_timesync_gives_the_offset_without_the_latency_bias():
    c = BoardClock()
    _stream(c, 0.0, 100.0, 10, 0.02, lambda k: 0.020)  # every message 20 ms late: one-way offset biased
    assert c.offset == pytest.approx(100.020)
    assert c.observe_sync(0.25, 100.2495, 100.2505)  # round trip 1 ms around board 0.25 s
    assert c.offset == pytest.approx(100.0)
    assert not c.observe_sync(0.3, 100.0, 100.2)  # a 200 ms round trip is not trusted


def test_a_board_slower_than_real_time_keeps_its_own_pace_through_timesyncs():
    # ArduSub SITL at 0.6 of real time: 50 Hz stamps every 20 ms of board time, 33 ms apart on the host
    c = BoardClock()
    got = []
    for k in range(1500):  # 30 board s, 50 host s
        board, host = k * 0.02, 100.0 + k * 0.02 / 0.6 + 0.002
        got.append(c.observe(board, host))
        if k % 50 == 0:  # a TIMESYNC answered each board second, 1 ms round trip
            c.observe_sync(board, host - 0.0005, host + 0.0005)
    steps = np.diff(got)
    assert np.all(steps == pytest.approx(0.02, rel=0.06))  # board steps, not host ones (33 ms)
    assert np.max(steps) < 0.03  # no TIMESYNC jumps the times on (0.4 s a second otherwise)
    assert c.jumps == 0
