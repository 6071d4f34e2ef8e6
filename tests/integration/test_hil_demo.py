"""`hil demo` (issue 4): the command `./run demo` runs, as a user gets it (real time), must finish the
built-in mission in under 3 minutes, exit 0 and leave a report with a plot made from the truth log."""

from __future__ import annotations

import json

import pytest

from tests.integration._hil_procs import HIL

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.slow]


@pytest.mark.timeout(200)
def test_demo_finishes_and_writes_report(spawn, free_tcp_port, free_udp_ports, mcast_bus, tmp_path):
    gcs, api = free_udp_ports(2)
    run = tmp_path / "run"
    demo = spawn(
        HIL, "demo", "--run-dir", str(run), "--hil-port", str(free_tcp_port), "--gcs-port", str(gcs),
        "--api-port", str(api), "--bus", mcast_bus, name="demo",
    )  # fmt: skip
    rc = demo.proc.wait(190)
    out = demo.output()
    assert rc == 0, out[-3000:]
    assert "hil demo: FINISHED 4/4 waypoints" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["finished"] is True and summary["reached_truth"] == 4
    assert 1.8 < summary["max_depth_m"] < 2.3
    assert summary["tracking_rms_m"] < 0.5
    report = (run / "report.md").read_text()
    assert "track.png" in report and "tracking error" in report
    png = (run / "track.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert (run / "truth.npz").stat().st_size > 0
