"""One line of `hil doctor`: a name, a level (ok, warn, fail) and the reason; FAIL makes the exit code 1."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

OK, WARN, FAIL = "ok", "warn", "fail"


@dataclass(frozen=True)
class Check:
    name: str
    level: str
    text: str

    def line(self) -> str:
        return f"{self.level:4s}  {self.name:26s} {self.text}"


def guarded(name: str, fn: Callable[..., list[Check]], *args, **kwargs) -> list[Check]:
    """Run a check; whatever it raises becomes one FAIL line (a missing device must never crash doctor)."""
    try:
        return fn(*args, **kwargs)
    except Exception as e:  # the point: any failure of a device or tool is a report line, not a traceback
        first = str(e).splitlines()[0] if str(e) else ""
        return [Check(name, FAIL, f"check could not run: {type(e).__name__}: {first}")]
