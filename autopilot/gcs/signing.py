"""MAVLink 2 message signing on the GCS face: the key, its file, and which messages need a signature.

With a key, every outgoing packet is signed and an incoming message is *authenticated* when its
signature verifies with the key and its timestamp is newer than the last one of its stream
(link_id, sysid, compid). Unauthenticated messages (unsigned, MAVLink 1, wrong key, replayed) are
dropped, except a few read-only requests (`UNSIGNED_OK`), and counted in `SigningStats`.

Choices (PX4 and ArduPilot both drop rejected messages silently in the parser, so a refused command gets
*no* COMMAND_ACK, mission writes no MISSION_ACK, PARAM_SET no PARAM_VALUE — we do the same):
- Read-only requests (parameter and mission *reads*, PING, TIMESYNC, FTP, RADIO_STATUS) are answered
  unsigned: telemetry flows in clear anyway (signing authenticates, it does not encrypt), and a key-less
  monitor (MAVSDK 4.x, a second QGC) can still download parameters and the mission. Everything else —
  commands, SET_MODE, mission writes, PARAM_SET, pilot input, GCS heartbeats, SETUP_SIGNING — needs a
  valid signature. Unsigned GCS heartbeats do not count as "GCS present" (a future failsafe reads them).
- SETUP_SIGNING (secret_key, initial_timestamp) is obeyed only when disarmed and either no key exists yet
  (trust on first use: the first operator on the link sets it) or the message is signed with the current
  key. An all-zero key with timestamp 0 removes the key (again only signed with the current key), except
  a key given by --signing-key-file: the operator's file decides that signing is on (a signed key *change*
  is written back to that file, as hex).
- A key file holds a 32-byte key as 64 hex digits, as base64 (44 chars), as 32 raw bytes, or else a
  passphrase that is hashed with SHA-256 as MAVProxy's ``signing setup PASSPHRASE`` does. A key set by
  SETUP_SIGNING is written back (hex, temporary file + fsync + rename) so it survives a restart.
- Timestamps: units of 10 us since 2015-01-01 00:00 UTC (MAVLink spec). Outgoing ones follow the wall clock
  (never going back); the replay check is pymavlink's (per stream), shared by every peer and endpoint so a
  replay from another address is caught too. The signature is checked *before* the stream timestamp is
  advanced, so a forged packet with a far-future timestamp cannot lock out the real GCS.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import os
import string
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # signing timestamps are in 10 us units
MAVLINK_IFLAG_SIGNED = 0x01

# message types answered without a valid signature while a key is set (read-only requests)
UNSIGNED_OK = frozenset(
    {
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",  # ends a mission *download*; the upload's final ACK is ours
        "PING",
        "TIMESYNC",
        "FILE_TRANSFER_PROTOCOL",  # we only ever answer NAK
        "RADIO_STATUS",  # radios cannot sign (PX4 and ArduPilot accept it unsigned too)
    }
)


class SigningKeyError(ValueError):
    """A key or key file that cannot be used (the message says why)."""


def passphrase_to_key(passphrase: str) -> bytes:
    """32-byte key from a passphrase: SHA-256 of its ASCII bytes (MAVProxy's `signing setup`)."""
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise SigningKeyError("signing passphrase must be ASCII (as MAVProxy hashes it)") from None
    return hashlib.sha256(raw).digest()


def parse_key_text(data: bytes) -> bytes:
    """Key from a key file's bytes: 64 hex digits, base64 of 32 bytes, 32 raw bytes, or a passphrase."""
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        if len(data) == KEY_LEN:
            return bytes(data)
        raise SigningKeyError("signing key file is neither text nor 32 raw bytes") from None
    if not text:
        raise SigningKeyError("signing key file is empty")
    if len(text) == 2 * KEY_LEN and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    if len(text) == 44:
        try:
            key = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError):
            key = b""
        if len(key) == KEY_LEN:
            return key
    return passphrase_to_key(text)


def load_key_file(path: str | Path) -> bytes:
    """Read a key file (see `parse_key_text`). SigningKeyError if missing or unusable."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {path}: {exc.strerror or exc}") from None
    return parse_key_text(data)


def save_key_file(path: str | Path, key: bytes | None) -> None:
    """Write the key as hex atomically (temporary file in the same folder, fsync, rename), mode 0600.
    `key=None` removes the file."""
    path = Path(path)
    if key is None:
        path.unlink(missing_ok=True)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(key.hex() + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def now_timestamp(unix_s: float | None = None) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) of a wall-clock time (default now)."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


class VerifyingParser(mavlink.MAVLink):
    """pymavlink parser that checks the signature before pymavlink's per-stream timestamp check.

    pymavlink records a stream's timestamp before comparing the hash, so one forged packet with a
    far-future timestamp would make every later genuine packet of that stream look like a replay."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None or len(msgbuf) < 13:
            return False
        sig = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(sig, bytes(msgbuf[-6:])):
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)  # the replay check


def is_signed_frame(msg) -> bool:
    """True when the message arrived with a signature block (valid or not)."""
    header = getattr(msg, "_header", None)
    return bool(header is not None and header.incompat_flags & MAVLINK_IFLAG_SIGNED)


@dataclass
class SigningStats:
    accepted_signed: int = 0
    accepted_unsigned: int = 0  # read-only requests let through without a signature
    rejected_unsigned: int = 0  # no signature (or MAVLink 1)
    rejected_bad: int = 0  # signed, but wrong key or replayed/old timestamp
    rejected_by_type: dict[str, int] = field(default_factory=dict)
    setup_accepted: int = 0
    setup_refused: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_unsigned + self.rejected_bad


class Signing:
    """The signing state of one GCS face, shared by the encoder and every peer's parser.

    `state` is pymavlink's MAVLinkSigning (secret_key, timestamp, stream_timestamps, link_id); assign it to
    `parser.signing` / `encoder.signing`. `store` is the file a key from SETUP_SIGNING is saved to."""

    def __init__(self, key: bytes | None = None, store: str | Path | None = None, link_id: int = 0) -> None:
        self.state = mavlink.MAVLinkSigning()
        self.state.link_id = int(link_id) & 0xFF
        self.state.allow_unsigned_callback = lambda _mav, _mid: True  # decode all; `accepts` decides
        self.store = Path(store) if store is not None else None
        self.removable = True  # False when an operator's key file says signing is on
        self.stats = SigningStats()
        self.set_key(key, persist=False)

    @classmethod
    def from_key_file(cls, path: str | Path, store: str | Path | None = None) -> Signing:
        """Key from `path` (must exist); keys set later by SETUP_SIGNING are saved to `store` or `path`."""
        s = cls(load_key_file(path), store=store if store is not None else path)
        s.removable = False
        return s

    @classmethod
    def from_store(cls, store: str | Path) -> Signing:
        """Key from `store` if the file exists (else no key yet); SETUP_SIGNING saves there."""
        p = Path(store)
        return cls(load_key_file(p) if p.exists() else None, store=p)

    @property
    def enabled(self) -> bool:
        return self.state.secret_key is not None

    def set_key(self, key: bytes | None, persist: bool = True, initial_timestamp: int = 0) -> None:
        """Install (or with None remove) the key; forget stream timestamps; optionally save it."""
        if key is not None:
            key = bytes(key)
            if len(key) != KEY_LEN:
                raise SigningKeyError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
        if persist and self.store is not None:
            save_key_file(self.store, key)  # first: a key we could not save is not installed
        self.state.secret_key = key
        self.state.sign_outgoing = key is not None
        self.state.stream_timestamps = {}
        self.state.timestamp = max(self.state.timestamp, now_timestamp(), int(initial_timestamp))

    def refresh_clock(self) -> None:
        """Keep the outgoing timestamp at least the wall clock (receivers reject streams > 1 min old)."""
        if self.state.sign_outgoing:
            self.state.timestamp = max(self.state.timestamp, now_timestamp())

    def accepts(self, msg) -> bool:
        """Whether the server may act on `msg` (decoded by a parser sharing `state`); counts the verdict."""
        if not self.enabled:
            return True
        if msg.get_signed():
            self.stats.accepted_signed += 1
            return True
        t = msg.get_type()
        if t in UNSIGNED_OK:
            self.stats.accepted_unsigned += 1
            return True
        if is_signed_frame(msg):
            self.stats.rejected_bad += 1
        else:
            self.stats.rejected_unsigned += 1
        self.stats.rejected_by_type[t] = self.stats.rejected_by_type.get(t, 0) + 1
        return False

    def handle_setup(self, msg, armed: bool) -> tuple[bool, str]:
        """Apply a SETUP_SIGNING (already addressed to us). Returns (applied, STATUSTEXT for the GCS)."""
        ok, text = self._setup(msg, armed)
        if ok:
            self.stats.setup_accepted += 1
        else:
            self.stats.setup_refused += 1
        return ok, text

    def _setup(self, msg, armed: bool) -> tuple[bool, str]:
        if armed:
            return False, "Signing: refused while armed"
        if self.enabled and not msg.get_signed():
            return False, "Signing: key change must be signed with the current key"
        key = bytes(msg.secret_key)
        if len(key) != KEY_LEN:
            return False, "Signing: key must be 32 bytes"
        remove = not any(key) and int(msg.initial_timestamp) == 0
        if remove and not self.enabled:
            return False, "Signing: no key to remove"
        if remove and not self.removable:
            return False, "Signing: key comes from a key file; remove it there"
        try:
            self.set_key(None if remove else key, initial_timestamp=int(msg.initial_timestamp))
        except OSError as exc:
            return False, f"Signing: key store failed: {exc.strerror or exc}"
        return True, "Signing: key removed" if remove else "Signing: key set"
