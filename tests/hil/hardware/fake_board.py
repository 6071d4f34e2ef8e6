"""A flight controller's MAVLink stream on a pty (pymavlink writes it), for `hil doctor --hardware` tests.

The test gives `serial:<slave>:115200` to doctor; this thread writes HEARTBEAT (1 Hz) and the streams at
their rates on the master side, like ArduSub (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_SUBMARINE) or PX4, and,
if `obey`, applies MAV_CMD_SET_MESSAGE_INTERVAL requests and answers them with COMMAND_ACK as ArduPilot
does (refused with MAV_RESULT_UNSUPPORTED otherwise). Bytes nobody reads are dropped, as on a UART.
"""

from __future__ import annotations

import errno
import os
import threading
import time
import tty

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ARDUSUB = (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_SUBMARINE)
PX4 = (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_SUBMARINE)


class _Out:
    def __init__(self, fd: int) -> None:
        self.fd = fd

    def write(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except OSError as e:  # a full buffer or no reader: the bytes are lost, as on a UART
            if e.errno not in (errno.EAGAIN, errno.EIO):
                raise


def _message(mav: mavlink.MAVLink, name: str, t_ms: int):
    zeros = {
        "SCALED_IMU2": lambda: mav.scaled_imu2_encode(t_ms, 0, 0, -1000, 0, 0, 0, 200, 0, 400),
        "SCALED_IMU3": lambda: mav.scaled_imu3_encode(t_ms, 0, 0, -1000, 0, 0, 0, 200, 0, 400),
        "SCALED_PRESSURE2": lambda: mav.scaled_pressure2_encode(t_ms, 1113.25, 0.0, 1500),
        "SCALED_PRESSURE": lambda: mav.scaled_pressure_encode(t_ms, 1013.25, 0.0, 2000),
        "ATTITUDE": lambda: mav.attitude_encode(t_ms, 0, 0, 0, 0, 0, 0),
        "ATTITUDE_QUATERNION": lambda: mav.attitude_quaternion_encode(t_ms, 1, 0, 0, 0, 0, 0, 0),
        "SYSTEM_TIME": lambda: mav.system_time_encode(int(time.time() * 1e6), t_ms),
        "HIGHRES_IMU": lambda: mav.highres_imu_encode(
            t_ms * 1000, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 1013, 0, 0, 20, 0x1FFF
        ),
    }
    return zeros[name]()


class FakeBoard(threading.Thread):
    def __init__(self, rates: dict[str, float], identity=ARDUSUB, obey: bool = True, heartbeat: bool = True):
        super().__init__(daemon=True)
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # doctor opens it by name; the test holding it would make doctor name us a holder
        os.set_blocking(self.master, False)
        self.rates = dict(rates)
        self.identity, self.obey, self.heartbeat = identity, obey, heartbeat
        self.requests: list[tuple[str, float]] = []
        self.mav = mavlink.MAVLink(_Out(self.master), srcSystem=1, srcComponent=1)
        self._halt = threading.Event()

    def link(self) -> str:
        return f"serial:{self.path}:115200"

    def run(self) -> None:
        t0 = time.monotonic()
        due = {n: t0 for n in self.rates}
        next_hb = t0
        while not self._halt.is_set():
            now = time.monotonic()
            t_ms = int((now - t0) * 1000)
            if self.heartbeat and now >= next_hb:
                next_hb += 1.0
                ap, vt = self.identity
                self.mav.heartbeat_send(
                    vt, ap, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink.MAV_STATE_STANDBY
                )
            for name, hz in list(self.rates.items()):
                if hz > 0 and now >= due.setdefault(name, now):
                    due[name] = max(due[name] + 1.0 / hz, now - 1.0)  # a stall catches up (loaded CI)
                    self.mav.send(_message(self.mav, name, t_ms))
            self._read()
            time.sleep(0.001)

    def _read(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except OSError:
            return
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                name = mavlink.mavlink_map[int(m.param1)].msgname
                self.requests.append((name, m.param2))
                result = mavlink.MAV_RESULT_ACCEPTED if self.obey else mavlink.MAV_RESULT_UNSUPPORTED
                if self.obey:
                    self.rates[name] = 0.0 if m.param2 < 0 else 1e6 / m.param2
                self.mav.command_ack_send(m.command, result)

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=2)
        os.close(self.master)
