"""kill -9 of a running sweep, then `hil sweep SPEC --resume DIR`: every run once, none missing, and the rows
those of an uninterrupted sweep (a real `python -m hil sweep` process and its pool workers)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from hil.sweeps.campaign import run_sweep
from hil.sweeps.rows import deterministic
from hil.sweeps.spec import load_spec

from .conftest import spec_text

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # three sweeps of 20 runs: ~20 s


def _count(db_path) -> int:
    if not db_path.exists():
        return 0
    try:
        with sqlite3.connect(db_path, timeout=1.0) as db:
            return db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    except sqlite3.OperationalError:  # the table is not made yet
        return 0


def test_kill_9_mid_sweep_then_resume_gives_every_row_once(write_spec, tmp_path):
    # 20 runs of 3 sim s (10 samples x 2 gains): the kill lands after 5 are done (polled every 20 ms, runs
    # take ~0.5 s each on 2 workers), so 15 are still to run; more runs would only lengthen the three sweeps,
    # most of all the uninterrupted in-process one at the end (~1 s a run on a loaded machine).
    spec_path = write_spec(spec_text(samples=10))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "hil", "sweep", str(spec_path), "--out", str(out), "--workers", "2"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen([*cmd, "--no-progress"], env=env, start_new_session=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    deadline = time.monotonic() + 120.0
    while _count(out / "ledger.sqlite") < 5 and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)  # the sweep and its pool workers, mid-run
    p.wait(10)
    done_at_kill = _count(out / "ledger.sqlite")
    assert 5 <= done_at_kill < 20, p.stdout.read().decode()[-2000:]
    r = subprocess.run([*cmd[:5], "--resume", str(out), "--workers", "2", "--no-progress"], env=env,
                       capture_output=True, text=True, timeout=180)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "20 runs" in r.stdout
    with sqlite3.connect(out / "ledger.sqlite") as db:
        runs = [k for (k,) in db.execute("SELECT run FROM runs ORDER BY run")]
    assert runs == list(range(20))  # no duplicate (the primary key), none missing
    spec = load_spec(spec_path)
    resumed = run_sweep(
        spec, out, workers=0, resume=True, progress=False, report=False
    )  # nothing left to run
    whole = run_sweep(spec, tmp_path / "whole", workers=0, progress=False, report=False)
    assert [deterministic(x) for x in resumed] == [deterministic(x) for x in whole]
