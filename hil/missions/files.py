"""Mission files: QGroundControl ``.plan`` JSON and ``QGC WPL 110`` text (QGC / MAVProxy waypoint files).

Both parse to one neutral ``Mission`` (a list of ``Waypoint``: lat/lon in degrees WGS-84, depth in metres,
positive down, i.e. ``depth = -relative altitude``), which converts to MAVSDK mission items (what `hil
mission` and `hil demo` upload) or to the autopilot's wire-form ``MissionItem`` records.

Pure: no I/O except ``load_mission`` reading the file. A malformed file raises ``MissionFileError`` whose
message is one line naming the file, the item and what to fix.

Supported MAVLink commands: NAV_WAYPOINT (16: param1 hold s, param2 acceptance radius m, param4 yaw deg),
NAV_LOITER_TIME (19: param1 hold s), DO_CHANGE_SPEED (178: param2 speed m/s, applies to the following
waypoints). Supported frames: GLOBAL_RELATIVE_ALT (3) and its _INT twin (6), altitude relative to home;
GLOBAL (0) and _INT (5), altitude above mean sea level, converted with the home altitude. In a WPL file
item 0 is the home position (QGC and MAVProxy write it there) and is not flown.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.guidance.mission_items import MissionItem

NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
DO_CHANGE_SPEED = 178
COMMAND_NAMES = {
    NAV_WAYPOINT: "NAV_WAYPOINT",
    NAV_LOITER_TIME: "NAV_LOITER_TIME",
    DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
}
FRAME_GLOBAL, FRAME_MISSION, FRAME_REL, FRAME_GLOBAL_INT, FRAME_REL_INT = 0, 2, 3, 5, 6
RELATIVE_FRAMES = (FRAME_REL, FRAME_REL_INT)
AMSL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_INT)
SUPPORTED = "NAV_WAYPOINT (16), NAV_LOITER_TIME (19), DO_CHANGE_SPEED (178)"
WPL_HEADER = "QGC WPL 110"


class MissionFileError(ValueError):
    """A mission file that cannot be flown; the message is one line with the file, item and fix."""


@dataclass(frozen=True)
class Waypoint:
    """One place to go. lat/lon deg (WGS-84), depth m (positive down = -relative altitude),
    speed m/s toward it (None: vehicle default), acceptance radius m (None: default), hold s at it,
    yaw deg (None: keep the autopilot's choice)."""

    lat_deg: float
    lon_deg: float
    depth_m: float
    speed_m_s: float | None = None
    acceptance_m: float | None = None
    hold_s: float = 0.0
    yaw_deg: float | None = None

    @property
    def relative_altitude_m(self) -> float:
        return -self.depth_m


@dataclass(frozen=True)
class Mission:
    """A parsed mission file: its waypoints in order and, when the file has one, home (lat, lon, alt AMSL)."""

    source: str
    kind: str  # "plan" or "wpl"
    waypoints: list[Waypoint]
    home: tuple[float, float, float] | None = None
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.waypoints)

    def to_mavsdk(self, default_speed_m_s: float = 0.5, default_acceptance_m: float = 0.5) -> list:
        """MAVSDK ``mavsdk.plugins.mission.MissionItem`` list (relative altitude = -depth)."""
        from mavsdk.plugins.mission import MissionItem

        nan = math.nan
        return [
            MissionItem(
                latitude_deg=w.lat_deg,
                longitude_deg=w.lon_deg,
                relative_altitude_m=w.relative_altitude_m,
                speed_m_s=w.speed_m_s if w.speed_m_s is not None else default_speed_m_s,
                is_fly_through=False,
                gimbal_pitch_deg=nan,
                gimbal_yaw_deg=nan,
                camera_action=MissionItem.CameraAction.NONE,
                loiter_time_s=w.hold_s if w.hold_s > 0 else nan,
                camera_photo_interval_s=nan,
                acceptance_radius_m=w.acceptance_m if w.acceptance_m is not None else default_acceptance_m,
                yaw_deg=w.yaw_deg if w.yaw_deg is not None else nan,
                camera_photo_distance_m=nan,
                vehicle_action=MissionItem.VehicleAction.NONE,
            )
            for w in self.waypoints
        ]

    def to_mission_items(self, default_acceptance_m: float = 0.5) -> list:
        """The autopilot's wire-form ``autopilot.guidance.mission_items.MissionItem`` list (NAV_WAYPOINT in
        frame GLOBAL_RELATIVE_ALT_INT, a DO_CHANGE_SPEED before each waypoint whose speed changes)."""

        out: list = []
        speed: float | None = None
        for w in self.waypoints:
            if w.speed_m_s is not None and w.speed_m_s != speed:
                speed = w.speed_m_s
                out.append(
                    MissionItem(seq=len(out), frame=FRAME_MISSION, command=DO_CHANGE_SPEED, param2=speed)
                )
            out.append(
                MissionItem(
                    seq=len(out),
                    frame=FRAME_REL_INT,
                    command=NAV_WAYPOINT,
                    param1=w.hold_s,
                    param2=w.acceptance_m if w.acceptance_m is not None else default_acceptance_m,
                    param4=w.yaw_deg if w.yaw_deg is not None else math.nan,
                    x=round(w.lat_deg * 1e7),
                    y=round(w.lon_deg * 1e7),
                    z=w.relative_altitude_m,
                )
            )
        return out


@dataclass(frozen=True)
class _Raw:
    """One item as the file states it (before interpretation); where = 'item 3' / 'line 4'."""

    where: str
    frame: int
    command: int
    params: tuple[float, ...]  # param1..param4, x (lat), y (lon), z (alt)


def _num(value, what: str, where: str, src: str) -> float:
    if value is None:
        return math.nan  # QGC writes null for "unused" params
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionFileError(f"{src}: {where}: {what} must be a number, got {value!r}")
    return float(value)


def _interpret(
    raws: list[_Raw],
    src: str,
    kind: str,
    home: tuple[float, float, float] | None,
    max_altitude_m: float | None,
) -> Mission:
    waypoints: list[Waypoint] = []
    notes: list[str] = []
    speed: float | None = None
    for r in raws:
        p1, p2, _p3, p4, lat, lon, alt = r.params
        name = COMMAND_NAMES.get(r.command, f"command {r.command}")
        if r.command == DO_CHANGE_SPEED:
            if not (math.isfinite(p2) and p2 > 0):
                raise MissionFileError(
                    f"{src}: {r.where}: DO_CHANGE_SPEED needs a speed > 0 in param2, got {p2}"
                )
            speed = p2
            continue
        if r.command not in (NAV_WAYPOINT, NAV_LOITER_TIME):
            raise MissionFileError(
                f"{src}: {r.where}: {name} is not supported; use {SUPPORTED} (delete or replace this item)"
            )
        if not (math.isfinite(lat) and math.isfinite(lon)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise MissionFileError(
                f"{src}: {r.where}: latitude/longitude {lat}, {lon} is not a place on Earth"
            )
        if lat == 0.0 and lon == 0.0:
            raise MissionFileError(f"{src}: {r.where}: waypoint at 0, 0 (coordinates missing?); set lat/lon")
        if not math.isfinite(alt):
            raise MissionFileError(f"{src}: {r.where}: altitude {alt} is not a number")
        if r.frame in RELATIVE_FRAMES:
            rel = alt
        elif r.frame in AMSL_FRAMES:
            if home is None:
                raise MissionFileError(
                    f"{src}: {r.where}: frame {r.frame} (altitude above sea level) needs a home position; "
                    "use frame 3 (relative altitude) or add the home item"
                )
            rel = alt - home[2]
        else:
            raise MissionFileError(
                f"{src}: {r.where}: frame {r.frame} not supported; use 3 (GLOBAL_RELATIVE_ALT) or 0 (GLOBAL)"
            )
        if max_altitude_m is not None and rel > max_altitude_m + 1e-9:
            raise MissionFileError(
                f"{src}: {r.where}: altitude {rel:g} m is above the surface; underwater missions use "
                "negative altitudes (altitude = -depth)"
            )
        hold = p1 if math.isfinite(p1) and p1 > 0 else 0.0
        if r.command == NAV_LOITER_TIME and hold <= 0:
            raise MissionFileError(f"{src}: {r.where}: NAV_LOITER_TIME needs a time > 0 s in param1")
        accept = p2 if r.command == NAV_WAYPOINT and math.isfinite(p2) and p2 > 0 else None
        yaw = p4 if math.isfinite(p4) else None
        waypoints.append(Waypoint(lat, lon, -rel, speed, accept, hold, yaw))
    if not waypoints:
        raise MissionFileError(f"{src}: no waypoints; add at least one NAV_WAYPOINT item")
    return Mission(src, kind, waypoints, home, notes)


def parse_plan(text: str, src: str = "<plan>", max_altitude_m: float | None = 0.0) -> Mission:
    """Parse QGroundControl .plan JSON (fileType "Plan", mission.items of SimpleItem)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise MissionFileError(
            f"{src}: not valid JSON (line {e.lineno} column {e.colno}: {e.msg}); "
            "save it again from QGroundControl"
        ) from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f'{src}: not a QGroundControl plan (no "fileType": "Plan" at the top)')
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionFileError(f'{src}: plan has no "mission": {{"items": [...]}} list')
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        if not (isinstance(hp, list) and len(hp) == 3):
            raise MissionFileError(f"{src}: plannedHomePosition must be [lat, lon, alt], got {hp!r}")
        home = tuple(_num(v, "plannedHomePosition", "home", src) for v in hp)
    raws: list[_Raw] = []
    for i, it in enumerate(mission["items"], start=1):
        where = f"item {i}"
        if not isinstance(it, dict):
            raise MissionFileError(f"{src}: {where}: expected an object, got {type(it).__name__}")
        if it.get("type", "SimpleItem") != "SimpleItem":
            kind = it.get("complexItemType", it.get("type"))
            raise MissionFileError(
                f"{src}: {where}: {kind} items are not supported; convert it to waypoints in QGroundControl"
            )
        if "command" not in it or "params" not in it:
            raise MissionFileError(f'{src}: {where}: needs "command" and "params"')
        cmd = it["command"]
        if isinstance(cmd, bool) or not isinstance(cmd, int):
            raise MissionFileError(f"{src}: {where}: command must be an integer, got {cmd!r}")
        params = it["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{src}: {where}: params must be a list of 7 numbers")
        vals = tuple(_num(v, f"param{k + 1}", where, src) for k, v in enumerate(params))
        frame = it.get("frame", FRAME_REL)
        if isinstance(frame, bool) or not isinstance(frame, int):
            raise MissionFileError(f"{src}: {where}: frame must be an integer, got {frame!r}")
        raws.append(_Raw(where, frame, cmd, vals))
    return _interpret(raws, src, "plan", home, max_altitude_m)


def parse_wpl(text: str, src: str = "<wpl>", max_altitude_m: float | None = 0.0) -> Mission:
    """Parse a ``QGC WPL 110`` file: tab (or space) separated
    ``seq current frame command p1 p2 p3 p4 lat lon alt autocontinue``; item 0 is home."""
    lines = [(n, ln.strip()) for n, ln in enumerate(text.splitlines(), start=1)]
    lines = [(n, ln) for n, ln in lines if ln and not ln.startswith("#")]
    if not lines or lines[0][1] != WPL_HEADER:
        got = lines[0][1][:40] if lines else "an empty file"
        raise MissionFileError(f"{src}: first line must be {WPL_HEADER!r}, got {got!r}")
    home = None
    raws: list[_Raw] = []
    for n, ln in lines[1:]:
        where = f"line {n}"
        cols = ln.split()
        if len(cols) != 12:
            raise MissionFileError(
                f"{src}: {where}: expected 12 columns (seq current frame command p1 p2 p3 p4 lat lon alt "
                f"autocontinue), got {len(cols)}"
            )
        try:
            seq, _cur, frame, cmd = (int(c) for c in cols[:4])
            vals = tuple(float(c) for c in cols[4:11])
        except ValueError:
            raise MissionFileError(f"{src}: {where}: a column is not a number: {ln[:60]!r}") from None
        if seq != len(raws) + (1 if home is not None else 0):
            raise MissionFileError(f"{src}: {where}: sequence number {seq} out of order")
        if seq == 0:
            home = (vals[4], vals[5], vals[6])
            continue
        raws.append(_Raw(f"{where} (item {seq})", frame, cmd, vals))
    return _interpret(raws, src, "wpl", home, max_altitude_m)


def load_mission(path: str | Path, max_altitude_m: float | None = 0.0) -> Mission:
    """Read and parse a .plan (JSON) or WPL file, chosen by content. ``max_altitude_m``: highest allowed
    relative altitude (0 = the surface, for underwater vehicles; None = no check)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MissionFileError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    stripped = text.lstrip()
    if stripped.startswith("QGC WPL"):
        return parse_wpl(text, str(path), max_altitude_m)
    if stripped.startswith("{") or p.suffix == ".plan":
        return parse_plan(text, str(path), max_altitude_m)
    raise MissionFileError(
        f"{path}: neither a QGroundControl .plan (JSON) nor a {WPL_HEADER!r} waypoint file"
    )


def bundled_missions() -> dict[str, Path]:
    """Sample missions shipped in hil/missions: name (file stem) -> path."""
    d = Path(__file__).parent
    return {p.stem: p for p in sorted(d.glob("*")) if p.suffix in (".plan", ".waypoints", ".txt")}


def resolve_mission(name_or_path: str) -> Path:
    """A file path, or the name of a bundled sample (e.g. 'square'). Raises MissionFileError."""
    p = Path(name_or_path)
    if p.exists():
        return p
    found = bundled_missions()
    if name_or_path in found:
        return found[name_or_path]
    raise MissionFileError(
        f"{name_or_path}: no such file and no bundled mission of that name; bundled: {', '.join(found)}"
    )
