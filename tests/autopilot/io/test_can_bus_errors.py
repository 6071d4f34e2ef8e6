"""The autopilot's command line on a CAN bus it cannot open: one line on stderr and exit 2, no traceback."""

from __future__ import annotations

import pytest

from autopilot.cli import main


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("pythoncan:nope:x", "unknown python-can interface 'nope'"),
        ("pythoncan:slcan:/dev/hil-no-such-tty@1M", "cannot open pythoncan:slcan:/dev/hil-no-such-tty"),
        ("bogus:1", "unknown CAN bus spec 'bogus:1'"),
    ],
)
def test_a_bus_that_cannot_be_opened_is_one_line(spec, needle, tmp_path, capsys):
    rc = main(["--bus", spec, "--params", str(tmp_path / "p.json"), "--duration", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
