"""hil.commands.mission.progress_printer off a terminal (logs, CI): a line when the waypoint changes, else at
most one per period, so a mission that passes waypoints faster than the period still logs each one seen."""

from hil.commands.mission import progress_printer


def test_a_log_gets_a_line_per_waypoint_and_one_per_period_between(capsys):
    show = progress_printer(tty=False, every_s=3600.0)
    for line, step in [("w1 a", 0), ("w1 b", 0), ("w2 a", 1), ("w2 b", 1), ("w3 a", 2)]:
        show(line, step)
    assert capsys.readouterr().out.split() == ["w1", "a", "w2", "a", "w3", "a"]
    every = progress_printer(tty=False, every_s=0.0)
    every("x", 0)
    every("y", 0)
    assert capsys.readouterr().out.split() == ["x", "y"]
