"""The general path of json_physics, in plain Python: the reference its compiled frame is proven against.

json_physics answers every servo packet through one compiled function (vehicle_sim.json_physics.frame._frame,
served by FastJsonServer). This module keeps the same rules written out one by one, as the product ran
them before the compiled path became the only one: decode the packet (``decode_servo``), check the mapped
pwm (``pwm_check``), classify its frame_count (``FrameTracker``), turn pwm into commands
(``pwm_commands``), let fresh CAN commands override them (``CommandMux``), step the plant and report its
state (``GeneralPhysics``), all driven per datagram by ``GeneralJsonServer.handle``. The tests feed both the
same datagrams (and the same CAN bus traffic) and require the same bytes out.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vehicle_sim.faces.ardupilot_json import (
    BAD_REASONS,
    MAGIC_16,
    MAGIC_32,
    PWM_VALID_US,
    JsonServer,
    PwmMapping,
    encode_state,
)
from vehicle_sim.json_physics.server import PlantPhysics

_HEADER = struct.Struct("<HHI")
_CHANNELS = {MAGIC_16: 16, MAGIC_32: 32}
PACKET_LEN = {m: _HEADER.size + 2 * n for m, n in _CHANNELS.items()}  # 40 and 72 bytes


class PacketError(ValueError):
    """A servo packet that must be ignored; ``reason`` is one of BAD_REASONS."""

    def __init__(self, reason: str, message: str) -> None:
        assert reason in BAD_REASONS
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class ServoPacket:
    """One SITL output frame: frame_rate (Hz), frame_count, pwm (us, 16 or 32 channels, channel 1 first)."""

    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]

    @property
    def dt_s(self) -> float:
        return 1.0 / self.frame_rate


def decode_servo(data: bytes) -> ServoPacket:
    """Parse a servo packet. Raises PacketError(reason) for short / wrong magic / wrong length / rate 0."""
    if len(data) < _HEADER.size:
        raise PacketError("short", f"servo packet of {len(data)} bytes, need >= {_HEADER.size}")
    magic, rate, count = _HEADER.unpack_from(data)
    n = _CHANNELS.get(magic)
    if n is None:
        raise PacketError("magic", f"servo packet magic {magic}, expected {MAGIC_16} or {MAGIC_32}")
    if len(data) != PACKET_LEN[magic]:
        raise PacketError(
            "length", f"servo packet of {len(data)} bytes, magic {magic} needs {PACKET_LEN[magic]}"
        )
    if rate == 0:
        raise PacketError("frame_rate", "servo packet with frame_rate 0")
    pwm = struct.unpack_from(f"<{n}H", data, _HEADER.size)
    return ServoPacket(int(rate), int(count), tuple(int(p) for p in pwm))


def pwm_check(mp: PwmMapping, pwm: Sequence[int]) -> None:
    """Raise PacketError('pwm') if a mapped channel is absent or outside PWM_VALID_US (0 is allowed)."""
    if len(pwm) <= int(mp.channels.max(initial=-1)):
        raise PacketError(
            "pwm", f"packet has {len(pwm)} channels, the motor map needs {mp.channels.max() + 1}"
        )
    lo, hi = PWM_VALID_US
    for ch in mp.channels:
        p = pwm[ch]
        if p != 0 and not lo <= p <= hi:
            raise PacketError("pwm", f"servo {ch + 1}: pwm {p} us outside {lo}..{hi}")


def pwm_commands(mp: PwmMapping, pwm: Sequence[int]) -> np.ndarray:
    """Normalised commands (n_thrusters,) for a checked packet's pwm; counts a frame with no pulse."""
    p = np.asarray(pwm, dtype=float)[mp.channels]
    c = np.clip((p - mp.neutral_us) / mp.range_us, -1.0, 1.0) * mp.directions
    zero = p == 0
    if zero.any():
        mp.no_pulse += 1
        c[zero] = 0.0
    out = np.zeros(mp.n_thrusters)
    out[mp.thrusters] = c
    return out


class FrameTracker:
    """Classifies frame_counts (pure): 'new', 'repeat' or 'restart' (count went back); counts lost frames."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.lost_frames = 0

    def classify(self, frame_count: int) -> str:
        last = self.last
        self.last = frame_count
        if last is None:
            return "new"
        if frame_count == last:
            return "repeat"
        if frame_count < last:
            return "restart"
        self.lost_frames += frame_count - last - 1
        return "new"


class CommandMux:
    """Per-thruster command source: thrusters in ``can_thrusters`` follow the CAN ESC commands while those
    are fresh (a new RawCommand within ``timeout_s`` of sim time), else, like all others, the JSON pwm."""

    def __init__(self, n: int, can_thrusters: Sequence[int] = (), timeout_s: float = 0.5) -> None:
        self.n = int(n)
        self.can_thrusters = tuple(int(i) for i in can_thrusters)
        if any(not 0 <= i < self.n for i in self.can_thrusters) or len(set(self.can_thrusters)) != len(
            self.can_thrusters
        ):
            raise ValueError(
                f"CAN thruster indices must be unique in 0..{self.n - 1}, got {self.can_thrusters}"
            )
        self.timeout_s = float(timeout_s)
        self._count = 0
        self._t_can = -math.inf
        self.source = ["pwm"] * self.n

    def can_count(self, count: int, t: float) -> None:
        """The ESC bank's RawCommand count at sim time t (s); a change marks CAN fresh."""
        if count != self._count:
            self._count, self._t_can = count, t

    def reset(self) -> None:
        self._t_can = -math.inf
        self.source = ["pwm"] * self.n

    def select(self, pwm_cmds: np.ndarray, can_cmds: np.ndarray | None, t: float) -> np.ndarray:
        c = np.asarray(pwm_cmds, dtype=float).copy()
        self.source = ["pwm"] * self.n
        if can_cmds is not None and self.can_thrusters and t - self._t_can <= self.timeout_s:
            for k, i in enumerate(self.can_thrusters):
                c[i] = float(can_cmds[k])
                self.source[i] = "can"
        return np.clip(np.where(np.isfinite(c), c, 0.0), -1.0, 1.0)


class GeneralPhysics(PlantPhysics):
    """PlantPhysics with the per-frame step in Python: poll the ESC bank, mux, whole substeps, telemetry,
    truth-log row."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.mux = CommandMux(len(self.vehicle.thrusters), self.can_thrusters, self.can_timeout_s)

    def reset(self) -> None:
        super().reset()
        self.mux.reset()

    def step(self, pwm: Sequence[int], dt_s: float) -> None:
        """Apply the frame's pwm (and fresh CAN commands); integrate dt_s (whole substeps, at least 1)."""
        if self._rate_pending:
            self.prepare_rate(dt_s)
        t = self.plant.t
        can = None
        if self.esc is not None:
            self.esc.poll(t)
            self.mux.can_count(self.esc.raw_command_count, t)
            can = self.esc.commands()
        c = self.mux.select(pwm_commands(self.mapping, pwm), can, t)
        self.can_frames += "can" in self.mux.source
        self.plant.set_thruster_commands(c)
        self.t_frame += dt_s
        n = round((self.t_frame - self.plant.t) * self.plant.physics_rate_hz)
        if n > 0:
            self.plant.advance(n / self.plant.physics_rate_hz)
        if self.esc is not None:
            self.telemetry(self.plant.thruster_forces(), self.plant.thruster_states(), c)
        if self.truth is not None and self.t_frame >= self._next_truth - 1e-9:
            self._next_truth = self.t_frame + self.truth_every_s
            p = self.plant
            self.truth.append(self.t_frame, p.eta(), p.nu(), p.thruster_forces())


class GeneralJsonServer(JsonServer):
    """JsonServer answering each datagram in Python (``handle``) over a GeneralPhysics (or any object with
    reset / step / state)."""

    def __init__(self, physics, host: str = "127.0.0.1", port: int = 0, check=None, max_dt_s: float = 0.1):
        super().__init__(physics, host, port, max_dt_s=max_dt_s)
        self.check = check
        self.tracker = FrameTracker()

    def _handle_into(self, nbytes: int, addr) -> int:
        return self.handle(bytes(self._buf[:nbytes]), addr)

    def serve(self, max_datagrams: int = 1000) -> int:
        """Handle datagrams as they come (one blocking receive each) until max_datagrams were handled or
        none came for RECV_TIMEOUT_S; returns how many frames it stepped."""
        stepped = 0
        recv, buf, handle = self.sock.recvfrom_into, self._buf, self._handle_into
        for _ in range(max_datagrams):
            try:
                n, addr = recv(buf)
            except (BlockingIOError, InterruptedError):  # SO_RCVTIMEO passed (or a signal: the loop checks)
                break
            except OSError:  # e.g. ICMP port unreachable reported on a UDP socket: keep serving
                continue
            stepped += handle(n, addr)
        return stepped

    def handle(self, data: bytes, addr) -> int:
        """One datagram; returns 1 if it stepped the physics."""
        try:
            pkt = decode_servo(data)
            if self.check is not None:
                self.check(pkt.pwm)
        except PacketError as e:
            self.counters[f"bad_{e.reason}"] += 1
            return 0
        kind = self.tracker.classify(pkt.frame_count)
        self.lost_frames, self.last_count = self.tracker.lost_frames, self.tracker.last
        self.peer = addr
        if kind == "repeat" and self._last_reply is not None:
            self.counters["repeats"] += 1
            self._send(self._last_reply, addr)
            return 0
        if kind == "restart":
            self.counters["restarts"] += 1
            self.physics.reset()
        self.frame_rate = pkt.frame_rate
        try:
            self.physics.step(pkt.pwm, min(pkt.dt_s, self.max_dt_s))
            reply = encode_state(self.physics.state())
        except (ValueError, FloatingPointError):  # a diverged state: reset rather than send garbage
            self.counters["physics_errors"] += 1
            self.physics.reset()
            reply = encode_state(self.physics.state())
        self.counters["frames"] += 1
        self._last_reply = reply
        self._send(reply, addr)
        return 1


def general_server(physics: GeneralPhysics, host: str = "127.0.0.1", port: int = 0) -> GeneralJsonServer:
    """The general path as json_physics ran it: the mapping's pwm check, GeneralPhysics's step."""
    return GeneralJsonServer(physics, host, port, check=lambda pwm: pwm_check(physics.mapping, pwm))
