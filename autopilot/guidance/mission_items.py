"""Mission items as the autopilot stores them: the fields of MAVLink MISSION_ITEM_INT, in wire units.

Kept in wire form (x, y in degE7 for global frames) so download returns exactly what was uploaded;
guidance converts to NED with `common.geo`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT. x/y are lat/lon in degE7 for global frames (local frames: metres * 1e4),
    z is altitude in metres (negative below the surface: depth = -z)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = 0

    def with_seq(self, seq: int) -> MissionItem:
        return replace(self, seq=seq)

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7
