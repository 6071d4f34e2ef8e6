"""hil.devtools.io_floor moves the traffic it says it measures: every CAN frame each way reaches the other
side through the real mcast bus, the HIL link's bytes go round, and both sides report their CPU."""

from __future__ import annotations

from hil.devtools.io_floor import Traffic, main, measure, sweep


def test_probe_carries_the_pattern_it_names(mcast_bus):
    t = Traffic(hil_writes=2, status_frames=5, command_frames=3, gcs_datagrams=1)
    f = measure(t, steps=150, bus_number=int(mcast_bus.partition(":")[2]))
    assert (f.status_seen, f.commands_seen) == (150 * 5, 150 * 3)
    assert f.speed > 0 and f.sim_us > 0 and f.ap_us > 0


def test_probe_without_can_frames_sees_none():
    f = measure(Traffic(1, 0, 0, 0), steps=50, same_cpu=False)
    assert (f.status_seen, f.commands_seen) == (0, 0)


def test_sweep_changes_one_part_at_a_time():
    base = Traffic()
    runs = sweep(base)
    assert runs[0] == base and len(set(runs)) == len(runs)
    assert Traffic(1, 5, 3, 1) in runs and Traffic(2, 0, 3, 1) in runs and Traffic(1, 0, 0, 0) in runs


def test_bad_counts_are_refused_in_one_line(capsys):
    assert main(["--status-frames", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("io_floor:") and "\n" not in err
