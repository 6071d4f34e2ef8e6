"""Issue 9, MAVLink 2 signing on the real autopilot (hil.run.stack.Stack: vehicle_sim + autopilot processes on
free loopback ports and a private mcast bus): a pymavlink GCS (signed, unsigned, wrong key, replay),
MAVProxy's signing module (`signing setup` over an unsigned link, `signing key` against a key file), and
MAVSDK 4.x without a key (sees telemetry, refused on writes)."""

from __future__ import annotations

import asyncio
import hashlib
import os
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from hil.run.stack import Stack, StackConfig
from tests.integration.clients import MavProxy, PymavlinkGcs, first_helper, mavsdk_autopilot

pytestmark = [pytest.mark.integration, pytest.mark.can]

KEY = bytes(range(7, 39))
OTHER = bytes(32 * [0x5A])
PASSPHRASE = "hil-stack-rehearsal-key"  # one word: MAVProxy takes the first argument
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture
def make_stack(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    """make_stack(key_file=None) -> (Stack, ports): ports 'out' (the autopilot's udpout target) and 'in'
    (its udpin port)."""
    stacks: list[Stack] = []

    def make(key_file: Path | None = None) -> tuple[Stack, dict]:
        out_port, in_port = free_udp_ports(2)
        extra = ["--gcs", f"udpin:127.0.0.1:{in_port}"]
        if key_file is not None:
            extra += ["--signing-key-file", str(key_file)]
        cfg = StackConfig(
            hil_port=free_tcp_port,
            gcs_ports=[out_port],
            bus=mcast_bus,
            lockstep=True,
            param_file=str(tmp_path / "params.json"),
            autopilot_args=extra,
        )
        s = Stack(cfg)
        stacks.append(s)
        s.start()
        return s, {"out": out_port, "in": in_port, "tmp": tmp_path}

    yield make
    for s in stacks:
        s.stop()


class Gcs(PymavlinkGcs):
    """A pymavlink GCS (sysid 255) on the autopilot's udpin port, optionally signing with `key`."""

    def __init__(self, port: int, key: bytes | None = None, link_id: int = 1) -> None:
        # MAVLink 2 from the start: mavutil's 1 -> 2 auto-switch builds a new parser and drops the key
        os.environ["MAVLINK20"] = "1"
        super().__init__(port)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=link_id)

    def send(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.conn.write(buf)
        return buf

    def wait(self, mtype, timeout: float = 5.0, cond=None):
        """The first `mtype` message (or None at the timeout); sends a GCS heartbeat every 0.5 s."""
        deadline, last_hb = time.monotonic() + timeout, 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - last_hb > 0.5:
                self.send_heartbeat()
                last_hb = time.monotonic()
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=0.1)
            if m is not None and (cond is None or cond(m)):
                return m
        return None

    def armed(self) -> bool:
        """Armed flag of the next autopilot heartbeat (older ones still queued are skipped)."""
        while self.conn.recv_match(blocking=False) is not None:
            pass
        hb = self.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.type == M.MAV_TYPE_SUBMARINE)
        assert hb is not None, "no autopilot heartbeat"
        return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def arm_msg(self, arm: bool):
        return M.MAVLink_command_long_message(1, 1, ARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0)

    def ack(self, timeout: float = 2.0):
        return self.wait("COMMAND_ACK", timeout, cond=lambda m: m.command == ARM)

    def wait_armable(self, timeout: float = 20.0) -> None:
        bit = M.MAV_SYS_STATUS_PREARM_CHECK
        m = self.wait("SYS_STATUS", timeout, cond=lambda m: m.onboard_control_sensors_health & bit)
        assert m is not None, "the autopilot never became armable"


def test_pymavlink_signed_unsigned_wrong_key_replay(make_stack, tmp_path):
    kf = tmp_path / "key.hex"
    kf.write_text(KEY.hex() + "\n")
    _, ports = make_stack(kf)
    plain, good, bad = Gcs(ports["in"]), Gcs(ports["in"], KEY, 1), Gcs(ports["in"], OTHER, 2)
    try:
        hb = plain.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        assert hb is not None and hb.get_signed() is False  # keyless pymavlink cannot verify, still reads
        assert good.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.get_signed()) is not None
        good.wait_armable()
        # read-only requests are answered unsigned
        plain.mav.param_request_read_send(1, 1, b"CTRL_TYPE", -1)
        assert plain.wait("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "CTRL_TYPE") is not None
        # unsigned and wrongly signed writes: no answer, nothing changes
        plain.send(plain.arm_msg(True))
        bad.send(bad.arm_msg(True))
        plain.mav.param_set_send(1, 1, b"CTRL_TYPE", 3.0, M.MAV_PARAM_TYPE_REAL32)
        plain.mav.mission_count_send(1, 1, 1, M.MAV_MISSION_TYPE_MISSION)
        assert plain.ack() is None and bad.ack(0.5) is None
        assert plain.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 1.0) is None
        assert not good.armed()
        # signed: accepted
        arm_bytes = good.send(good.arm_msg(True))
        ack = good.ack()
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert good.armed()
        good.send(good.arm_msg(False))
        assert good.ack() is not None and not good.armed()
        # replay of the captured signed ARM, from the same socket and from another one: ignored
        good.conn.write(arm_bytes)
        plain.conn.write(arm_bytes)
        assert good.ack(1.5) is None and plain.ack(0.5) is None
        assert not good.armed()
        good.mav.param_request_read_send(1, 1, b"CTRL_TYPE", -1)
        m = good.wait("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "CTRL_TYPE")
        assert m is not None and m.param_value != 3.0  # the unsigned PARAM_SET did not land
    finally:
        for g in (plain, good, bad):
            g.close()


MAVPROXY_MODULES = "signing,arm,cmdlong,mode"  # MAVProxy --default-modules (with signing)


@pytest.mark.slow  # MAVProxy and the stack started twice: ~20 s
def test_mavproxy_signing_setup_then_key_survives_restart(make_stack):
    """`signing setup PASS` over the unsigned link sets the key (trust on first use, saved next to the
    parameter file); MAVProxy then arms signed while an unsigned pymavlink GCS is refused."""
    s, ports = make_stack()
    store = Path(ports["tmp"]) / "params.json.signing-key"
    mp = MavProxy(ports["out"], str(ports["tmp"]), MAVPROXY_MODULES)
    plain = Gcs(ports["in"])
    try:
        mp.expect(r"Detected vehicle 1:1", 20)
        plain.wait_armable()
        n = mp.send(f"signing setup {PASSPHRASE}")
        mp.expect(r"Signing: key set", 5, n)
        assert store.read_text().strip() == hashlib.sha256(PASSPHRASE.encode()).hexdigest()
        plain.send(plain.arm_msg(True))
        assert plain.ack() is None and not plain.armed()
        n = mp.send("arm throttle")
        mp.expect(r"\bARMED\b", 10, n)
        assert plain.armed()
        n = mp.send("disarm")
        mp.expect(r"DISARMED", 10, n)
    finally:
        plain.close()
        mp.stop()
    s.stop()
    # the key came back from the store: the restarted autopilot still refuses unsigned writes
    _, ports2 = make_stack()
    plain = Gcs(ports2["in"])
    try:
        plain.wait_armable()
        plain.send(plain.arm_msg(True))
        assert plain.ack() is None and not plain.armed()
        good = Gcs(ports2["in"], hashlib.sha256(PASSPHRASE.encode()).digest())
        good.send(good.arm_msg(True))
        ack = good.ack()
        good.close()
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        plain.close()


def test_mavproxy_signing_key_against_key_file(make_stack, tmp_path):
    """Passphrase key file: MAVProxy without the key cannot arm; after `signing key PASS` it can."""
    kf = tmp_path / "passphrase.txt"
    kf.write_text(PASSPHRASE + "\n")
    _, ports = make_stack(kf)
    mp = MavProxy(ports["out"], str(tmp_path), MAVPROXY_MODULES)
    probe = Gcs(ports["in"])
    try:
        mp.expect(r"Detected vehicle 1:1", 20)
        probe.wait_armable()
        n = mp.send("arm throttle")
        assert mp.find(r"\bARMED\b", 3, n) is None and not probe.armed()
        n = mp.send(f"signing key {PASSPHRASE}")
        n = mp.send("arm throttle")
        mp.expect(r"\bARMED\b", 10, n)
        assert probe.armed()
    finally:
        probe.close()
        mp.stop()


_first = first_helper(15.0)


async def _mavsdk_without_key(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=20.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)

        out["position"] = await _first(tel.subscribe_position())
        out["armed0"] = await _first(tel.subscribe_armed())
        try:
            await act.arm()
            out["arm"] = "ok"
        except ActionError as exc:
            out["arm"] = f"refused: {exc}"
        item = MissionItem(
            latitude_deg=out["position"].latitude_deg, longitude_deg=out["position"].longitude_deg
        )
        try:
            await mis.upload_mission(MissionPlan([item]))
            out["upload"] = "ok"
        except MissionError as exc:
            out["upload"] = f"refused: {exc}"
        out["armed1"] = await _first(tel.subscribe_armed())
    return out


def test_mavsdk_without_key_sees_telemetry_and_is_refused(make_stack, tmp_path):
    kf = tmp_path / "key.b64"
    import base64

    kf.write_text(base64.b64encode(KEY).decode())
    _, ports = make_stack(kf)
    out = asyncio.run(_mavsdk_without_key(ports["out"]))
    print(f"MAVSDK without key: arm {out['arm']}; upload {out['upload']}")
    assert abs(out["position"].latitude_deg) > 1.0  # real telemetry (the default origin is at 63 N)
    assert out["arm"].startswith("refused") and out["upload"].startswith("refused")
    assert out["armed0"] is False and out["armed1"] is False
