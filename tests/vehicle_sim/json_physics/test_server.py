"""`python -m vehicle_sim.json_physics`'s command line, in process: a bad CAN option is one line, and the
bench times the CAN case with a RawCommand per frame that really drives the thrusters."""

from __future__ import annotations

import pytest

from vehicle_sim.json_physics.server import main


def test_a_negative_can_timeout_is_one_clear_line(capsys):
    assert main(["--port", "0", "--bus", "virtual:json-cli-timeout", "--can-timeout", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "CAN timeout" in err[0], err


@pytest.mark.parametrize("bus, driven", [("none", ""), ("virtual:json-cli-bench", ", 300 driven over CAN")])
def test_bench_reports_the_frames_the_bank_drove(capsys, bus, driven):
    assert main(["--port", "0", "--bench", "300", "--bench-rate", "1200", "--bus", bus]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("json-sim bench: 300 frames at 1200 Hz"), out
    assert out.endswith(driven) and ("driven over CAN" in out) == bool(driven), out
