"""Which compiled kernels a process took on after its start-up.

A numba kernel meets a new argument type (a read-only array where start-up warmed a writable one, a float32
where it warmed a float64) by compiling a new signature (~1 s, several under load) or, when numba's cache
holds it, loading it (~10-30 ms). Inside a real-time loop either is a stall: a simulator that compiles for a
second sends no IMU sample for a second, and the autopilot's IMU-lost failsafe (1 s) surfaces the vehicle.
Every process warms the signatures its loop uses before it says READY; a census taken then and read at exit
names any it missed, so the warm-up can be proven complete by a test instead of hoped.

The census counts the signatures of every numba dispatcher that is a module attribute of this project's
packages (PACKAGES); a module imported after the census counts with all its signatures.
"""

from __future__ import annotations

import sys

from numba.core.dispatcher import Dispatcher

PACKAGES = frozenset({"autopilot", "bridge", "common", "hil", "vehicle_sim", "vehicles"})


def _dispatchers() -> dict[int, Dispatcher]:
    """The project's loaded numba dispatchers by id (a kernel imported under two names counts once)."""
    out: dict[int, Dispatcher] = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or name.partition(".")[0] not in PACKAGES:
            continue
        for value in list(vars(mod).values()):
            if isinstance(value, Dispatcher):
                out[id(value)] = value
    return out


def _name(d: Dispatcher, sig: tuple) -> str:
    f = d.py_func
    return f"{f.__module__}.{f.__qualname__}({', '.join(str(t) for t in sig)})"


class KernelCensus:
    """The signatures loaded when built; late() names those added since (compiled or loaded from cache)."""

    def __init__(self) -> None:
        self._seen = {k: set(d.overloads) for k, d in _dispatchers().items()}

    def late(self) -> list[str]:
        """'module.kernel(arg types)' of every signature added since the census, sorted."""
        out = []
        for k, d in _dispatchers().items():
            seen = self._seen.get(k, ())
            out.extend(_name(d, sig) for sig in d.overloads if sig not in seen)
        return sorted(out)


def late_notice(who: str, late: list[str]) -> str | None:
    """The one line a process prints at exit when it took kernels on after READY (each one a stall inside its
    loop: a warm-up missed that signature); None when it took none."""
    return f"{who}: kernels taken on after READY: {'; '.join(late)}" if late else None
