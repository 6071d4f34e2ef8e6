"""`hil up` (issue 4): supervised children, status line, SIGTERM leaves no process, restart, clear errors."""

from __future__ import annotations

import os
import re
import signal
import socket
import time

import pytest

from tests.integration._hil_procs import HIL, cmdline, descendants, gone

pytestmark = [pytest.mark.integration, pytest.mark.can]


def up_args(tcp: int, udp: list[int], bus: str, tmp_path, *extra: str) -> list[str]:
    return [
        HIL, "up",
        "--hil-port", str(tcp), "--gcs-port", str(udp[0]), "--api-port", str(udp[1]),
        "--bus", bus, "--params", str(tmp_path / "params.json"), *extra,
    ]  # fmt: skip


def wait_line(proc, parts: tuple[str, ...], timeout: float) -> str:
    """The first output line of `proc` that contains every one of `parts` (AssertionError after timeout s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in proc.output().splitlines():
            if all(p in line for p in parts):
                return line
        time.sleep(0.2)
    raise AssertionError(f"no line with {parts} in {timeout} s:\n{proc.output()[-2000:]}")


def wait_gone(pids: list[int], timeout: float = 15.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [p for p in pids if not gone(p)]
        if not left:
            return []
        time.sleep(0.1)
    return [p for p in pids if not gone(p)]


def test_up_shows_status_and_sigterm_leaves_no_process(
    spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path
):
    udp = free_udp_ports(2)
    up = spawn(*up_args(free_tcp_port, udp, mcast_bus, tmp_path), name="hil-up")
    up.wait_for("hil up: READY", timeout=60)
    assert f"tcp:127.0.0.1:{free_tcp_port}" in up.output() and mcast_bus in up.output()
    # the live status line, from both children: the ESC state turns from none to CAN once the autopilot's
    # first RawCommand reaches the simulator's bank, the mode once the autopilot's status is read (under load
    # either may come a line later than the other: CI printed "mode=? ... esc=CAN" once)
    line = wait_line(up, ("esc=CAN", "mode=MANUAL"), timeout=30)
    assert "disarmed" in line and "rtf=" in line
    tree = descendants(up.pid)
    cmds = " | ".join(cmdline(p) for p in tree)
    assert "vehicle_sim" in cmds and "autopilot" in cmds, cmds
    up.proc.send_signal(signal.SIGTERM)  # only the parent: it must take its children down itself
    assert up.proc.wait(20) == 0
    assert "hil up: stopped" in up.output()
    left = wait_gone(tree)
    assert not left, f"left behind: {[(p, cmdline(p)) for p in left]}"


def test_crashed_child_is_restarted(spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path):
    udp = free_udp_ports(2)
    up = spawn(*up_args(free_tcp_port, udp, mcast_bus, tmp_path, "--max-restarts", "2"), name="hil-up")
    up.wait_for("hil up: READY", timeout=60)
    tree = descendants(up.pid)
    ap = next(p for p in tree if "-m autopilot" in cmdline(p))
    os.kill(ap, signal.SIGKILL)
    up.wait_for("autopilot exited (code -9); restarting", timeout=15)
    up.wait_for("autopilot restarted", timeout=60)
    n = len(up.lines)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not any("mode=MANUAL" in ln for ln in list(up.lines)[n:]):
        time.sleep(0.2)
    assert any("mode=MANUAL" in ln for ln in list(up.lines)[n:]), up.output()[-2000:]
    tree = descendants(up.pid)
    up.proc.send_signal(signal.SIGINT)
    assert up.proc.wait(20) == 0
    assert not wait_gone(tree)


def test_lockstep_runs_both_processes_on_the_one_cpu_it_names(
    spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path
):
    up = spawn(*up_args(free_tcp_port, free_udp_ports(2), mcast_bus, tmp_path, "--lockstep"), name="hil-up")
    up.wait_for("hil up: READY", timeout=60)
    m = re.search(r"both processes on CPU (\d+)", up.output())
    assert m, up.output()[-2000:]
    cpu = int(m.group(1))
    assert cpu in os.sched_getaffinity(0)
    tree = descendants(up.pid)
    kids = [p for p in tree if "-m vehicle_sim" in cmdline(p) or "-m autopilot" in cmdline(p)]
    assert len(kids) == 2, [cmdline(p) for p in tree]
    for pid in kids:  # every thread, the numba and reader threads too
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        assert all(os.sched_getaffinity(t) == {cpu} for t in tids), (cmdline(pid), cpu)
    up.proc.send_signal(signal.SIGTERM)
    assert up.proc.wait(20) == 0


def test_hil_port_in_use_is_one_clear_line(spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", free_tcp_port))
        s.listen()
        up = spawn(*up_args(free_tcp_port, free_udp_ports(2), mcast_bus, tmp_path), name="hil-up")
        assert up.proc.wait(30) == 2
    out = up.output().strip().splitlines()
    assert len(out) == 1 and str(free_tcp_port) in out[0] and "--hil-port" in out[0], out


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--controller", "nope"], "unknown controller 'nope'"),
        (["--vehicle", "no-such-rov"], "--vehicle"),
        (["--real-time", "--speed-factor", "2"], "--speed-factor 2 needs --lockstep"),
        (["--lockstep", "--speed-factor", "-1"], "--speed-factor -1 must be a number > 0"),
    ],
)
def test_bad_names_are_refused_before_starting(
    spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path, extra, needle
):
    up = spawn(*up_args(free_tcp_port, free_udp_ports(2), mcast_bus, tmp_path, *extra), name="hil-up")
    assert up.proc.wait(30) == 2
    out = up.output().strip().splitlines()
    assert len(out) == 1 and needle in out[0] and "Traceback" not in up.output(), out
