"""Real ArduSub SITL on vehicle_sim's JSON face (issue 8), judged on vehicle_sim's truth log.

Needs an ArduSub SITL binary in $ARDUSUB_BIN (build: docs/ardusub.md); skipped with the reason otherwise.
Each test runs `python -m hil.run.ardusub_fly CHECK` (json_physics + ArduSub + a pymavlink GCS) inside a
private
network namespace when `unshare -rn` works (SITL listens on all interfaces), else on this host's loopback.
Slow: ArduSub boots, its EKF settles, then the flight runs in real time (SIM_SPEEDUP 1), 1-5 min each.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from hil.run.ardusub import netns_argv, netns_available
from tests.integration._hil_procs import HIL, cmdline, descendants, gone

BIN = os.environ.get("ARDUSUB_BIN", "")
pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(
        not (BIN and os.access(BIN, os.X_OK)),
        reason="ARDUSUB_BIN is not set to an ArduSub SITL binary (build it as docs/ardusub.md says)",
    ),
]
NETNS = netns_available() if BIN else False


def fly(check: str, tmp_path, timeout: float = 900.0) -> dict:
    out = tmp_path / f"{check}.json"
    argv = [sys.executable, "-m", "hil.run.ardusub_fly", check, "--json", str(out), "--ardusub", BIN]
    r = subprocess.run(netns_argv(argv) if NETNS else argv, capture_output=True, text=True, timeout=timeout)
    assert out.exists(), f"no result: rc {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    res = json.loads(out.read_text())
    print(json.dumps(res, indent=1))
    assert "error" not in res, res
    return res


@pytest.mark.timeout(1000)
def test_arms_in_manual_and_manual_control_descent_moves_our_vehicle_down(tmp_path):
    r = fly("manual", tmp_path)
    assert r["true_descent_m"] > 0.3, r  # 8 s of z = 200 (down) in MANUAL
    assert r["ok"]


@pytest.mark.timeout(1000)
def test_alt_hold_keeps_true_depth_within_5_cm_for_30_s(tmp_path):
    r = fly("althold", tmp_path)
    assert r["hold_s"] >= 29.0 and r["true_depth_start_m"] > 0.8
    assert r["max_dev_m"] <= 0.05, r
    assert r["ok"]


@pytest.mark.timeout(1200)
def test_auto_mission_uploaded_with_pymavlink_completes_on_our_physics(tmp_path):
    r = fly("auto", tmp_path, timeout=1100)
    assert r["t_done"] is not None and len(r["reached"]) == 5, r
    assert r["worst_m"] < 1.0 and r["ok"]


@pytest.mark.can
@pytest.mark.timeout(1000)
def test_can_esc_telemetry_shows_our_rpm_following_ardusub_commands(tmp_path):
    r = fly("can", tmp_path)
    rest, fwd, down, _back = (s["rpm"] for s in r["steps"])
    assert max(abs(v) for v in rest) < 50, r["steps"][0]
    assert min(abs(v) for v in fwd[:4]) > 100 and min(abs(v) for v in down[4:]) > 100, r["steps"]
    assert all(v > 0 for v in r["steps"][1]["voltage_cV"])
    assert r["ok"]


@pytest.mark.timeout(300)
def test_hil_up_ardusub_sitl_prints_endpoints_and_stops_clean(tmp_path):
    argv = [HIL, "up", "--autopilot", "ardusub-sitl", "--ardusub", BIN, "--status-every", "2"]
    p = subprocess.Popen(
        netns_argv(argv) if NETNS else argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )  # fmt: skip
    lines: list[str] = []
    try:
        assert p.stdout is not None
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline:
            ln = p.stdout.readline()
            if not ln:
                break
            lines.append(ln)
            if ln.startswith("status t="):
                break
        text = "".join(lines)
        assert "tcp:127.0.0.1:5760" in text and "hil up: READY" in text, text
        tree = descendants(p.pid)
        cmds = " | ".join(cmdline(c) for c in tree)
        assert "vehicle_sim.json_physics" in cmds and "ardusub" in cmds, cmds
        p.send_signal(signal.SIGTERM)
        assert p.wait(60) == 0
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not all(gone(c) for c in tree):
            time.sleep(0.2)
        assert all(gone(c) for c in tree), [cmdline(c) for c in tree if not gone(c)]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)


@pytest.mark.timeout(300)
def test_hil_up_ardusub_speed_factor_runs_sitl_faster_than_real_time(tmp_path):
    """--speed-factor is SITL's --speedup: the pair's status line must show more than real time (the option
    used to be accepted and ignored: 1.0x), with 400 Hz physics frames. 1.5x is far below what the pair
    reaches on a loaded 2-core machine (10x, the cap, measured) and far above the 1.0x of the option
    ignored."""
    argv = [HIL, "up", "--autopilot", "ardusub-sitl", "--ardusub", BIN, "--status-every", "2"]
    argv += ["--speed-factor", "10"]
    p = subprocess.Popen(
        netns_argv(argv) if NETNS else argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )  # fmt: skip
    lines: list[str] = []
    speeds: list[float] = []
    try:
        assert p.stdout is not None
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline and len(speeds) < 3:
            ln = p.stdout.readline()
            if not ln:
                break
            lines.append(ln)
            if ln.startswith("status t=") and " speed=" in ln:
                speeds.append(float(ln.split(" speed=")[1].split("x")[0]))
        text = "".join(lines)
        assert "lockstep, at most 10x real time (SITL --speedup), physics frames 400 Hz" in text, text
        assert " rate=400 " in lines[-1], lines[-1]  # SITL follows SIM_RATE_HZ 400
        assert len(speeds) == 3, text
        assert max(speeds) > 1.5, text
        p.send_signal(signal.SIGTERM)
        assert p.wait(60) == 0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)


def test_hil_up_ardusub_refuses_a_bad_speed_factor():
    r = subprocess.run(
        [HIL, "up", "--autopilot", "ardusub-sitl", "--ardusub", BIN, "--speed-factor", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode != 0 and "--speed-factor 0 must be a number > 0" in r.stderr, r.stderr
