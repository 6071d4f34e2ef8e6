"""MAVLink 2 signing on the GCS face (autopilot.gcs.signing) with a pymavlink client over loopback UDP
(ephemeral ports only): signed / unsigned / wrong key / replay / SETUP_SIGNING / key files."""

from __future__ import annotations

import base64
import hashlib
import os
import socket
import stat
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.server import GcsConfig, GcsServer
from autopilot.gcs.signing import (
    Signing,
    SigningKeyError,
    VerifyingParser,
    load_key_file,
    now_timestamp,
    parse_key_text,
    passphrase_to_key,
    save_key_file,
)
from autopilot.types import ParamSpec

KEY = bytes(range(32))
OTHER = bytes(range(100, 132))


class Client:
    """A GCS (sysid 255) on an ephemeral UDP port; signs with `key` when given."""

    def __init__(self, key: bytes | None = None, link_id: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.WIRE_PROTOCOL_VERSION = "2.0"
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            self.set_key(key, link_id)
        self.server_addr: tuple[str, int] | None = None
        self.sent: list[bytes] = []

    def set_key(self, key: bytes, link_id: int = 1) -> None:
        for m in (self.mav, self.rx):
            m.signing.secret_key = key
            m.signing.timestamp = now_timestamp()
            m.signing.link_id = link_id
        self.mav.signing.sign_outgoing = True
        self.rx.signing.allow_unsigned_callback = lambda _mav, _mid: True  # still see unsigned replies

    def send(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.send_raw(buf)
        return buf

    def send_raw(self, buf: bytes) -> None:
        assert self.server_addr is not None
        self.sent.append(buf)
        self.sock.sendto(buf, self.server_addr)

    def drain(self) -> list:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return out
            self.server_addr = addr
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    out.append(m)

    def close(self) -> None:
        self.sock.close()


def pump(server: GcsServer, client: Client, duration: float = 0.25) -> list:
    """Run the server loop for `duration` s, collecting what the client receives."""
    got = []
    end = time.monotonic() + duration
    while time.monotonic() < end:
        server.poll(time.monotonic())
        got += client.drain()
        time.sleep(0.002)
    return got


def of_type(msgs, t):
    return [m for m in msgs if m.get_type() == t]


@pytest.fixture
def face(tmp_path):
    """A GcsServer with KEY in a key file, and a connected pymavlink client that knows KEY."""
    kf = tmp_path / "key"
    kf.write_text(KEY.hex())
    client = Client(KEY)
    server = GcsServer(
        GcsConfig(
            endpoints=[f"udpout:127.0.0.1:{client.port}"],
            param_file=tmp_path / "params.json",
            signing_key_file=kf,
            rates_hz={"HEARTBEAT": 20.0},
        )
    )
    server.params.add(ParamSpec("SIG_TEST", 1.0, 0.0, 10.0))
    pump(server, client, 0.15)
    assert client.server_addr is not None, "no telemetry reached the client"
    yield server, client
    server.close()
    client.close()


def arm_cmd():
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


# --- key files ---------------------------------------------------------------------------------------
def test_key_formats():
    assert parse_key_text(KEY.hex().encode() + b"\n") == KEY
    assert parse_key_text(KEY.hex().upper().encode()) == KEY
    assert parse_key_text(base64.b64encode(KEY) + b"\n") == KEY
    assert parse_key_text(bytes([0xFF]) + KEY[1:]) == bytes([0xFF]) + KEY[1:]  # raw binary
    assert parse_key_text(b"correct horse\n") == hashlib.sha256(b"correct horse").digest()
    assert passphrase_to_key("abc") == hashlib.sha256(b"abc").digest()
    with pytest.raises(SigningKeyError):
        parse_key_text(b"  \n")
    with pytest.raises(SigningKeyError):
        passphrase_to_key("caf\u00e9")


def test_key_file_atomic_and_private(tmp_path):
    p = tmp_path / "sub" / "key"
    save_key_file(p, KEY)
    assert load_key_file(p) == KEY
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    save_key_file(p, OTHER)
    assert load_key_file(p) == OTHER
    assert [f.name for f in p.parent.iterdir()] == ["key"]  # no temporary left behind
    save_key_file(p, None)
    assert not p.exists()
    with pytest.raises(SigningKeyError, match="key file"):
        load_key_file(p)


def test_missing_key_file_is_a_clear_error(tmp_path):
    with pytest.raises(SigningKeyError, match="signing key file"):
        GcsServer(GcsConfig(endpoints=[], signing_key_file=tmp_path / "nope"))


# --- accept / reject ---------------------------------------------------------------------------------
def test_telemetry_is_signed_with_the_key(face):
    server, client = face
    hb = of_type(pump(server, client, 0.2), "HEARTBEAT")
    assert hb and all(m.get_signed() for m in hb)


def test_signed_command_is_acked(face):
    server, client = face
    client.send(arm_cmd())
    acks = of_type(pump(server, client), "COMMAND_ACK")
    assert len(acks) == 1 and acks[0].command == M.MAV_CMD_COMPONENT_ARM_DISARM
    assert server.signing.stats.accepted_signed >= 1


def test_unsigned_writes_are_dropped_without_answer(face):
    server, client = face
    plain = Client()
    plain.server_addr = client.server_addr
    name = server.params.name_at(0)
    before = server.params.get(name)
    plain.send(arm_cmd())
    plain.send(M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, 4, 0, 0, 0, 0, 0))
    plain.send(M.MAVLink_param_set_message(1, 1, name.encode(), before + 1.0, M.MAV_PARAM_TYPE_REAL32))
    plain.send(M.MAVLink_mission_count_message(1, 1, 2, M.MAV_MISSION_TYPE_MISSION))
    plain.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_MISSION))
    plain.send(M.MAVLink_set_mode_message(1, 1, 4))
    got = pump(server, plain)
    got_signed = client.drain()
    for t in ("COMMAND_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "PARAM_VALUE"):
        assert not of_type(got + got_signed, t), t
    assert server.params.get(name) == before
    assert not server.commander.armed
    st = server.signing.stats
    assert st.rejected_unsigned == 6 and st.rejected_bad == 0
    assert st.rejected_by_type["COMMAND_LONG"] == 1 and st.rejected_by_type["PARAM_SET"] == 1
    notices = [m for m in of_type(got, "STATUSTEXT") if "Signing: ignored" in str(m.text)]
    assert len(notices) == 1  # rate-limited: one notice for the burst
    plain.close()


def test_read_only_requests_are_answered_unsigned(face):
    server, client = face
    plain = Client()
    plain.server_addr = client.server_addr
    name = server.params.name_at(0)
    plain.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    plain.send(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_MISSION))
    got = pump(server, plain)
    assert of_type(got, "PARAM_VALUE") and of_type(got, "MISSION_COUNT")
    assert server.signing.stats.accepted_unsigned == 2
    plain.close()


def test_wrong_key_is_rejected(face):
    server, client = face
    bad = Client(OTHER)
    bad.server_addr = client.server_addr
    bad.send(arm_cmd())
    assert not of_type(pump(server, bad), "COMMAND_ACK")
    assert not server.commander.armed
    assert server.signing.stats.rejected_bad == 1
    bad.close()


def test_replay_is_rejected_even_from_another_address(face):
    server, client = face
    buf = client.send(arm_cmd())
    assert len(of_type(pump(server, client), "COMMAND_ACK")) == 1
    client.send_raw(buf)  # same bytes again: same timestamp
    other = Client()
    other.server_addr = client.server_addr
    other.send_raw(buf)  # the captured packet from another port
    assert not of_type(pump(server, client) + other.drain(), "COMMAND_ACK")
    assert server.signing.stats.rejected_bad == 2
    client.send(arm_cmd())  # the genuine client goes on (a fresh timestamp)
    assert len(of_type(pump(server, client), "COMMAND_ACK")) == 1
    other.close()


def test_old_timestamp_new_stream_is_rejected(face):
    server, client = face
    old = Client(KEY, link_id=7)
    old.mav.signing.timestamp = now_timestamp() - 120 * 100_000  # two minutes old
    old.server_addr = client.server_addr
    old.send(arm_cmd())
    assert not of_type(pump(server, old), "COMMAND_ACK")
    assert server.signing.stats.rejected_bad == 1
    old.close()


def test_forged_future_timestamp_does_not_lock_out_the_gcs(face):
    server, client = face
    forger = Client(OTHER, link_id=1)  # same stream (link 1, 255/190) as the real GCS, wrong key
    forger.mav.signing.timestamp = now_timestamp() + 10**12
    forger.server_addr = client.server_addr
    forger.send(arm_cmd())
    pump(server, forger, 0.1)
    client.send(arm_cmd())
    assert len(of_type(pump(server, client), "COMMAND_ACK")) == 1
    forger.close()


def test_verifying_parser_checks_hash_before_timestamp():
    shared = Signing(KEY).state
    p = VerifyingParser(None)
    p.signing = shared
    enc = M.MAVLink(None, srcSystem=255, srcComponent=190)
    enc.signing.secret_key, enc.signing.sign_outgoing = OTHER, True
    enc.signing.timestamp = now_timestamp() + 10**12
    p.parse_buffer(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(enc))
    assert shared.stream_timestamps == {}


# --- SETUP_SIGNING -----------------------------------------------------------------------------------
def setup_msg(key: bytes, ts: int | None = None):
    return M.MAVLink_setup_signing_message(1, 1, list(key), now_timestamp() if ts is None else ts)


def test_setup_signing_first_use_then_only_signed(tmp_path):
    client = Client()
    params = tmp_path / "params.json"
    server = GcsServer(GcsConfig(endpoints=[f"udpout:127.0.0.1:{client.port}"], param_file=params))
    store = tmp_path / "params.json.signing-key"
    try:
        pump(server, client, 0.1)
        assert not server.signing.enabled
        client.send(setup_msg(KEY))  # no key yet: accepted unsigned (trust on first use)
        pump(server, client, 0.1)
        assert server.signing.enabled and load_key_file(store) == KEY
        client.send(setup_msg(OTHER))  # unsigned key change: refused
        pump(server, client, 0.1)
        assert load_key_file(store) == KEY and server.signing.stats.rejected_unsigned >= 1
        client.set_key(KEY)
        client.send(setup_msg(OTHER))  # signed with the current key: accepted
        pump(server, client, 0.1)
        assert load_key_file(store) == OTHER
        client.set_key(OTHER)
        server.commander.armed = True
        client.send(setup_msg(bytes(32), 0))  # removal refused while armed
        pump(server, client, 0.1)
        assert server.signing.enabled
        server.commander.armed = False
        client.send(setup_msg(bytes(32), 0))
        texts = of_type(pump(server, client, 0.1), "STATUSTEXT")
        assert not server.signing.enabled and not store.exists()
        assert any("removed" in str(m.text) for m in texts)
    finally:
        server.close()
        client.close()
    again = GcsServer(GcsConfig(endpoints=[], param_file=params))
    assert not again.signing.enabled
    again.close()


def test_key_from_setup_survives_restart(tmp_path):
    params = tmp_path / "params.json"
    s = Signing.from_store(tmp_path / "params.json.signing-key")
    client = Client()
    server = GcsServer(GcsConfig(endpoints=[f"udpout:127.0.0.1:{client.port}"], param_file=params))
    try:
        pump(server, client, 0.1)
        client.send(setup_msg(KEY))
        pump(server, client, 0.1)
    finally:
        server.close()
        client.close()
    assert not s.enabled
    again = GcsServer(GcsConfig(endpoints=[], param_file=params))
    assert again.signing.enabled and again.signing.state.secret_key == KEY
    again.close()


def test_key_from_key_file_cannot_be_removed_over_the_air(face):
    server, client = face
    client.send(setup_msg(bytes(32), 0))
    texts = of_type(pump(server, client, 0.15), "STATUSTEXT")
    assert server.signing.enabled and any("key file" in str(m.text) for m in texts)
    client.send(setup_msg(OTHER))  # a signed change is allowed and written back to the key file
    pump(server, client, 0.1)
    assert server.signing.state.secret_key == OTHER
    assert load_key_file(server.config.signing_key_file) == OTHER
