"""The simulator over a serial HIL link in real time (issue 16, HITL): a link too slow for the message set is
said in the status line (load, queue, drops, OVER-BUDGET and a notice) instead of falling behind silently;
the lean profile fits 460800 baud with nothing dropped; a board's HEARTBEAT is announced.

The real SimulatorLoop and HilServer, in process, on a pty cable (tests/serial_link.py) whose far end a
pymavlink reader holds; about 2.5 s of real time each."""

from __future__ import annotations

import re
import threading
import time

import pytest
from pymavlink import mavutil

from bridge.mavlink.endpoint import parse_server_endpoint
from tests.serial_link import PtySerialLink
from vehicle_sim.faces.px4_hil import HilServer
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop
from vehicles.model import load_vehicle

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration]


def _run(link: PtySerialLink, baud: int, profile: str, sim_s: float = 2.5, heartbeat: bool = False):
    veh = load_vehicle("bluerov2-heavy")
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    core = SimulatorCore(Plant(veh), SensorSuite(cfg, seed=0), len(veh.thrusters))
    hil = HilServer(parse_server_endpoint(link.endpoint("a", baud)), core.n, cfg.pressure, profile=profile)
    lines: list[str] = []
    loop = SimulatorLoop(core, hil=hil, lockstep=False, actuators="mavlink", out=lines.append)
    board = mavutil.mavlink_connection(link.path("b"), baud=baud, source_system=1, source_component=1)
    got: dict[str, int] = {}
    stop = threading.Event()

    def read() -> None:  # the board: reads everything, sends a PX4 HEARTBEAT (HIL mode on) at 1 Hz
        next_hb = 0.0
        while not stop.is_set():
            if heartbeat and time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                board.mav.heartbeat_send(12, 12, 32 | 128, 0, 3)  # SUBMARINE, PX4, HIL + custom mode
            m = board.recv_match(blocking=True, timeout=0.05)
            if m is not None:
                got[m.get_type()] = got.get(m.get_type(), 0) + 1

    th = threading.Thread(target=read, daemon=True)
    th.start()
    try:
        loop.run(duration_s=sim_s)
    finally:
        stop.set()
        th.join(2)
        board.close()
        hil.close()
    return lines, got


def _field(line: str, name: str) -> str:
    return re.search(rf"\b{name}=(\S+)", line).group(1)


def test_a_too_slow_link_says_so_in_the_status_line(tmp_path):
    with PtySerialLink(tmp_path, 115200) as link:  # the full set is ~25 kB/s; 115200 baud carries 11.5
        lines, got = _run(link, 115200, "full")
    status = [ln for ln in lines if ln.startswith("status")]
    last = status[-1]
    assert "link=OVER-BUDGET" in last and float(_field(last, "link_load")) > 1.8
    assert int(_field(last, "link_dropped")) > 10_000
    notice = [ln for ln in lines if "over its byte budget" in ln]
    assert len(notice) == 1 and "11.5 kB/s" in notice[0], lines
    assert got.get("HIL_SENSOR", 0) > 100  # what fits still arrives, whole


def test_lean_profile_fits_460800_with_nothing_dropped_and_a_board_is_announced(tmp_path):
    with PtySerialLink(tmp_path, 460800, drop=0.0) as link:
        lines, got = _run(link, 460800, "lean", heartbeat=True)
    last = [ln for ln in lines if ln.startswith("status")][-1]
    assert "OVER-BUDGET" not in last and int(_field(last, "link_dropped")) == 0
    assert 0.3 < float(_field(last, "link_load")) < 0.6  # ~20 kB/s of 46 kB/s
    assert "HIL_STATE_QUATERNION" not in got and "SCALED_PRESSURE" not in got
    assert got["HIL_SENSOR"] > 0.8 * 250 * 2.5  # real time, 250 Hz, nearly all of it read
    seen = [ln for ln in lines if "board on serial:" in ln]
    assert len(seen) == 1 and "autopilot MAV_AUTOPILOT_PX4 type MAV_TYPE_SUBMARINE HIL mode on" in seen[0]
