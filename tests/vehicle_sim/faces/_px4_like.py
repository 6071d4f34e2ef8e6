"""A scripted client of the HIL link that behaves as PX4's simulator_mavlink does (read in PX4's
src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp; no PX4 code here):

- it connects over TCP, sends a HEARTBEAT and then COMMAND_LONG SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION,
  5000 us) (``announce``; our own autopilot sends neither);
- it answers nothing until it has read ``answer_after`` HIL_SENSORs (PX4's modules start on its own clock,
  its first answer came 1761 steps in), then answers every HIL_SENSOR it reads with HIL_ACTUATOR_CONTROLS
  (time_usec = that HIL_SENSOR's, which is PX4's clock; flags ``flags``: LOCKSTEP for a lockstep build, 0
  for HITL or a build without lockstep); ``first_delay_s`` holds its first answer back (wall s).

It runs in a thread and records what it read: the HIL_SENSOR times in order, the count of each message type,
and for each answer the time it answered. ``stop()`` ends it.
"""

from __future__ import annotations

import socket
import threading
import time

from bridge.mavlink import hil_contract as hc
from bridge.mavlink.codec import MavCodec, mavlink2


class Px4LikeClient:
    def __init__(
        self,
        address: tuple[str, int],
        answer_after: int = 0,
        flags: int = hc.LOCKSTEP,
        announce: bool = True,
        controls: tuple[float, ...] = (0.5, 0.25),
        first_delay_s: float = 0.0,
        interval_us: float = 5000.0,
    ) -> None:
        self.address, self.answer_after, self.flags = address, int(answer_after), int(flags)
        self.announce, self.controls, self.first_delay_s = announce, controls, float(first_delay_s)
        self.interval_us = interval_us
        self.codec = MavCodec(1, 1)
        self.sensor_times: list[int] = []
        self.answered: list[int] = []
        self.pressures_hpa: list[float] = []
        self.by_type: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.error: BaseException | None = None

    def start(self) -> Px4LikeClient:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _controls_msg(self, t_us: int) -> mavlink2.MAVLink_hil_actuator_controls_message:
        c = list(self.controls) + [0.0] * (16 - len(self.controls))
        return mavlink2.MAVLink_hil_actuator_controls_message(t_us, c, 129, self.flags)

    def _run(self) -> None:
        try:
            sock = socket.create_connection(self.address, timeout=5.0)
            sock.settimeout(0.05)
            if self.announce:
                hb = mavlink2.MAVLink_heartbeat_message(0, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
                what, every = hc.HIL_STATE_QUATERNION_ID, self.interval_us
                cmd = mavlink2.MAVLink_command_long_message(
                    0, 0, hc.SET_MESSAGE_INTERVAL, 0, what, every, 0, 0, 0, 0, 0
                )
                sock.sendall(self.codec.encode(hb) + self.codec.encode(cmd))
            while not self._stop.is_set():
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    break
                out = b""
                for m in self.codec.decode(data):
                    kind = m.get_type()
                    self.by_type[kind] = self.by_type.get(kind, 0) + 1
                    if kind != "HIL_SENSOR":
                        continue
                    self.sensor_times.append(int(m.time_usec))
                    if m.fields_updated & hc.ABS_PRESSURE_BIT:
                        self.pressures_hpa.append(float(m.abs_pressure))
                    if len(self.sensor_times) > self.answer_after:
                        if not self.answered and self.first_delay_s > 0:
                            time.sleep(self.first_delay_s)
                        out += self.codec.encode(self._controls_msg(int(m.time_usec)))
                        self.answered.append(int(m.time_usec))
                if out:
                    sock.sendall(out)
            sock.close()
        except BaseException as e:
            self.error = e
