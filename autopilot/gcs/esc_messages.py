"""ESC_INFO (290) and ESC_STATUS (291) of MAVLink common.xml, encoded by hand: pymavlink 2.4.50's dialects
lack them, and PX4 GCSs read ESC telemetry from these two (the ArduSub face sends ESC_TELEMETRY_1_TO_4).

Wire layout (fields sorted by type size, as MAVLink requires; CRC_EXTRA computed from the definitions with
pymavlink.generator.mavcrc and checked in tests/autopilot/gcs/test_gcs_telemetry.py):

- ESC_STATUS: time_usec u64 (us), rpm i32[4] (rpm, signed: negative = reversed), voltage f32[4] (V),
  current f32[4] (A), index u8 (first ESC of this message). 57 bytes, CRC_EXTRA 10.
- ESC_INFO: time_usec u64, error_count u32[4], counter u16, failure_flags u16[4], temperature i16[4] (cdegC),
  index u8, count u8 (ESCs in total), connection_type u8 (ESC_CONNECTION_TYPE, 5 = DroneCAN), info u8 (bit i:
  ESC index+i online). 46 bytes, CRC_EXTRA 251.

Pure: message objects for UdpLink.send, and a decoder of the payload for clients and tests.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAVLINK_MSG_ID_ESC_INFO = 290
MAVLINK_MSG_ID_ESC_STATUS = 291
ESC_CONNECTION_TYPE_DRONECAN = 5
ESC_STATUS_CRC_EXTRA = 10
ESC_INFO_CRC_EXTRA = 251
_STATUS = struct.Struct("<Q4i4f4fB")
_INFO = struct.Struct("<Q4IH4H4hBBBB")


class MAVLink_esc_status_message(mavlink.MAVLink_message):
    """ESC_STATUS for up to 4 ESCs starting at `index`."""

    id = MAVLINK_MSG_ID_ESC_STATUS
    msgname = "ESC_STATUS"
    fieldnames: ClassVar[list[str]] = ["index", "time_usec", "rpm", "voltage", "current"]
    ordered_fieldnames: ClassVar[list[str]] = ["time_usec", "rpm", "voltage", "current", "index"]
    crc_extra = ESC_STATUS_CRC_EXTRA

    def __init__(
        self, index: int, time_usec: int, rpm: list[int], voltage: list[float], current: list[float]
    ):
        super().__init__(self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.index, self.time_usec = int(index), int(time_usec)
        self.rpm, self.voltage, self.current = list(rpm), list(voltage), list(current)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = _STATUS.pack(self.time_usec, *self.rpm, *self.voltage, *self.current, self.index)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class MAVLink_esc_info_message(mavlink.MAVLink_message):
    """ESC_INFO for up to 4 ESCs starting at `index` (temperature in cdegC)."""

    id = MAVLINK_MSG_ID_ESC_INFO
    msgname = "ESC_INFO"
    fieldnames: ClassVar[list[str]] = [
        "index",
        "time_usec",
        "counter",
        "count",
        "connection_type",
        "info",
        "failure_flags",
        "error_count",
        "temperature",
    ]
    crc_extra = ESC_INFO_CRC_EXTRA

    def __init__(
        self,
        index: int,
        time_usec: int,
        counter: int,
        count: int,
        connection_type: int,
        info: int,
        failure_flags: list[int],
        error_count: list[int],
        temperature: list[int],
    ):
        super().__init__(self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.index, self.time_usec, self.counter, self.count = (
            int(index),
            int(time_usec),
            int(counter),
            int(count),
        )
        self.connection_type, self.info = int(connection_type), int(info)
        self.failure_flags, self.error_count = list(failure_flags), list(error_count)
        self.temperature = list(temperature)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = _INFO.pack(
            self.time_usec,
            *self.error_count,
            self.counter & 0xFFFF,
            *self.failure_flags,
            *self.temperature,
            self.index,
            self.count,
            self.connection_type,
            self.info,
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


@dataclass(frozen=True)
class EscStatus:
    """Decoded ESC_STATUS: rpm signed, V, A; entries of ESC index+i."""

    index: int
    time_usec: int
    rpm: tuple[int, ...]
    voltage: tuple[float, ...]
    current: tuple[float, ...]


def decode_esc_status(payload: bytes) -> EscStatus:
    """Decode an ESC_STATUS payload (MAVLink 2 may have trimmed trailing zero bytes)."""
    data = bytes(payload)[: _STATUS.size].ljust(_STATUS.size, b"\x00")
    v = _STATUS.unpack(data)
    return EscStatus(int(v[13]), int(v[0]), tuple(v[1:5]), tuple(v[5:9]), tuple(v[9:13]))


def decode_esc_info(payload: bytes) -> dict:
    """Decode an ESC_INFO payload into a dict of its fields."""
    data = bytes(payload)[: _INFO.size].ljust(_INFO.size, b"\x00")
    v = _INFO.unpack(data)
    return {
        "time_usec": v[0],
        "error_count": list(v[1:5]),
        "counter": v[5],
        "failure_flags": list(v[6:10]),
        "temperature": list(v[10:14]),
        "index": v[14],
        "count": v[15],
        "connection_type": v[16],
        "info": v[17],
    }
