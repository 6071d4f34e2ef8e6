"""Real SocketCAN (Linux) through python-can's socketcan interface.

`socketcan_available(iface)` says whether the kernel has CAN and the interface exists, with a one-line
reason when not (this development machine has no CAN at all: tests skip with that reason; the vcan VM of
CI runs them). Frames received from another local socket come with is_rx=False in python-can: we ignore it.

Sends never wait: python-can's send with timeout 0 (a full socket buffer is refused at once and counted as
the kernel's ENOBUFS is). python-can enables error frames on the socket (CAN_RAW_ERR_FILTER): they are
counted and move the bus state (bridge.can.driver), as do receive errors (an interface going down reports
ENETDOWN on its sockets).
"""

from __future__ import annotations

import errno
import socket

from dronecan.driver.common import CANFrame

from .driver import CanBus, CanBusError


def socketcan_available(iface: str) -> tuple[bool, str]:
    """(True, '') if a CAN_RAW socket can be bound to `iface`, else (False, one-line reason)."""
    if not iface:
        return False, "no SocketCAN interface name given (socketcan:IFACE)"
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False, "this Python/OS has no AF_CAN (SocketCAN is Linux only)"
    try:
        s = socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as ex:
        return False, f"kernel has no SocketCAN support (AF_CAN socket failed: {ex.strerror or ex})"
    try:
        s.bind((iface,))
    except OSError as ex:
        return False, f"SocketCAN interface {iface!r} not usable ({ex.strerror or ex})"
    finally:
        s.close()
    return True, ""


class SocketCanBus(CanBus):
    """Bus on SocketCAN interface `iface` (e.g. vcan0, can0). Classic CAN unless fd=True."""

    spec_syntax = "socketcan:IFACE"

    def __init__(self, iface: str, fd: bool = False) -> None:
        super().__init__(f"socketcan:{iface}")
        ok, reason = socketcan_available(iface)
        if not ok:
            raise CanBusError(f"cannot open socketcan:{iface}: {reason}")
        import can  # python-can; imported here so mcast/virtual users do not pay for it

        self._can = can
        try:
            self._bus = can.Bus(interface="socketcan", channel=iface, fd=fd, receive_own_messages=False)
        except (OSError, can.CanError) as ex:
            raise CanBusError(f"cannot open socketcan:{iface}: {ex}") from ex
        self.iface = iface

    def fileno(self) -> int:
        return self._bus.fileno()

    def _wire_send(self, frame: CANFrame) -> None:
        msg = self._can.Message(
            arbitration_id=int(frame.id),
            is_extended_id=bool(frame.extended),
            data=bytes(frame.data),
            is_fd=bool(frame.canfd),
        )
        try:
            self._bus.send(msg, timeout=0)
        except self._can.CanError as ex:
            # python-can's "Transmit buffer full" (socket not writable) has no errno: the same condition
            raise OSError(getattr(ex, "error_code", None) or errno.ENOBUFS, str(ex)) from ex

    def _wire_recv(self) -> list[CANFrame]:
        out: list[CANFrame] = []
        while True:
            try:
                msg = self._bus.recv(timeout=0)
            except self._can.CanError as ex:
                self.note_rx_error(ex)
                break
            if msg is None:
                break
            self.take_message(msg, out)
        return out

    def _close_transport(self) -> None:
        self._bus.shutdown()
