"""Stop signals for the operator's long-running commands: SIGTERM, SIGINT and SIGHUP become one exception
in the main thread, so a command unwinds through its `finally` blocks and stops its children (no orphans)."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator


class Stopped(BaseException):
    """Raised in the main thread by SIGTERM / SIGINT / SIGHUP (BaseException: not swallowed by except
    Exception)."""


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Turn SIGTERM / SIGINT / SIGHUP into `Stopped` in the main thread; restore the handlers after."""

    def handler(signum, frame):
        for s in sigs:  # a second signal during shutdown is ignored
            signal.signal(s, signal.SIG_IGN)
        raise Stopped(signal.Signals(signum).name)

    sigs = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
