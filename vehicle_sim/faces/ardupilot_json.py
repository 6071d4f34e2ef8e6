"""ArduPilot SITL's JSON physics interface (libraries/SITL/examples/JSON/readme.md): codec and UDP server.

Wire (UDP, default port 9002; SITL runs with ``--model JSON:<our ip>``):

- SITL -> us, binary little-endian servo packet: ``uint16 magic`` (18458 with ``uint16 pwm[16]``, 29569
  with ``pwm[32]``, SERVO_32_ENABLE = 1), ``uint16 frame_rate`` (Hz, SIM_RATE_HZ), ``uint32 frame_count``,
  pwm in us.
- us -> SITL, to the sender's address: one JSON object preceded and terminated by ``"\\n"``: ``timestamp``
  (s, absolute physics time), ``imu.gyro`` (rad/s, body FRD), ``imu.accel_body`` (specific force, m/s^2, body
  FRD; [0, 0, -g] at rest), ``position`` (NED m from home), ``velocity`` (NED m/s), ``quaternion`` (scalar
  first, body FRD -> NED; ArduPilot's Quaternion(q1..q4) is w x y z) and, for SITL builds older than the
  quaternion field, ``attitude`` (roll, pitch, yaw, rad, ZYX; SITL uses the quaternion when it has both).

Lockstep: a new frame_count steps the physics by 1 / frame_rate and replies with the new
state; a repeated frame_count (SITL resends after 1 s without an answer) gets the last state again without
stepping; a frame_count below the last means SITL restarted: the physics is reset and the frame is stepped as
the first one. Frames skipped forwards are counted (``lost_frames``) and stepped once (SITL waits for our
reply to every frame, so a gap only means lost datagrams).

Bad packets never reach the physics: wrong magic, a length that is not the magic's, frame_rate 0, or a mapped
motor channel outside ``PWM_VALID_US`` (e.g. 65535) are dropped, counted by reason and not answered.
pwm 0 is ArduPilot's "no pulse" (every output is 0 until the outputs are initialised, e.g. while SITL boots):
it is not an error; the PWM mapping turns it into zero thrust and counts it (``no_pulse``).

The pure parts (``encode_servo``, ``encode_state``, ``decode_state``, ``PwmMapping``) have no I/O;
``JsonServer`` is the socket edge, driven by ``poll()`` or ``serve()``. The rules above are applied per
datagram by one compiled function (vehicle_sim.json_physics.frame); their plain form, the reference it is
proven against byte for byte, is tests/vehicle_sim/json_physics/general_path.py.
"""

from __future__ import annotations

import json
import math
import select
import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.frames import unit_quat_to_euler

MAGIC_16 = 18458
MAGIC_32 = 29569
_HEADER = struct.Struct("<HHI")
PWM_VALID_US = (500, 2500)  # anything an ArduPilot servo output can emit (0 = no pulse is handled apart)
DEFAULT_PORT = 9002
BAD_REASONS = ("short", "magic", "length", "frame_rate", "pwm")


def encode_servo(frame_rate: int, frame_count: int, pwm: Sequence[int]) -> bytes:
    """Build a servo packet (what SITL sends; for test clients). 16 channels, or 32 when len(pwm) > 16;
    missing channels are 0."""
    n = 16 if len(pwm) <= 16 else 32
    if len(pwm) > 32:
        raise ValueError(f"at most 32 pwm channels, got {len(pwm)}")
    vals = [int(p) for p in pwm] + [0] * (n - len(pwm))
    magic = MAGIC_16 if n == 16 else MAGIC_32
    return _HEADER.pack(magic, int(frame_rate), int(frame_count) & 0xFFFFFFFF) + struct.pack(f"<{n}H", *vals)


@dataclass(frozen=True)
class JsonState:
    """The state SITL reads (SI): timestamp s; gyro rad/s and accel_body m/s^2 (body FRD, specific force);
    position NED m (from home); velocity NED m/s; quaternion scalar-first body FRD -> NED."""

    timestamp: float
    gyro: np.ndarray
    accel_body: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)  # optional fields (rng_1, battery ...), as given


def _vec(a: np.ndarray, n: int, what: str) -> list[float]:
    v = np.asarray(a, dtype=float).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be {n} finite numbers, got {v}")
    return [float(x) for x in v]


def euler_zyx(q: np.ndarray) -> list[float]:
    """[roll, pitch, yaw] (rad, ZYX) of a scalar-first quaternion body FRD -> NED, normalised first (Fossen
    2011 eq. 2.69 read backwards; common.frames.unit_quat_to_euler, the plant's own attitude); pitch is
    clipped to +-pi/2 at the singularity."""
    return unit_quat_to_euler(np.asarray(q, dtype=float)).tolist()


def encode_state(s: JsonState) -> bytes:
    """The reply datagram: b"\\n" + compact JSON + b"\\n". Raises ValueError on non-finite values (a NaN
    would stop SITL's parser; the caller decides what to send instead)."""
    if not math.isfinite(s.timestamp):
        raise ValueError(f"timestamp must be finite, got {s.timestamp}")
    obj: dict[str, Any] = {
        "timestamp": float(s.timestamp),
        "imu": {"gyro": _vec(s.gyro, 3, "gyro"), "accel_body": _vec(s.accel_body, 3, "accel_body")},
        "position": _vec(s.position, 3, "position"),
        "velocity": _vec(s.velocity, 3, "velocity"),
        "quaternion": _vec(s.quaternion, 4, "quaternion"),
        "attitude": euler_zyx(np.asarray(s.quaternion, dtype=float)),
    }
    obj.update(s.extra)
    return b"\n" + json.dumps(obj, separators=(",", ":"), allow_nan=False).encode() + b"\n"


def decode_state(data: bytes) -> JsonState:
    """Parse a reply datagram (test clients). Raises ValueError if a mandatory field is missing."""
    obj = json.loads(data.decode().strip())
    try:
        imu = obj.pop("imu")
        return JsonState(
            timestamp=float(obj.pop("timestamp")),
            gyro=np.asarray(imu["gyro"], dtype=float),
            accel_body=np.asarray(imu["accel_body"], dtype=float),
            position=np.asarray(obj.pop("position"), dtype=float),
            velocity=np.asarray(obj.pop("velocity"), dtype=float),
            quaternion=np.asarray(obj.pop("quaternion"), dtype=float),
            extra=obj,
        )
    except KeyError as e:
        raise ValueError(f"JSON state lacks field {e}") from None


# ------------------------------------------------------------------------------------- pwm -> thrusters
@dataclass(frozen=True)
class MotorMap:
    """One ArduSub motor: its servo channel (1-based), the thruster index it drives, direction (+1 / -1)."""

    motor: int
    servo: int
    thruster: int
    direction: int


class PwmMapping:
    """Servo pwm (us) -> normalised thruster commands c in [-1, 1] (ArduSub's reversible motor output):

    c_thruster = direction * clip((pwm[servo - 1] - neutral_us) / range_us, -1, 1); neutral 1500, range 400
    (MOT_PWM_MIN 1100 .. MOT_PWM_MAX 1900). pwm 0 (no pulse) gives 0; thrusters without a motor get 0.
    The thrust curve (T200) then maps c to force inside the plant.
    """

    def __init__(
        self,
        motors: Sequence[MotorMap],
        n_thrusters: int,
        neutral_us: float = 1500.0,
        range_us: float = 400.0,
    ) -> None:
        if not (math.isfinite(range_us) and range_us > 0 and math.isfinite(neutral_us)):
            raise ValueError(f"pwm neutral/range must be finite and range > 0, got {neutral_us}, {range_us}")
        servos = [m.servo for m in motors]
        thr = [m.thruster for m in motors]
        if len(set(servos)) != len(servos) or len(set(thr)) != len(thr):
            raise ValueError(
                f"servo channels and thrusters must be unique in the motor map, got {list(motors)}"
            )
        for m in motors:
            if not 1 <= m.servo <= 32:
                raise ValueError(f"motor {m.motor}: servo channel {m.servo} outside 1..32")
            if not 0 <= m.thruster < n_thrusters:
                raise ValueError(f"motor {m.motor}: thruster index {m.thruster} outside 0..{n_thrusters - 1}")
            if m.direction not in (1, -1):
                raise ValueError(f"motor {m.motor}: direction must be 1 or -1, got {m.direction}")
        self.motors = tuple(motors)
        self.n_thrusters = int(n_thrusters)
        self.neutral_us = float(neutral_us)
        self.range_us = float(range_us)
        self.no_pulse = 0  # frames with a mapped output at 0 (no pulse), counted by the server
        # per motor, in the map's order: servo channel index (0-based), thruster index, direction (+1 / -1)
        self.channels = np.array([m.servo - 1 for m in motors], dtype=np.int64)
        self.thrusters = np.array(thr, dtype=np.int64)
        self.directions = np.array([m.direction for m in motors], dtype=np.int64)

    @classmethod
    def from_vehicle(cls, vehicle: Any) -> PwmMapping:
        """From the vehicle file's [ardusub] table: motors = [{motor, servo, thruster = name, direction}],
        optional pwm_neutral_us / pwm_range_us. Raises ValueError (one line) if it is missing or wrong."""
        table = getattr(vehicle, "ardusub", None) or {}
        rows = table.get("motors")
        if not rows:
            raise ValueError(f"vehicle {vehicle.name!r} has no [ardusub] motors table (needed for ArduSub)")
        names = {t.name: i for i, t in enumerate(vehicle.thrusters)}
        motors = []
        for r in rows:
            try:
                motor, servo = int(r["motor"]), int(r.get("servo", r["motor"]))
                name = str(r["thruster"])
                direction = int(r.get("direction", 1))
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(
                    f"vehicle {vehicle.name!r}: bad [ardusub] motors entry {r!r} ({e})"
                ) from None
            if name not in names:
                raise ValueError(
                    f"vehicle {vehicle.name!r}: [ardusub] motor {motor} drives unknown thruster {name!r}"
                )
            motors.append(MotorMap(motor, servo, names[name], direction))
        return cls(
            motors,
            len(vehicle.thrusters),
            float(table.get("pwm_neutral_us", 1500.0)),
            float(table.get("pwm_range_us", 400.0)),
        )


# --------------------------------------------------------------------------------------------- server
class JsonServer:
    """UDP face of the JSON interface. ``poll(timeout_s)`` waits up to timeout_s for datagrams, handles all
    that are queued (lockstep: step / resend / reset), replies to each sender and returns how many frames
    it stepped. The socket blocks for at most ``RECV_TIMEOUT_S`` per receive (``SO_RCVTIMEO``), for the
    subclass's ``serve(max_datagrams)``, the loop's form: one blocking receive per datagram (a lockstep peer
    sends the next frame only after our answer, so there is never a queue to drain). Never raises on bad
    input: bad packets are counted in ``counters`` by reason. Datagrams land in one preallocated buffer; what
    one does is the subclass's ``_handle_into`` (vehicle_sim.json_physics.frame.FastJsonServer: the compiled
    frame).
    """

    RECV_TIMEOUT_S = 0.05  # serve()'s longest wait: how late the loop sees a stop request or a status time

    def __init__(
        self,
        physics: Any,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        max_dt_s: float = 0.1,
    ) -> None:
        self.physics = physics
        self.max_dt_s = float(max_dt_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, int(port)))
        # blocking in Python's sense (one recvfrom syscall, no poll before it), bounded by the kernel's
        # SO_RCVTIMEO; poll() reads with MSG_DONTWAIT
        tv = int(self.RECV_TIMEOUT_S * 1e6)
        timeval = struct.pack("ll", tv // 1_000_000, tv % 1_000_000)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, timeval)
        self._buf = bytearray(2048)
        self.address = self.sock.getsockname()
        self.lost_frames = 0  # frames skipped forwards (lost datagrams), stepped once
        self.last_count: int | None = None  # the last frame_count classified
        self.peer: tuple[str, int] | None = None
        self.counters = {
            "frames": 0,
            "repeats": 0,
            "restarts": 0,
            "replies": 0,
            "send_errors": 0,
            "physics_errors": 0,
            **{f"bad_{r}": 0 for r in BAD_REASONS},
        }
        self.frame_rate: int | None = None
        self._last_reply: bytes | None = None

    @property
    def bad_packets(self) -> int:
        return sum(self.counters[f"bad_{r}"] for r in BAD_REASONS)

    def fileno(self) -> int:
        return self.sock.fileno()

    def poll(self, timeout_s: float = 0.0) -> int:
        stepped = 0
        if timeout_s > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return 0
        recv, buf = self.sock.recvfrom_into, self._buf
        while True:
            try:
                n, addr = recv(buf, 0, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return stepped
            except OSError:  # e.g. ICMP port unreachable reported on a UDP socket: keep serving
                continue
            stepped += self._handle_into(n, addr)

    def _handle_into(self, nbytes: int, addr: tuple[str, int]) -> int:
        """The datagram in the receive buffer (nbytes long); returns 1 if it stepped the physics."""
        raise NotImplementedError

    def _send(self, reply: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(reply, addr)
            self.counters["replies"] += 1
        except OSError:
            self.counters["send_errors"] += 1

    def close(self) -> None:
        self.sock.close()
