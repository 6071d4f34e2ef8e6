"""Which CPU a lockstep pair runs on: the least busy one, and every thread of both processes put there.

Two processes in strict lockstep (one always waits for the other: ArduSub SITL on json_physics, our simulator
and autopilot) gain no parallelism from a second CPU, only a cross-CPU wake-up per message: an
inter-processor interrupt and an idle virtual CPU woken on this VM (finish_task_switch was 23-32 % of both
processes' samples in `perf record`, docs/ardusub.md). On one CPU the waiting process's wake-up is a plain
context switch. Linux only (/proc/stat, sched_setaffinity).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

CPU_SAMPLE_S = 0.2  # how long pick_cpu watches /proc/stat: a few scheduler ticks (4 ms each at HZ 250)


def cpu_busy_ticks(proc_stat: str) -> dict[int, int]:
    """Per CPU, the ticks not idle (all but idle and iowait) of a /proc/stat text."""
    out = {}
    for ln in proc_stat.splitlines():
        name, *vals = ln.split() or [""]
        if name.startswith("cpu") and name[3:].isdigit():
            v = [int(x) for x in vals]
            out[int(name[3:])] = sum(v) - v[3] - (v[4] if len(v) > 4 else 0)
    return out


def least_busy(before: str, after: str, allowed: set[int]) -> int:
    """The allowed CPU with the fewest busy ticks between two /proc/stat texts (ties: the highest number,
    away from CPU 0's interrupts)."""
    a, b = cpu_busy_ticks(before), cpu_busy_ticks(after)
    return min(sorted(allowed), key=lambda c: (b.get(c, 0) - a.get(c, 0), -c))


def pick_cpu(sample_s: float = CPU_SAMPLE_S) -> int:
    """The least busy CPU this process may run on, over ``sample_s`` s of /proc/stat (Linux)."""
    stat = Path("/proc/stat")
    before = stat.read_text()
    time.sleep(sample_s)
    return least_busy(before, stat.read_text(), os.sched_getaffinity(0))


def pin_to_cpu(pid: int, cpu: int) -> None:
    """Put every thread of process ``pid`` on CPU ``cpu`` (threads made later inherit their maker's mask).
    A process or thread that is gone already is skipped."""
    for _ in range(2):  # a thread started while the first pass ran is caught by the second
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except FileNotFoundError:
            return
        for tid in tids:
            try:
                os.sched_setaffinity(tid, {cpu})
            except (ProcessLookupError, PermissionError):
                pass
