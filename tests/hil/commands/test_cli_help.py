"""Every `hil` subcommand builds its parser and answers --help (a clash of option names between the shared
stack options and a command's own, e.g. two --speed, raises inside argparse before any work starts)."""

from __future__ import annotations

import contextlib
import io

import pytest

from hil.cli import SUBCOMMANDS, main


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_subcommand_help(name):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            code = main([name, "--help"])  # vcan-vm returns its code; the others exit from argparse
        except SystemExit as e:
            code = e.code
    assert code in (0, None), out.getvalue()
    assert "usage:" in out.getvalue()
