"""argparse `type=` helpers shared by the simulator and autopilot command lines.

Each helper takes the option name (for the error message) and returns a converter that argparse calls on
the option's text; a bad value raises `argparse.ArgumentTypeError` with a one-line, clear message.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def whole(name: str) -> Callable[[str], int]:
    """argparse type: a whole number >= 1 (clear error otherwise)."""

    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {text!r}")
        return v

    return conv


def positive(name: str) -> Callable[[str], float]:
    """argparse type: a finite number > 0 (clear error otherwise)."""

    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text!r}")
        return v

    return conv
