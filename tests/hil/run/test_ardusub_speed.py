"""hil.run.ardusub_speed (the peer of `hil bench --peer ardusub`: ArduSub alone and ArduSub on
json_physics) and the bench's peer rows.

The window arithmetic, the command lines and the ratio rows are pure; the measurements themselves run the
real ArduSub SITL binary for a few wall seconds when $ARDUSUB_BIN names one (skipped with the reason
otherwise)."""

from __future__ import annotations

import math
import os
import socket
import time
from pathlib import Path

import pytest

from hil.commands.bench import PeerRuns, Row
from hil.run.ardusub import FAST_FRAME_RATE_HZ
from hil.run.ardusub_speed import (
    JSON_PORT,
    SpeedWindow,
    cpu_seconds,
    free_instance,
    measure,
    measure_pair,
    own_physics_config,
    pair_config,
)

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


def test_own_physics_argv_runs_the_binary_with_its_own_submarine_physics(tmp_path):
    cfg = own_physics_config(Path("/x/ardusub"), 4, 1000.0)
    argv = cfg.sitl_argv(tmp_path, [Path("/d/sub-6dof.parm")])
    assert argv[0] == "/x/ardusub" and "sim_vehicle.py" not in " ".join(argv)
    a = dict(zip(argv[1::2], argv[2::2]))
    assert a["--model"] == "vectored_6dof" and "--sim-port-out" not in a  # no json_physics: no JSON port
    assert a["--speedup"] == "1000" and a["-I"] == "4" and a["--serial0"] == "tcp:5800"
    assert a["--defaults"] == "/d/sub-6dof.parm"
    assert "--defaults" not in cfg.sitl_argv(tmp_path, [])  # outside an ArduPilot tree: SITL's own


def test_pair_argv_flies_json_sim_at_the_fast_frame_rate_on_one_cpu(tmp_path):
    cfg = pair_config(Path("/x/ardusub"), 5, 1000.0, same_cpu=True)
    a = dict(zip(argv := cfg.sitl_argv(tmp_path, [tmp_path / "a.parm"]), argv[1:]))
    assert a["--model"] == "JSON:127.0.0.1" and a["--sim-port-out"] == str(JSON_PORT + 50)
    assert a["--speedup"] == "1000" and a["-I"] == "5"
    sim = cfg.sim_argv()
    assert (
        sim[sim.index("--port") + 1] == str(JSON_PORT + 50) and sim[sim.index("--status-every") + 1] == "0.0"
    )
    assert cfg.frame_rate_hz == FAST_FRAME_RATE_HZ and cfg.cpu in os.sched_getaffinity(0)
    assert pair_config(Path("/x/ardusub"), 5, same_cpu=False).cpu is None


def test_free_instance_skips_an_instance_whose_json_port_is_taken():
    n = free_instance()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", JSON_PORT + 10 * n))
        assert free_instance(first=n) > n


def test_peer_rows_divide_our_speeds_by_the_peers_median():
    speeds = iter([40.0, 20.0, 50.0])
    peer = PeerRuns(Path("/x"), 1.0, measure=lambda b, wall_s: {"real_time_factor": next(speeds),
                                                                 "cpu_ms_per_sim_s": 10.0},
                    measure_pair=None)  # fmt: skip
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
    assert "ArduSub SITL on our physics (JSON face)" not in rows  # no pair measured: no pair rows


def test_pair_rows_set_each_pair_beside_its_own_rounds_top_speed():
    own = iter([80.0, 40.0, 60.0])
    pair = iter([40.0, 30.0, 20.0])
    peer = PeerRuns(
        Path("/x"), 1.0,
        measure=lambda b, wall_s: {"real_time_factor": next(own), "cpu_ms_per_sim_s": 12.0},
        measure_pair=lambda b, wall_s: {"real_time_factor": next(pair), "cpu_ms_per_sim_s": 14.0,
                                        "sim_cpu_ms_per_sim_s": 6.0, "frame_rate_hz": 400.0},
    )  # fmt: skip
    for _ in range(3):
        peer.measure_once()
    rows = {r.figure: r for r in peer.rows([])}
    assert rows["ArduSub SITL on our physics (JSON face)"].value == 30.0  # median of 40, 30, 20
    assert rows["  json_physics CPU"].value == 6.0 and rows["  ArduSub CPU on our physics"].value == 14.0
    # each round's ratio (0.5, 0.75, 0.333), then their median: not 30 / 60 of the medians
    ratio = rows["on our physics / ArduSub top speed"]
    assert ratio.value == pytest.approx(0.5) and ratio.ok is True  # the target: >= 0.5
    assert rows["on our physics / ArduSub per CPU s"].value == pytest.approx(12.0 / 20.0)


@pytest.mark.skipif(
    not (BIN and os.access(BIN, os.X_OK)), reason="ARDUSUB_BIN is not set to an ArduSub SITL binary"
)
def test_measure_runs_ardusub_sitl_faster_than_real_time():
    r = measure(Path(BIN), wall_s=3.0)
    assert r["samples"] >= 3 and r["wall_s"] >= 3.0
    assert r["real_time_factor"] > 2.0  # --speedup 1000: flat out; real time would be 1.0
    assert r["sim_s"] == pytest.approx(r["real_time_factor"] * r["wall_s"])
    assert 0 < r["cpu_ms_per_sim_s"] < 1000  # > 2x real time on 2 cores: < 1 CPU s per sim s


@pytest.mark.skipif(
    not (BIN and os.access(BIN, os.X_OK)), reason="ARDUSUB_BIN is not set to an ArduSub SITL binary"
)
def test_measure_pair_runs_ardusub_on_json_sim_faster_than_real_time():
    """Both processes counted: a pair that did not run lockstep (json_physics idle) would show ~0 CPU there;
    2x is far below what the pair reaches (30-48x measured on the loaded 2-core VM) and above real time."""
    r = measure_pair(Path(BIN), wall_s=3.0)
    assert r["samples"] >= 3 and r["real_time_factor"] > 2.0
    assert 0 < r["sim_cpu_ms_per_sim_s"] < 1000 and 0 < r["cpu_ms_per_sim_s"] < 1000
    assert r["frame_rate_hz"] == FAST_FRAME_RATE_HZ and r["cpu"] in os.sched_getaffinity(0)
    assert r["cpus"] == {"ardusub": [r["cpu"]], "sim": [r["cpu"]]}  # ArduSubStack pinned both
