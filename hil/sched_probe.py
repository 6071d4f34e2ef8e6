"""The machine's scheduling floor: how late a process that does nothing but sleep wakes up.

`hil bench --only realtime` runs this beside the simulator and the autopilot, at their priority, for the same
minutes. A loop that sleeps ``period_s`` and measures how much later than asked it woke up has no work of its
own, so its oversleep is what the kernel (and, on a virtual machine, the hypervisor) costs any loop: a step of
the simulator (4 ms) or the autopilot (20 ms) cannot be on time more reliably than this probe is.

    python -m hil.sched_probe --seconds 60 --priority 10 --out probe.json

Writes {"sleeps", "late_1ms", "late_4ms", "oversleep_ms": {n, p50, p99, max, mean}} (late_X: wake-ups more
than X ms after the asked time). Pure measurement; the numbers are wall-clock (time.monotonic) milliseconds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from vehicle_sim.timing import summarize_ms


def measure(seconds: float, period_s: float = 0.001) -> dict:
    """Sleep ``period_s`` again and again for ``seconds``; the oversleep figures (see the module doc)."""
    over: list[float] = []
    end = time.monotonic() + seconds
    while (t0 := time.monotonic()) < end:
        time.sleep(period_s)
        over.append(max(0.0, time.monotonic() - t0 - period_s))
    return {
        "sleeps": len(over),
        "late_1ms": sum(o > 1e-3 for o in over),
        "late_4ms": sum(o > 4e-3 for o in over),
        "oversleep_ms": summarize_ms(over),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.sched_probe", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, required=True, help="how long to measure (s)")
    ap.add_argument("--period-ms", type=float, default=1.0, help="sleep asked each time (ms, default 1)")
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority 1..99 (0: normal)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.period_ms <= 0:
        print("sched_probe: --seconds and --period-ms must be > 0", file=sys.stderr)
        return 2
    result: dict = {"priority": 0}
    if args.priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            result["priority"] = args.priority
        except (OSError, AttributeError) as e:
            result["priority_error"] = str(e)
    result |= measure(args.seconds, args.period_ms / 1e3)
    Path(args.out).write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
