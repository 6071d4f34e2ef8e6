"""hil.devtools.sched_probe: the idle sleeper that gives the machine's scheduling floor beside the real-time
bench."""

from __future__ import annotations

import json
import os

from hil.commands import bench
from hil.devtools import sched_trace
from hil.devtools.sched_probe import (
    StealWindows,
    main,
    measure,
    parse_steal_ticks,
    spans_overlapping,
    spans_with_steal,
)


def test_measure_counts_every_sleep_and_orders_its_figures():
    r = measure(0.2, period_s=0.002)
    # 0.2 s of 2 ms sleeps: at most 100, at least a few even on a loaded machine
    assert 5 <= r["sleeps"] <= 100
    assert r["oversleep_ms"]["n"] == r["sleeps"]
    assert 0 <= r["late_4ms"] <= r["late_1ms"] <= r["sleeps"]
    o = r["oversleep_ms"]
    assert 0.0 <= o["p50"] <= o["p99"] <= o["max"]


def test_main_writes_json_and_refuses_bad_arguments(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["--seconds", "0.05", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["priority"] == 0 and data["sleeps"] > 0
    assert main(["--seconds", "-1", "--out", str(out)]) == 2
    assert "must be > 0" in capsys.readouterr().err


def test_realtime_rows_show_the_floor(monkeypatch):
    floor = {"sleeps": 1000, "late_1ms": 3, "late_4ms": 2, "oversleep_ms": {"p99": 0.2, "max": 7.5}}
    result = {"sim": {}, "ap": {}, "prio_note": "", "floor": floor}
    monkeypatch.setattr(bench, "run_realtime", lambda *a: result)
    rows = {r.figure: r for r in bench.bench_realtime(True, 1, "bluerov2-heavy", 0.1)}
    assert rows["machine: idle sleeper late > 4 ms"].value == 2
    assert rows["machine: idle sleeper oversleep max"].value == 7.5
    assert "of 1000 1 ms sleeps" in rows["machine: idle sleeper late > 4 ms"].note


def test_realtime_rows_count_the_kernels_taken_on_after_ready(monkeypatch):
    ap = {"late_kernels": ["vehicle_sim.faces.px4_hil.scan_controls(readonly array(uint8, 1d, C))"]}
    result = {"sim": {"late_kernels": []}, "ap": ap, "prio_note": "", "floor": {}}
    monkeypatch.setattr(bench, "run_realtime", lambda *a: result)
    rows = {r.figure: r for r in bench.bench_realtime(True, 1, "bluerov2-heavy", 0.1)}
    assert rows["autopilot kernels taken on after READY"].value == 1
    assert rows["autopilot kernels taken on after READY"].note == "scan_controls"
    assert rows["sim kernels taken on after READY"].value == 0


PROC_STAT = """cpu  100 0 20 900 5 0 7 30 0 0
cpu0 50 0 10 450 2 0 3 12 0 0
cpu1 50 0 10 450 3 0 4 18 0 0
intr 12345
"""


def test_steal_ticks_are_the_eighth_field_of_the_per_cpu_lines():
    assert parse_steal_ticks(PROC_STAT) == 30  # 12 + 18, the aggregate "cpu" line not counted twice
    assert parse_steal_ticks("cpu0 1 2 3\n") is None  # an old kernel without the field


def test_late_wake_ups_are_attributed_to_steal_in_their_window_or_the_next():
    readings = iter([0, 0, 2, 2, 2, 2])  # start, then one reading per closed window
    w = StealWindows(read=lambda: next(readings), window_s=0.5)
    w.t_last = 0.0  # the test's clock
    w.late()
    w.tick(1.0)  # window 1: one late wake-up, no steal yet (booked at the next timer tick) ...
    w.tick(2.0)  # window 2: 2 ticks of steal -> the late wake-up of window 1 had steal
    w.late()
    w.late()
    w.tick(3.0)  # window 3: two late wake-ups, no steal here or in window 4
    w.tick(4.0)
    s = w.summary()
    assert s["late_4ms"] == 3 and s["late_4ms_with_steal"] == 1
    assert s["windows"] == 4 and s["windows_with_steal_fraction"] == 0.5  # windows 1 and 2
    assert s["steal_ms"] == 2 * 1e3 / os.sysconf("SC_CLK_TCK")


def test_steal_rows_say_when_the_machine_has_no_counters():
    rows = bench.steal_rows({"available": False})
    assert len(rows) == 1 and "no steal counters" in rows[0].note
    rows = bench.steal_rows(
        {
            "available": True,
            "steal_ms": 40.0,
            "windows": 10,
            "window_s": 0.1,
            "windows_with_steal_fraction": 0.1,
            "late_4ms": 3,
            "late_4ms_with_steal": 2,
        }
    )
    assert rows[1].value == 2 and "of 3" in rows[1].note and "10.0 %" in rows[1].note


def test_autopilot_misses_are_matched_to_steal_windows_across_processes():
    windows = [[0.0, 0.1, 0], [0.1, 0.2, 3], [0.2, 0.3, 0], [0.3, 0.4, 0]]
    # a miss inside the steal window, one just before it (booked late: stretched by one window), one far off
    spans = [[0.12, 0.15], [0.02, 0.05], [0.31, 0.33]]
    assert spans_with_steal(spans, windows, 0.1) == 2
    assert spans_with_steal([], windows) == 0
    steal = {"available": True, "steal_ms": 30.0, "windows": 4, "window_s": 0.1,
             "windows_with_steal_fraction": 0.5, "late_4ms": 0, "late_4ms_with_steal": 0,
             "window_spans": windows}  # fmt: skip
    steal["late_spans"] = [[0.30, 0.32]]  # the probe itself stalled during the third miss only
    rows = {r.figure: r for r in bench.steal_rows(steal, spans)}
    assert rows["autopilot missed deadlines with steal"].value == 2
    assert "of 3" in rows["autopilot missed deadlines with steal"].note
    assert rows["autopilot missed deadlines, probe late too"].value == 1


def test_spans_overlapping_counts_each_span_once():
    assert spans_overlapping([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], [[1.5, 1.6], [1.7, 3.2]]) == 2
    assert spans_overlapping([[1.0, 2.0]], []) == 0


TIMEHIST = """           time    cpu  task name                       wait time  sch delay   run time
                        [tid/pid]                          (msec)     (msec)     (msec)
--------------- ------  ------------------------------  ---------  ---------  ---------
   36667.698570 [0001]  <idle>                              0.019      0.000      6.843
   36667.698831 [0001]  python[12448]                       8.267      3.328      0.261
   36667.747682 [0001]  python[12463]                       7.105      3.563     48.851
   36667.748000 [0000]  memfd:sealed-91[28520]              1.000      0.100      0.038
   36667.749000 [0000]  python[12463]                       0.500      0.010      0.010
"""


def test_perf_timehist_slices_and_the_probes_frozen_ones():
    sl = sched_trace.run_slices(TIMEHIST, 12463)
    assert len(sl) == 2 and sl[0][2] == 1
    assert abs((sl[0][1] - sl[0][0]) * 1e3 - 48.851) < 1e-6
    # the autopilot missed one tick inside that slice and one long after it
    s = sched_trace.frozen_summary(sl, [[36667.70, 36667.76], [36670.0, 36670.03]])
    assert s["frozen"] == 1 and abs(s["frozen_max_ms"] - 48.851) < 1e-6
    assert s["misses"] == 2 and s["misses_in_frozen"] == 1
    rows = {r.figure: r for r in bench.trace_rows({"available": True, **s})}
    assert rows["autopilot missed deadlines in VM pauses"].value == 1
    assert bench.trace_rows(None) == []
    assert "perf" in bench.trace_rows({"available": False, "why": "perf is not installed"})[0].note
