"""The statistics and bookkeeping helpers behind `hil bench` (no timing asserts: figures are printed)."""

from __future__ import annotations

import math

import pytest

from autopilot.timing import SensorPhaseLock, TickStats, percentiles_ms
from hil.commands.bench import (
    Row,
    _names,
    fmt_value,
    format_table,
    judge,
    main,
    median_runs,
    parse_timing_line,
    status_rtfs,
)
from vehicle_sim.records.timing import LatencyTracker, StepTiming, summarize_ms


# --------------------------------------------------------------------------------------------- summaries
def test_summarize_ms_converts_to_ms_and_drops_non_finite():
    s = summarize_ms([0.001 * k for k in range(1, 101)] + [math.nan, math.inf])
    assert s["n"] == 100
    assert s["p50"] == pytest.approx(50.5)
    assert s["p99"] == pytest.approx(99.01)
    assert s["max"] == pytest.approx(100.0)
    assert s["mean"] == pytest.approx(50.5)


def test_summarize_ms_of_nothing_is_nan_not_an_error():
    s = summarize_ms([])
    assert s["n"] == 0 and math.isnan(s["p99"]) and math.isnan(s["max"])
    p = percentiles_ms([math.nan])
    assert p["n"] == 0 and math.isnan(p["p50"])


# ------------------------------------------------------------------------------------------- latency pairing
def test_latency_pairs_sensor_send_with_the_raw_command_that_followed():
    lt = LatencyTracker()
    lt.sent(4000, wall=10.000)
    lt.sent(8000, wall=10.004)
    lt.raw_command(wall=10.0051)
    assert lt.controls(8000, can_sent=True, wall=10.0052) == pytest.approx(0.0011)
    # without CAN the HIL_ACTUATOR_CONTROLS arrival is the command arrival
    assert lt.controls(4000, can_sent=False, wall=10.0030) == pytest.approx(0.0030)
    s = lt.summary()
    assert s["n"] == 2 and s["max"] == pytest.approx(3.0)


def test_latency_counts_unpairable_messages_and_never_shifts_later_pairs():
    lt = LatencyTracker(keep=2)
    for k, t_us in enumerate((0, 4000, 8000)):
        lt.sent(t_us, wall=1.0 + 0.004 * k)
    assert lt.controls(0, can_sent=False, wall=2.0) is None  # forgotten (keep=2)
    assert lt.controls(8000, can_sent=True, wall=2.0) is None  # CAN_SENT but no RawCommand seen
    lt.raw_command(wall=1.0085)  # a lost one ...
    lt.raw_command(wall=1.0090)  # ... and the one that belongs to the next controls
    assert lt.controls(8000, can_sent=True, wall=1.0091) == pytest.approx(0.001)
    assert lt.controls(4000, can_sent=True, wall=1.0100) is None  # the stale arrival was dropped
    s = lt.summary()
    assert s["unknown_sensor"] == 1 and s["no_raw_command"] == 2 and s["n"] == 1


def test_step_timing_counts_missed_deadlines():
    st = StepTiming(period_s=0.004)
    for late in (0.0, 0.0001, 0.0039, 0.004, 0.010):
        st.step(late)
    s = st.summary()
    assert s["missed"] == 2 and s["n"] == 5 and s["max"] == pytest.approx(10.0)


# ------------------------------------------------------------------------------------------- autopilot ticks
def test_tick_stats_lateness_interval_and_overruns():
    ts = TickStats(period_s=0.02)
    for k, late in enumerate((0.0, 0.001, 0.0, 0.025)):
        sched = 1.0 + 0.02 * k
        assert ts.tick(sched + late, sched) == pytest.approx(late)
    s = ts.summary()
    assert s["ticks"] == 4 and s["overruns"] == 1
    assert s["lateness_ms"]["max"] == pytest.approx(25.0)
    # intervals 21, 19, 45 ms -> deviations 1, 1, 25 ms
    assert s["interval_dev_ms"]["n"] == 3 and s["interval_dev_ms"]["max"] == pytest.approx(25.0)
    with pytest.raises(ValueError):
        TickStats(0.0)
    warm = TickStats(period_s=0.02, skip=2)
    for late in (0.5, 0.5, 0.001):
        warm.tick(1.0 + late, 1.0)
    assert warm.overruns == 0 and warm.summary()["lateness_ms"]["n"] == 1


def test_phase_lock_pulls_ticks_to_just_after_sensor_arrivals_with_bounded_steps():
    """Simulated clocks: sensors arrive every 4 ms at phase 1.3 ms; ticks every 20 ms start at phase 0."""
    pll = SensorPhaseLock(lag_s=0.0004, gain=0.2, max_step_s=0.0001)
    period, sp, phase = 0.02, 0.004, 0.0013
    tick, corrections = 0.0, []
    arrival_k = 0
    for _ in range(400):
        while phase + arrival_k * sp <= tick:  # every arrival up to the tick
            pll.on_sensor(arrival_k * 4000, phase + arrival_k * sp)
            arrival_k += 1
        c = pll.correction(tick)
        corrections.append(c)
        tick += period + c
    assert max(abs(c) for c in corrections) <= 0.0001 + 1e-12  # jitter bound holds
    err = pll.phase_error(tick - period - corrections[-1])
    assert err is not None and abs(err) < 5e-5  # locked: tick ~ arrival + lag
    assert pll.sensor_period_s == pytest.approx(sp)


def test_phase_lock_without_sensors_or_with_stale_ones_does_nothing():
    pll = SensorPhaseLock(stale_s=0.1)
    assert pll.correction(5.0) == 0.0
    pll.on_sensor(0, 1.0)
    pll.on_sensor(4000, 1.004)
    assert pll.correction(1.5) == 0.0  # last sample 0.5 s old: no stream, no steering


# --------------------------------------------------------------------------------------------- table helpers
def test_judge_targets():
    assert judge(250.0, ">= 200") is True
    assert judge(150.0, ">= 200") is False
    assert judge(0.8, "<= 1") is True
    assert judge(0.0, "== 0") is True
    assert judge(math.nan, "<= 1") is False
    assert judge(3.0, "") is None
    with pytest.raises(ValueError):
        judge(1.0, "about 3")


def test_format_table_lists_every_row_with_verdicts():
    rows = [
        Row("physics", "real-time factor", 433.2, "x", ">= 200", "8 thrusters"),
        Row("realtime", "latency p99", 7.5, "ms", "<= 5"),
        Row("esc", "decode", 12.34, "us"),
        Row("lockstep", "FAILED", math.nan, note="RuntimeError: no HEARTBEAT"),
    ]
    lines = format_table(rows).splitlines()
    assert len(lines) == 2 + len(rows)
    assert "433 x" in lines[2] and "yes" in lines[2]
    assert "NO" in lines[3] and "<= 5 ms" in lines[3]
    assert "12.3 us" in lines[4]
    assert "n/a" in lines[5] and "no HEARTBEAT" in lines[5]
    assert fmt_value(0.01234) == "0.0123" and fmt_value(5.0) == "5.00"


def test_median_runs_takes_the_median_of_numbers():
    vals = iter([{"x": 3.0, "name": "a"}, {"x": 1.0, "name": "b"}, {"x": 2.0, "name": "c"}])
    r = median_runs(lambda: next(vals), 3)
    assert r["x"] == 2.0 and r["name"] == "c" and r["repeats"] == 3


def test_median_runs_alternates_with_between():
    order: list[str] = []
    median_runs(lambda: order.append("ours") or {"x": 1.0}, 3, between=lambda: order.append("peer"))
    assert order == ["ours", "peer"] * 3


def test_peer_without_a_binary_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.delenv("ARDUSUB_BIN", raising=False)
    assert main(["--only", "physics", "--peer", "ardusub"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ARDUSUB_BIN" in err[0]


def test_status_rtfs_and_timing_line_parsing():
    lines = [
        "vehicle-sim: READY hil=tcp:127.0.0.1:1 bus=mcast:3",
        "status t=1.000s rtf=0.50 connected=yes",
        "status t=2.000s rtf=12.25 connected=yes",
        "status t=3.000s rtf=14.00 connected=yes",
        "status t=3.000s rtf=0.00 connected=yes",
    ]
    assert status_rtfs(lines, after_sim_s=1.0) == [(2.0, 12.25), (3.0, 14.0)]
    out = 'autopilot: READY\nautopilot: timing {"ticks": 5, "overruns": 0}\nautopilot: timing {bad\n'
    assert parse_timing_line(out) == {"ticks": 5, "overruns": 0}
    assert parse_timing_line("nothing") is None


def test_bench_names_are_checked():
    assert _names("physics, esc") == ["physics", "esc"]
    assert _names(None) == []
    with pytest.raises(ValueError, match="unknown benchmark"):
        _names("physics,warp")
