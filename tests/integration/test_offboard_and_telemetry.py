"""Issue 5 on the whole stack (vehicle_sim + the real autopilot, MAVLink HIL link + mcast CAN), read and
driven by a raw pymavlink GCS:

- each adaptive controller's adaptive state arrives as NAMED_VALUE_FLOAT (names <= 10 chars) and moves once
  the controller runs (lockstep, armed in POSCTL = position hold);
- OFFBOARD set-points (SET_POSITION_TARGET_LOCAL_NED on arrival, the MAVSDK/QGC way) steer the vehicle,
  malformed ones (NaN, a body frame) are ignored and counted, and when the stream stops the autopilot falls
  back to HOLD with a STATUSTEXT (real time: the set-point timeout is wall time there).
"""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import PX4_AUTO_SUB, PX4_MAIN, px4_custom_mode
from hil.run.stack import Stack, StackConfig
from tests.integration.clients import StatusTexts

pytestmark = [pytest.mark.integration, pytest.mark.can]

FORCE = 21196
FINE_NAV_AUV = str(
    Path(__file__).resolve().parents[2] / "hil" / "scenarios" / "vehicles" / "auv-6dof-fine-nav.toml"
)


class Gcs:
    """pymavlink GCS listening where the autopilot sends (udpout of the autopilot -> our udpin)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
        self.nvf: dict[str, list[float]] = {}
        self.texts = StatusTexts()
        self.last: dict[str, object] = {}

    def recv(self, timeout: float = 0.1):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return None
        t = m.get_type()
        self.last[t] = m
        if t == "NAMED_VALUE_FLOAT":
            name = m.name if isinstance(m.name, str) else m.name.decode()
            self.nvf.setdefault(name.rstrip("\x00"), []).append(float(m.value))
        elif t == "STATUSTEXT":  # MAVLink 2 chunks (id != 0) reassembled
            self.texts.add(m)
        return m

    def wait(self, mtype: str, timeout: float = 20.0, cond=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv()
            if m is not None and m.get_type() == mtype and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} within {timeout} s")

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", cond=lambda m: m.command == cmd).result

    def param_set(self, name: str, value: float) -> float:
        self.conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        return self.wait("PARAM_VALUE", cond=lambda m: m.param_id == name).param_value


@pytest.fixture
def stack_and_gcs(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    made: list[tuple[Stack, Gcs]] = []

    def make(vehicle: str, controller: str, lockstep: bool = True, rate_hz: float = 50.0, params=None):
        (port,) = free_udp_ports(1)
        if params:
            (tmp_path / "params.json").write_text(json.dumps(params))
        cfg = StackConfig(
            vehicle=vehicle,
            controller=controller,
            hil_port=free_tcp_port,
            gcs_ports=[port],
            bus=mcast_bus,
            lockstep=lockstep,
            rate_hz=rate_hz,
            param_file=str(tmp_path / "params.json"),
            status_every=0.5,
        )
        gcs = Gcs(port)
        s = Stack(cfg)
        made.append((s, gcs))
        s.start(timeout=90.0)
        gcs.wait("HEARTBEAT", 30.0, cond=lambda m: m.get_srcSystem() == 1)
        return s, gcs

    yield make
    for s, g in made:
        s.stop()
        g.conn.close()


ADAPTIVE = [
    # controller, vehicle, loop rate, the adaptive states (must be there), one that must move once running
    ("dtac", "seed-uuv", 50.0, [f"U{i}norm" for i in range(1, 16)] + ["Unorm", "dt_fbrate"], "dt_fbrate"),
    ("l1", "ac-rov", 50.0, ["theta0", "sigma0", "omega0", "theta1", "sigma1", "omega1"], "sigma0"),
    ("ansf", "ac-rov", 50.0, ["an_M0", "an_D0", "an_G0", "an_M1", "an_D1", "an_G1"], "an_G0"),
    ("backstepping", FINE_NAV_AUV, 100.0, ["bs_dx", "bs_dy", "bs_dz", "bs_dn", "bs_dnorm"], "bs_dnorm"),
    ("pid_dob", FINE_NAV_AUV, 100.0, ["pd_dx", "pd_dy", "pd_dz", "pd_dn", "pd_dnorm"], "pd_dnorm"),
]


@pytest.mark.parametrize("controller,vehicle,rate,names,moving", ADAPTIVE, ids=[a[0] for a in ADAPTIVE])
def test_adaptive_state_as_named_value_float(stack_and_gcs, controller, vehicle, rate, names, moving):
    """Every listed adaptive state arrives as a finite NAMED_VALUE_FLOAT; after arming in position hold the
    `moving` one changes (the estimates start at zero or at their initial values)."""
    _s, gcs = stack_and_gcs(vehicle, controller, rate_hz=rate)
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not all(n in gcs.nvf for n in names):
        gcs.recv()
    missing = [n for n in names if n not in gcs.nvf]
    assert not missing, f"no NAMED_VALUE_FLOAT for {missing}; got {sorted(gcs.nvf)}"
    assert all(len(n) <= 10 for n in gcs.nvf)
    before = gcs.nvf[moving][-1]
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE) == M.MAV_RESULT_ACCEPTED
    posctl = PX4_MAIN["POSCTL"]
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, posctl) == 0
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and abs(gcs.nvf[moving][-1] - before) < 1e-6:
        gcs.recv()
    assert abs(gcs.nvf[moving][-1] - before) >= 1e-6, f"{moving} stayed at {before}"
    assert all(math.isfinite(gcs.nvf[n][-1]) for n in names)


def test_projection_announced_as_statustext(stack_and_gcs):
    """dtac at h = 0.1 s (the real root (46) is used, the U_i adapt) with a tiny projection radius: the
    GCS gets a STATUSTEXT WARNING naming the U_i held at DT_UMAX, and the U_i norms stay within it."""
    _s, gcs = stack_and_gcs("seed-uuv", "dtac", params={"DT_H": 0.1, "DT_UMAX": 1e-4})
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE) == M.MAV_RESULT_ACCEPTED
    posctl = PX4_MAIN["POSCTL"]
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, posctl) == 0
    m = gcs.wait("STATUSTEXT", 60.0, cond=lambda m: "projection bound" in m.text)
    assert m.severity == M.MAV_SEVERITY_WARNING
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not any("DT_UMAX=0.0001" in t for t in gcs.texts):
        gcs.recv()
    assert any(
        t.startswith("dtac: U_") and t.endswith("held at projection bound DT_UMAX=0.0001") for t in gcs.texts
    )
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        gcs.recv()
    norms = [gcs.nvf[f"U{i}norm"][-1] for i in range(1, 16)]
    assert max(norms) > 0 and all(n <= 1e-4 * (1 + 1e-5) for n in norms)


def _setpoint(gcs: Gcs, x: float, y: float, z: float, yaw: float, frame: int = M.MAV_FRAME_LOCAL_NED) -> None:
    mask = 0b100111111000  # position and yaw (velocity, acceleration, yaw rate ignored)
    gcs.conn.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)


def test_offboard_setpoints_malformed_and_loss(stack_and_gcs):
    """bluerov2-heavy in real time: 3 malformed set-points (NaN, inf yaw, MAV_FRAME_BODY_NED) are counted and
    ignored; OFFBOARD with a stream of (1.5, 0, 1.2 m deep) brings the vehicle there (within 0.25 m); when the
    stream stops, after OFB_TIMEOUT the autopilot is in HOLD (AUTO.LOITER) with a STATUSTEXT saying so."""
    s, gcs = stack_and_gcs("bluerov2-heavy", "pid", lockstep=False)
    assert gcs.param_set("OFB_TIMEOUT", 2.0) == pytest.approx(2.0)
    _setpoint(gcs, math.nan, 0.0, 1.0, 0.0)
    _setpoint(gcs, 0.0, 0.0, 1.0, math.inf)
    _setpoint(gcs, 1.0, 0.0, 1.0, 0.0, frame=M.MAV_FRAME_BODY_NED)
    target = (1.5, 0.0, 1.2)
    for _ in range(5):
        _setpoint(gcs, *target, 0.0)
        gcs.recv(0.05)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE) == M.MAV_RESULT_ACCEPTED
    offboard = PX4_MAIN["OFFBOARD"]
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, offboard) == 0
    deadline, last_sp, reached = time.monotonic() + 60.0, 0.0, False
    while time.monotonic() < deadline and not reached:
        if time.monotonic() - last_sp > 0.1:  # 10 Hz stream
            _setpoint(gcs, *target, 0.0)
            last_sp = time.monotonic()
        m = gcs.recv(0.05)
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            reached = math.dist((m.x, m.y, m.z), target) < 0.25
    assert reached, f"not at {target}: {gcs.last.get('LOCAL_POSITION_NED')}"
    hb = gcs.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
    assert hb.custom_mode == px4_custom_mode(offboard)
    # stop streaming: HOLD within the timeout (+ margin for a loaded machine)
    loiter = px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"])
    gcs.wait("HEARTBEAT", 20.0, cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode == loiter)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not any("set-points lost" in t for t in gcs.texts):
        gcs.recv()
    assert any("offboard set-points lost" in t for t in gcs.texts), gcs.texts
    s.stop()
    found = re.findall(r"autopilot: offboard (\{.*\})", s.autopilot.output())
    counters = json.loads(found[-1])
    assert counters["bad_value"] == 2 and counters["bad_frame"] == 1 and counters["lost"] == 1
