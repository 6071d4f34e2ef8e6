"""The kernel's own record of the real-time bench: `perf sched` beside the loops (hil bench --perf-sched).

The idle probe (hil.devtools.sched_probe) sleeps 1 ms at a time, so each of its run slices is a few
microseconds of Python. When the kernel's scheduler trace shows it *running* for milliseconds, the guest's
clock advanced while its virtual CPU executed nothing: the host paused the VM (or that vCPU). A guest-side
steal counter does not always see such pauses; the trace does. This module starts the recording and reads
`perf sched timehist`.

    perf sched record -k CLOCK_MONOTONIC -a -o FILE -- sleep SECONDS

CLOCK_MONOTONIC timestamps are those of time.monotonic() in every process, so the slices can be set beside the
autopilot's missed ticks (autopilot.timing.TickStats.overrun_spans). Times in s, durations in ms.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from hil.devtools.sched_probe import spans_overlapping

#: one line of `perf sched timehist`: end time, [cpu], task[tid], wait, sch delay, run time (ms)
_ROW = re.compile(r"\s*(\d+\.\d+)\s+\[(\d+)\]\s+\S*\[(\d+)(?:/\d+)?\]\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)")


def start_recording(out: Path, seconds: float) -> subprocess.Popen | None:
    """Start `perf sched record` over all CPUs for ``seconds``; None when perf is not installed."""
    perf = shutil.which("perf")
    if perf is None:
        return None
    cmd = [perf, "sched", "record", "-k", "CLOCK_MONOTONIC", "-a", "-o", str(out), "--"]
    return subprocess.Popen(
        [*cmd, "sleep", f"{seconds:g}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def run_slices(timehist: str, tid: int) -> list[tuple[float, float, int]]:
    """(start s, end s, cpu) of every run slice of thread ``tid`` in `perf sched timehist` output."""
    out = []
    for line in timehist.splitlines():
        m = _ROW.match(line)
        if m and int(m.group(3)) == tid:
            end, run_ms = float(m.group(1)), float(m.group(6))
            out.append((end - run_ms * 1e-3, end, int(m.group(2))))
    return out


def frozen_summary(slices: list[tuple[float, float, int]], misses: list, min_ms: float = 4.0) -> dict:
    """The probe's run slices longer than ``min_ms`` (it has no such work: a paused VM) and how many of
    another loop's missed (due, started) spans overlap one."""
    long = [(a, b) for a, b, _cpu in slices if (b - a) * 1e3 > min_ms]
    return {
        "slices": len(slices),
        "frozen": len(long),
        "frozen_max_ms": max(((b - a) * 1e3 for a, b in long), default=0.0),
        "frozen_total_ms": sum((b - a) * 1e3 for a, b in long),
        "misses": len(misses),
        "misses_in_frozen": spans_overlapping(misses, long),
    }


def summarize_recording(data: Path, probe_tid: int, misses: list, timeout_s: float = 900.0) -> dict:
    """Read the recording with `perf sched timehist` and summarize the probe's slices (frozen_summary)."""
    perf = shutil.which("perf")
    if perf is None or not data.exists():
        return {"available": False, "why": "perf is not installed" if perf is None else "no recording"}
    r = subprocess.run(
        [perf, "sched", "timehist", "-i", str(data)], capture_output=True, text=True, timeout=timeout_s
    )
    if r.returncode != 0:
        return {"available": False, "why": (r.stderr.strip().splitlines() or ["perf failed"])[-1]}
    return {"available": True, **frozen_summary(run_slices(r.stdout, probe_tid), misses)}
