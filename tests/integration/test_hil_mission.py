"""`hil mission FILE` (issue 4): a shipped .plan flies to completion on a running `hil up`; a malformed file
is refused with one line before anything starts."""

from __future__ import annotations

import json
import re
import signal

import pytest

from tests.integration._hil_procs import HIL, descendants

pytestmark = [pytest.mark.integration, pytest.mark.can]


def test_shipped_plan_flies_to_completion(spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path):
    gcs, api = free_udp_ports(2)
    up = spawn(
        HIL, "up", "--lockstep", "--hil-port", str(free_tcp_port), "--gcs-port", str(gcs),
        "--api-port", str(api), "--bus", mcast_bus, "--params", str(tmp_path / "p.json"),
        name="hil-up",
    )  # fmt: skip
    up.wait_for("hil up: READY", timeout=60)
    mis = spawn(
        HIL, "mission", "dive", "--connect", f"udpin://127.0.0.1:{api}", "--timeout", "90", name="mission"
    )
    rc = mis.proc.wait(150)
    out = mis.output()
    assert rc == 0, out[-3000:]
    assert "3 waypoints (plan)" in out and "finished 3/3 waypoints" in out
    # the progress line, one per waypoint at least (in lockstep the sim clock may pass the first waypoint
    # between two polls of the 0.5 s wall-clock progress loop)
    shown = {int(k) for k in re.findall(r"waypoint (\d)/3", out)}
    assert shown and shown <= {1, 2, 3}, out[-3000:]
    depth = float(out.split("max depth ")[1].split()[0])
    assert 2.5 < depth < 3.5  # dive.plan goes to 3 m
    tree = descendants(up.pid)
    up.proc.send_signal(signal.SIGTERM)
    assert up.proc.wait(20) == 0 and tree


@pytest.mark.parametrize(
    "content, needle",
    [
        ("{broken", "not valid JSON"),
        (
            json.dumps({"fileType": "Plan", "mission": {"items": [{"command": 16, "params": [0, 0]}]}}),
            "7 numbers",
        ),
        ("QGC WPL 110\n0\t1\t0\t16\n", "expected 12 columns"),
    ],
)
def test_malformed_file_is_refused_before_anything_starts(spawn, free_tcp_port, tmp_path, content, needle):
    bad = tmp_path / "bad.plan"
    bad.write_text(content)
    mis = spawn(HIL, "mission", str(bad), "--start", "--hil-port", str(free_tcp_port), name="mission")
    assert mis.proc.wait(30) == 2
    lines = mis.output().strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and needle in lines[0] and str(bad) in lines[0], lines
    assert not descendants(mis.pid)
