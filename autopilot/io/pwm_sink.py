"""PWM thrusters through the flight controller: ActuatorSinks (autopilot.io.sink) on the board link.

`hil-autopilot --sensors fc:LINK --thrusters pwm` drives ESCs wired to the board's PWM outputs. The pulse of
each thruster comes from its vehicle file's `pwm` table (vehicles.model.PwmSpec: channel, reversal, 1500 us
neutral, +-400 us range, the ESC's dead-band jumped over), so a command of 0 is 1500 us and the smallest
non-zero command already turns the propeller.

- ArduSub (`ArduSubOverrideSink`): SERVOn_FUNCTION = RCINn (RCPassThru of input n) on every thruster output,
  and RC_CHANNELS_OVERRIDE at the control rate carrying the thruster pulses on their channels (the other
  channels: "ignore", 65535 on 1-8 and 0 on 9-18, so a pilot's gimbal or lights channel is not taken). The
  override holds until ArduSub's RC_OVERRIDE_TIME (s) passes without one; then the outputs go back to the
  RC input (none on an ROV: the pass-through outputs its trim, 1500 us). ArduSub takes the override only
  from system SYSID_MYGCS (255, the board link's id). docs/hardware.md lists the parameters.
- PX4 (`Px4ActuatorSink`): MAV_CMD_DO_SET_ACTUATOR (187) in COMMAND_LONG, six actuator set values per command
  (param7 = set index: channels 1-6 in index 0, 7-12 in 1, ...), on outputs whose function is "Peripheral
  via Actuator Set n" (PWM_MAIN_FUNCn = 301 + n - 1); PX4 maps -1..1 linearly onto the output's min..max
  pulse, so the value sent is (pulse - neutral) / range. PX4 holds the last value (no timeout of its own).

Neither sink sets a flag of the lockstep contract: the board link is real time only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as apm

from autopilot.io.board.link import BoardLink

RC_CHANNELS = 18  # RC_CHANNELS_OVERRIDE carries chan1..chan18
IGNORE_LOW, IGNORE_HIGH = 65535, 0  # "ignore this field": chan1-8 UINT16_MAX, chan9-18 0 (common.xml)
MAV_CMD_DO_SET_ACTUATOR = 187
ACTUATOR_SET_SIZE = 6
MAV_COMP_ID_AUTOPILOT1 = 1


def override_channels(specs: Sequence, commands: Sequence[float]) -> list[int]:
    """The 18 RC_CHANNELS_OVERRIDE values for `commands` (one per thruster, -1..1) on their PwmSpecs."""
    chans = [IGNORE_LOW] * 8 + [IGNORE_HIGH] * (RC_CHANNELS - 8)
    for spec, c in zip(specs, commands):
        chans[spec.channel - 1] = spec.pulse_us(c)
    return chans


def actuator_sets(specs: Sequence, commands: Sequence[float]) -> dict[int, list[float]]:
    """{set index: its six DO_SET_ACTUATOR values} for `commands` (NaN = leave that actuator alone)."""
    out: dict[int, list[float]] = {}
    for spec, c in zip(specs, commands):
        k, slot = divmod(spec.channel - 1, ACTUATOR_SET_SIZE)
        vals = out.setdefault(k, [math.nan] * ACTUATOR_SET_SIZE)
        vals[slot] = (spec.pulse_us(c) - spec.neutral_us) / spec.range_us
    return out


def _floats(commands) -> list[float]:
    return commands.tolist() if hasattr(commands, "tolist") else [float(c) for c in commands]


class ArduSubOverrideSink:
    """RC_CHANNELS_OVERRIDE of the thrusters' pulses to the board (module docstring). `target()` gives the
    board's system id (learned from its HEARTBEAT; 1 until then)."""

    def __init__(self, link: BoardLink, specs: Sequence, target: Callable[[], int | None]) -> None:
        self.link, self.specs, self.target = link, list(specs), target
        self.sent = 0
        self.last_channels: list[int] = []

    def send(self, time_usec: int, commands: Sequence[float], flags: int) -> int:
        chans = self.last_channels = override_channels(self.specs, _floats(commands))
        if self.link.send(apm.MAVLink_rc_channels_override_message(self.target() or 1, MAV_COMP_ID_AUTOPILOT1,
                                                                    *chans)):  # fmt: skip
            self.sent += 1
        return flags


class Px4ActuatorSink:
    """MAV_CMD_DO_SET_ACTUATOR commands of the thrusters' values to the board (module docstring)."""

    def __init__(self, link: BoardLink, specs: Sequence, target: Callable[[], int | None]) -> None:
        self.link, self.specs, self.target = link, list(specs), target
        self.sent = 0

    def send(self, time_usec: int, commands: Sequence[float], flags: int) -> int:
        target = self.target() or 1
        for index, vals in sorted(actuator_sets(self.specs, _floats(commands)).items()):
            msg = apm.MAVLink_command_long_message(
                target, MAV_COMP_ID_AUTOPILOT1, MAV_CMD_DO_SET_ACTUATOR, 0, *vals, float(index)
            )
            if self.link.send(msg):
                self.sent += 1
        return flags
