"""hil.run.cpu: the least busy CPU from /proc/stat (pure); every thread of a real child process pinned."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from hil.run.cpu import cpu_busy_ticks, least_busy, pick_cpu, pin_to_cpu


def test_least_busy_cpu_counts_all_but_idle_and_iowait_ticks():
    before = "cpu  10 0 10 100 5 0 0 0 0 0\ncpu0 5 0 5 50 0 0 0 0 0 0\ncpu1 5 0 5 50 5 0 0 0 0 0\nintr 1 2\n"
    # cpu0: +40 user; cpu1: +50 iowait and +30 idle (waiting, not busy) and +5 system
    after = "cpu  0 0 0 0 0 0 0 0 0 0\ncpu0 45 0 5 50 0 0 0 0 0 0\ncpu1 5 0 10 80 55 0 0 0 0 0\n"
    assert cpu_busy_ticks(before) == {0: 10, 1: 10}
    assert least_busy(before, after, {0, 1}) == 1
    assert least_busy(before, after, {0}) == 0  # only what this process may run on
    assert least_busy(before, before, {0, 1}) == 1  # a tie: away from CPU 0
    assert pick_cpu(0.01) in os.sched_getaffinity(0)


def test_pin_to_cpu_moves_every_thread_of_a_process():
    code = (
        "import threading, time; [threading.Thread(target=time.sleep, args=(30,)).start() for _ in range(3)]"
    )
    child = subprocess.Popen([sys.executable, "-c", code + "; time.sleep(30)"])
    try:
        time.sleep(0.5)
        cpu = max(os.sched_getaffinity(0))
        pin_to_cpu(child.pid, cpu)
        tids = os.listdir(f"/proc/{child.pid}/task")
        assert len(tids) >= 4 and all(os.sched_getaffinity(int(t)) == {cpu} for t in tids)
    finally:
        child.kill()
        child.wait()
    pin_to_cpu(child.pid, cpu)  # gone: nothing to do, no error
