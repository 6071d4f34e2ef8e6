"""`vehicle-sim --board`: a bad combination is one line on stderr and exit code 2 (vehicle_sim.cli)."""

from __future__ import annotations

import pytest

from vehicle_sim.cli import main


@pytest.mark.parametrize(
    "argv,words",
    [
        (["--board", "ardusub"], "--board needs --board-link"),
        (["--board", "px4", "--board-link", "tcp:0", "--lockstep"], "drop --lockstep"),
        (["--board", "ardusub", "--board-link", "tcp:0", "--board-option", "legacy=maybe"], "bad value"),
        (["--board", "ardusub", "--board-link", "bogus:1"], "unknown scheme"),
        (["--board", "ardusub", "--board-link", "tcp:0", "--vehicle", "quad-x"], "underwater"),
    ],
)
def test_bad_board_options_exit_2_with_one_line(argv, words, capsys):
    assert main([*argv, "--bus", "none", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err, err
