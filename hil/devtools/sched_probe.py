"""The machine's scheduling floor: how late a process that does nothing but sleep wakes up.

`hil bench --only realtime` runs this beside the simulator and the autopilot, at their priority, for the same
minutes. A loop that sleeps ``period_s`` and measures how much later than asked it woke up has no work of its
own, so its oversleep is what the kernel (and, on a virtual machine, the hypervisor) costs any loop: a step of
the simulator (4 ms) or the autopilot (20 ms) cannot be on time more reliably than this probe is.

    python -m hil.devtools.sched_probe --seconds 60 --priority 10 --out probe.json

Writes {"sleeps", "late_1ms", "late_4ms", "oversleep_ms": {n, p50, p99, max, mean}, "steal": {...}}
(late_X: wake-ups more than X ms after the asked time). Pure measurement; the numbers are wall-clock
(time.monotonic) milliseconds.

Steal (Linux guests): the kernel counts, per CPU, the time the hypervisor ran something else while this
guest's virtual CPU wanted to run (the 8th number of the cpuN lines of /proc/stat, in clock ticks of
1/USER_HZ s). The probe reads those counters every ``window_s`` (0.1 s), so it can say whether its late
wake-ups fell where the hypervisor took CPU time away ("late_4ms_with_steal") and how often any window has
steal at all ("windows_with_steal_fraction", the base rate to compare with).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from vehicle_sim.records.timing import summarize_ms


def parse_steal_ticks(proc_stat: str) -> int | None:
    """Sum over the cpuN lines of /proc/stat of the steal field (clock ticks); None without such a field."""
    total, seen = 0, False
    for line in proc_stat.splitlines():
        f = line.split()
        if len(f) > 8 and f[0].startswith("cpu") and f[0] != "cpu":
            total += int(f[8])
            seen = True
    return total if seen else None


def read_steal_ticks(path: str = "/proc/stat") -> int | None:
    """Steal ticks of all CPUs now (see parse_steal_ticks); None where the file or the field is missing."""
    try:
        with open(path) as f:
            return parse_steal_ticks(f.read())
    except (OSError, ValueError):
        return None


#: how many late wake-ups (slept, woke) the probe keeps for hil bench's comparison with other loops' misses
MAX_LATE_SPANS = 5000


class StealWindows:
    """Steal-time bookkeeping of the probe in windows of ``window_s``: per window, the wake-ups more than 4 ms
    late and the steal ticks the kernel added. The guest kernel books steal at its next timer tick, so a stall
    at the end of one window may show in the next: a late wake-up counts as "with steal" when its window or
    the next one has steal, and the base rate is computed the same way over all windows."""

    def __init__(self, read=read_steal_ticks, window_s: float = 0.1) -> None:
        self.read, self.window_s = read, window_s
        self.start = self.last = read()
        self.t_last = time.monotonic()
        self.late_now = 0
        self.windows: list[tuple[int, int]] = []  # (late wake-ups, steal ticks) per closed window
        self.spans: list[tuple[float, float, int]] = []  # (start, end monotonic s, steal ticks) per window
        self.late_spans: list[tuple[float, float]] = []  # (slept, woke) monotonic s of the late wake-ups

    def late(self, t0: float | None = None, t1: float | None = None) -> None:
        """A wake-up more than 4 ms late; (t0, t1): when that sleep began and ended (monotonic s)."""
        self.late_now += 1
        if t0 is not None and t1 is not None and len(self.late_spans) < MAX_LATE_SPANS:
            self.late_spans.append((t0, t1))

    def tick(self, now: float) -> None:
        """Close the window when ``window_s`` has passed (cheap otherwise)."""
        if now - self.t_last < self.window_s:
            return
        cur = self.read()
        if cur is None or self.last is None:
            return
        self.windows.append((self.late_now, cur - self.last))
        self.spans.append((self.t_last, now, cur - self.last))
        self.last, self.t_last, self.late_now = cur, now, 0

    def summary(self) -> dict:
        if self.start is None or self.last is None or not self.windows:
            return {"available": False}
        hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        w = self.windows
        stolen = [w[i][1] + (w[i + 1][1] if i + 1 < len(w) else 0) > 0 for i in range(len(w))]
        return {
            "available": True,
            "steal_ms": (self.last - self.start) * 1e3 / hz,
            "windows": len(w),
            "window_s": self.window_s,
            "windows_with_steal_fraction": sum(stolen) / len(w),
            "late_4ms": sum(n for n, _ in w),
            "late_4ms_with_steal": sum(n for (n, _), s in zip(w, stolen) if s),
            "window_spans": [list(sp) for sp in self.spans],  # for hil bench: other loops' misses vs steal
            "late_spans": [list(sp) for sp in self.late_spans],  # and vs this probe's own stalls
        }


def spans_overlapping(spans: list, others: list) -> int:
    """How many (a, b) spans overlap at least one (c, d) span of ``others`` (the same monotonic clock)."""
    return sum(any(c < b and d > a for c, d in others) for a, b in spans)


def spans_with_steal(spans: list, windows: list, window_s: float = 0.1) -> int:
    """How many (due, started) spans of another loop (monotonic s: one clock across processes) overlap a
    window with steal, the span stretched by ``window_s`` for the kernel's late booking (as above)."""
    hits = 0
    for a, b in spans:
        hits += any(s > 0 and t0 < b + window_s and t1 > a for t0, t1, s in windows)
    return hits


def measure(seconds: float, period_s: float = 0.001, steal: StealWindows | None = None) -> dict:
    """Sleep ``period_s`` again and again for ``seconds``; the oversleep figures (see the module doc)."""
    over: list[float] = []
    steal = steal if steal is not None else StealWindows()
    end = time.monotonic() + seconds
    while (t0 := time.monotonic()) < end:
        time.sleep(period_s)
        t1 = time.monotonic()
        o = max(0.0, t1 - t0 - period_s)
        over.append(o)
        if o > 4e-3:
            steal.late(t0, t1)
        steal.tick(t1)
    return {
        "sleeps": len(over),
        "late_1ms": sum(o > 1e-3 for o in over),
        "late_4ms": sum(o > 4e-3 for o in over),
        "oversleep_ms": summarize_ms(over),
        "steal": steal.summary(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.devtools.sched_probe", description=__doc__.split("\n")[0]
    )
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
