"""hil.run.ardusub_speed (the peer of `hil bench --peer ardusub`) and the bench's peer rows.

The window arithmetic and the ratio rows are pure; the measurement itself runs the real ArduSub SITL binary
for a few wall seconds when $ARDUSUB_BIN names one (skipped with the reason otherwise)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest

from hil.commands.bench import PeerRuns, Row
from hil.run.ardusub_speed import SpeedWindow, cpu_seconds, measure, sitl_argv

BIN = os.environ.get("ARDUSUB_BIN", "")


def test_window_rate_is_sim_over_wall_between_first_and_last_sample():
    w = SpeedWindow()
    assert math.isnan(w.rate())
    w.add(100.0, 5_000)
    assert math.isnan(w.rate())  # one sample: no interval yet
    w.add(100.5, 25_000)
    w.add(102.0, 85_000)
    assert w.sim_s == pytest.approx(80.0) and w.wall_s == pytest.approx(2.0)
    assert w.rate() == pytest.approx(40.0)


def test_window_refuses_a_clock_that_goes_back():
    w = SpeedWindow()
    w.add(1.0, 10_000)
    w.add(2.0, 10_000)  # equal is fine: two messages in one sim millisecond
    with pytest.raises(ValueError, match="went back"):
        w.add(3.0, 9_999)


def test_cpu_seconds_reads_this_process_from_proc():
    a = cpu_seconds(os.getpid())
    end = time.process_time() + 0.2
    while time.process_time() < end:
        pass
    b = cpu_seconds(os.getpid())
    assert 0.1 <= b - a <= 2.0  # /proc ticks are 10 ms: 0.2 s of spinning shows as ~0.2 s


def test_sitl_argv_runs_the_binary_with_its_own_submarine_physics():
    argv = sitl_argv(Path("/x/ardusub"), 4, [Path("/d/sub-6dof.parm")], 1000.0)
    assert argv[0] == "/x/ardusub" and "sim_vehicle.py" not in " ".join(argv)
    assert argv[argv.index("--model") + 1] == "vectored_6dof"
    assert argv[argv.index("--speedup") + 1] == "1000" and argv[argv.index("-I") + 1] == "4"
    assert argv[argv.index("--defaults") + 1] == "/d/sub-6dof.parm" and "--wipe" in argv


def test_peer_rows_divide_our_speeds_by_the_peers_median():
    speeds = iter([40.0, 20.0, 50.0])
    peer = PeerRuns(Path("/x"), 1.0, measure=lambda b, wall_s: {"real_time_factor": next(speeds),
                                                                 "cpu_ms_per_sim_s": 10.0})  # fmt: skip
    for _ in range(3):
        peer.measure_once()
    ours = [
        Row("lockstep", "two processes (sim s/wall s)", 20.0),
        Row("lockstep", "two processes, every step", 10.0),
        Row("inprocess", "sim s per wall s", 200.0),
        Row("inprocess", "sim s per CPU s", 300.0),
        Row("lockstep", "  simulator CPU", 30.0),
        Row("lockstep", "  autopilot CPU", 20.0),
    ]
    rows = {r.figure: r.value for r in peer.rows(ours)}
    assert rows["ArduSub SITL top speed"] == 40.0  # median of 40, 20, 50
    assert rows["ours / ArduSub: two processes, control grid"] == pytest.approx(0.5)
    assert rows["ours / ArduSub: two processes, every IMU tick"] == pytest.approx(0.25)
    assert rows["ours / ArduSub: in process, bench loop"] == pytest.approx(5.0)
    assert "ours / ArduSub: in process, scenario runner" not in rows  # not run: no ratio
    # per CPU s: ArduSub 10 ms per sim s = 100 sim s per CPU s; ours 50 ms (20 sim s per CPU s) and 300
    assert rows["ours / ArduSub per CPU s: two processes"] == pytest.approx(0.2)
    assert rows["ours / ArduSub per CPU s: in process"] == pytest.approx(3.0)


@pytest.mark.skipif(
    not (BIN and os.access(BIN, os.X_OK)), reason="ARDUSUB_BIN is not set to an ArduSub SITL binary"
)
def test_measure_runs_ardusub_sitl_faster_than_real_time():
    r = measure(Path(BIN), wall_s=3.0)
    assert r["samples"] >= 3 and r["wall_s"] >= 3.0
    assert r["real_time_factor"] > 2.0  # --speedup 1000: flat out; real time would be 1.0
    assert r["sim_s"] == pytest.approx(r["real_time_factor"] * r["wall_s"])
    assert 0 < r["cpu_ms_per_sim_s"] < 1000  # > 2x real time on 2 cores: < 1 CPU s per sim s
