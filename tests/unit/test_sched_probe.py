"""hil.sched_probe: the idle sleeper that gives the machine's scheduling floor beside the real-time bench."""

from __future__ import annotations

import json

from hil import bench
from hil.sched_probe import main, measure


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
