"""Autopilot personalities: how the internal mode set looks on the wire (HEARTBEAT.custom_mode).

Two faces of the same vehicle:

- ``px4``: MAV_AUTOPILOT_PX4, custom_mode = main_mode << 16 | sub_mode << 24 (PX4 px4_custom_mode.h). The
  default, because MAVSDK sets modes and runs missions only on PX4.
- ``ardusub``: MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = ArduSub mode number (what QGroundControl's sub
  screens and MAVProxy's mode names expect).

Pure: no I/O. Modes that a personality cannot show are encoded as the nearest mode it has (decoding that
number then gives the nearest mode, not the original); `decode` returns None for numbers it does not know.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.types import Mode

# PX4 main modes and AUTO sub modes (px4_custom_mode.h).
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

# ArduSub custom_mode numbers (ArduSub/mode.h).
ARDUSUB_MODES = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "CIRCLE": 7,
    "SURFACE": 9,
    "POSHOLD": 16,
    "MANUAL": 19,
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word from main and sub mode."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


@dataclass(frozen=True)
class Personality:
    """One wire face: autopilot type and the custom_mode <-> Mode tables."""

    name: str
    autopilot: int
    decode_table: dict[int, Mode]
    encode_table: dict[Mode, int]
    names: dict[int, str]

    def encode(self, mode: Mode) -> int:
        """custom_mode for `mode` (nearest representable mode if this face has none)."""
        return self.encode_table[mode]

    def decode(self, custom_mode: int) -> Mode | None:
        """Mode for a custom_mode word, or None if unknown."""
        return self.decode_table.get(int(custom_mode) & 0xFFFFFFFF)

    def decode_command(self, param2: float, param3: float) -> Mode | None:
        """Mode from MAV_CMD_DO_SET_MODE param2 (custom main mode) and param3 (custom sub mode)."""
        if param2 != param2 or param2 < 0 or param2 > 0xFFFFFFFF:  # NaN or out of range
            return None
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            sub = 0 if param3 != param3 else param3
            if (
                not float(param2).is_integer()
                or not float(sub).is_integer()
                or param2 > 255
                or not 0 <= sub <= 255
            ):
                return None
            return self.decode(px4_custom_mode(int(param2), int(sub)))
        if not float(param2).is_integer():
            return None
        return self.decode(int(param2))

    def mode_name(self, custom_mode: int) -> str:
        """Wire name of a custom_mode (e.g. 'AUTO.MISSION', 'ALT_HOLD')."""
        return self.names.get(int(custom_mode), f"UNKNOWN({custom_mode})")


def _px4(air: bool = False) -> Personality:
    """PX4 face; air=True (a multicopter): AUTO.TAKEOFF and AUTO.LAND mean TAKEOFF / LAND instead of the
    underwater reading of AUTO.LAND as SURFACE."""
    m, s = PX4_MAIN, PX4_AUTO_SUB
    auto = m["AUTO"]
    decode = {
        px4_custom_mode(m["MANUAL"]): Mode.MANUAL,
        px4_custom_mode(m["STABILIZED"]): Mode.STABILIZE,
        px4_custom_mode(m["ACRO"]): Mode.ACRO,
        px4_custom_mode(m["ALTCTL"]): Mode.DEPTH_HOLD,
        px4_custom_mode(m["POSCTL"]): Mode.POSITION_HOLD,
        px4_custom_mode(auto, s["LOITER"]): Mode.HOLD,
        px4_custom_mode(auto, s["MISSION"]): Mode.MISSION,
        px4_custom_mode(m["OFFBOARD"]): Mode.GUIDED,
        px4_custom_mode(auto, s["RTL"]): Mode.RTL,
        px4_custom_mode(auto, s["LAND"]): Mode.SURFACE,
    }
    if air:
        decode[px4_custom_mode(auto, s["LAND"])] = Mode.LAND
        decode[px4_custom_mode(auto, s["TAKEOFF"])] = Mode.TAKEOFF
    encode = {mode: cm for cm, mode in decode.items()}
    encode[Mode.CIRCLE] = px4_custom_mode(auto, s["LOITER"])
    encode[Mode.SURFACE] = encode[Mode.LAND] = px4_custom_mode(auto, s["LAND"])
    # an underwater vehicle has no take-off: shown as the hold it would do
    encode[Mode.TAKEOFF] = px4_custom_mode(auto, s["TAKEOFF" if air else "LOITER"])
    names = {px4_custom_mode(v): k for k, v in m.items() if k != "AUTO"}
    names.update({px4_custom_mode(auto, v): f"AUTO.{k}" for k, v in s.items()})
    return Personality("px4", mavlink.MAV_AUTOPILOT_PX4, decode, encode, names)


def _ardusub() -> Personality:
    a = ARDUSUB_MODES
    decode = {
        a["STABILIZE"]: Mode.STABILIZE,
        a["ACRO"]: Mode.ACRO,
        a["ALT_HOLD"]: Mode.DEPTH_HOLD,
        a["AUTO"]: Mode.MISSION,
        a["GUIDED"]: Mode.GUIDED,
        a["CIRCLE"]: Mode.CIRCLE,
        a["SURFACE"]: Mode.SURFACE,
        a["POSHOLD"]: Mode.POSITION_HOLD,
        a["MANUAL"]: Mode.MANUAL,
    }
    encode = {mode: cm for cm, mode in decode.items()}
    encode[Mode.HOLD] = a["POSHOLD"]  # ArduSub has no separate loiter; POSHOLD is the nearest
    encode[Mode.RTL] = a["SURFACE"]  # ArduSub has no RTL; surfacing is its safe return
    encode[Mode.LAND] = a["SURFACE"]  # (multicopter modes: nearest ArduSub modes)
    encode[Mode.TAKEOFF] = a["GUIDED"]
    names = {v: k for k, v in a.items()}
    return Personality("ardusub", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, decode, encode, names)


PERSONALITIES: dict[str, Personality] = {"px4": _px4(), "ardusub": _ardusub()}
AIR_PERSONALITIES: dict[str, Personality] = {"px4": _px4(air=True), "ardusub": PERSONALITIES["ardusub"]}


def get_personality(name: str, vehicle_kind: str = "underwater") -> Personality:
    """Personality by name ('px4' or 'ardusub') for a vehicle kind ('underwater' or 'multicopter', which
    decodes PX4 AUTO.TAKEOFF / AUTO.LAND as TAKEOFF / LAND); ValueError for anything else."""
    table = AIR_PERSONALITIES if vehicle_kind == "multicopter" else PERSONALITIES
    try:
        return table[name.lower()]
    except KeyError:
        raise ValueError(f"unknown personality {name!r}; choose one of {sorted(PERSONALITIES)}") from None
