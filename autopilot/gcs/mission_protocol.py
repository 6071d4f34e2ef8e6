"""MAVLink mission micro-service (vehicle side): upload, download, clear, set current.

A pure state machine: `handle(msg, now)` and `tick(now)` return the MAVLink messages to send (pymavlink
message objects, the server packs them). Only the plan (MAV_MISSION_TYPE_MISSION) is stored; fence and
rally accept an empty list and answer MAV_MISSION_UNSUPPORTED otherwise. An upload is staged: the stored
mission is replaced only when the last item arrived and every item was valid, so a partial or invalid
upload leaves the old mission in place. Item x/y are lat/lon degE7 (global frames); z is altitude in m
(negative = below the surface, depth = -z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.commander import Commander
from autopilot.gcs.mission_store import MissionStore
from autopilot.guidance.mission_items import MissionItem

M = mavlink
MISSION = M.MAV_MISSION_TYPE_MISSION
ALL_TYPES = M.MAV_MISSION_TYPE_ALL

GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
DO_FRAMES = GLOBAL_FRAMES | {M.MAV_FRAME_MISSION}
NAV_WITH_POSITION = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_TAKEOFF,
    }
)
NAV_NO_POSITION = frozenset({M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_DELAY})
DO_COMMANDS = frozenset(
    {
        M.MAV_CMD_DO_CHANGE_SPEED,
        M.MAV_CMD_DO_JUMP,
        M.MAV_CMD_DO_SET_HOME,
        M.MAV_CMD_CONDITION_DELAY,
        M.MAV_CMD_CONDITION_YAW,
        M.MAV_CMD_DO_GRIPPER,  # payload release (param2 = GRIPPER_ACTION_RELEASE)
        M.MAV_CMD_DO_SET_SERVO,  # payload release when mapped (PLD_SERVO)
    }
)
SUPPORTED_COMMANDS = NAV_WITH_POSITION | NAV_NO_POSITION | DO_COMMANDS

MAX_ITEMS = 1000
MIN_ALT_M = -11000.0  # deepest ocean
MAX_ALT_M = 1000.0


def validate_item(item: MissionItem, count: int) -> int:
    """MAV_MISSION_RESULT for one item of a plan of `count` items (MAV_MISSION_ACCEPTED when fine)."""
    if item.command not in SUPPORTED_COMMANDS:
        return M.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_WITH_POSITION:
        if item.frame not in GLOBAL_FRAMES:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        if not -90e7 <= item.x <= 90e7:
            return M.MAV_MISSION_INVALID_PARAM5_X
        if not -180e7 <= item.y <= 180e7:
            return M.MAV_MISSION_INVALID_PARAM6_Y
        if not (math.isfinite(item.z) and MIN_ALT_M <= item.z <= MAX_ALT_M):
            return M.MAV_MISSION_INVALID_PARAM7
        if item.param1 < 0 or math.isinf(item.param1):  # hold / loiter time s (NaN tolerated = 0)
            return M.MAV_MISSION_INVALID_PARAM1
        if item.param2 < 0 or math.isinf(item.param2):  # acceptance radius m
            return M.MAV_MISSION_INVALID_PARAM2
        return M.MAV_MISSION_ACCEPTED
    if item.frame not in DO_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command == M.MAV_CMD_DO_CHANGE_SPEED:
        speed = item.param2
        if not math.isfinite(speed) or (speed <= 0 and speed != -1) or speed > 20:
            return M.MAV_MISSION_INVALID_PARAM2
    elif item.command == M.MAV_CMD_DO_JUMP:
        if not (math.isfinite(item.param1) and 0 <= item.param1 < count and item.param1.is_integer()):
            return M.MAV_MISSION_INVALID_PARAM1
    elif item.command in (M.MAV_CMD_NAV_DELAY, M.MAV_CMD_CONDITION_DELAY):
        if not math.isfinite(item.param1) or item.param1 < -1:
            return M.MAV_MISSION_INVALID_PARAM1
    return M.MAV_MISSION_ACCEPTED


def item_from_msg(msg) -> MissionItem:
    """MissionItem from MISSION_ITEM_INT, or from the old float MISSION_ITEM (x/y degrees -> degE7)."""
    if msg.get_type() == "MISSION_ITEM_INT":
        x, y = int(msg.x), int(msg.y)
    else:
        x, y = _deg_to_e7(msg.x, msg.frame), _deg_to_e7(msg.y, msg.frame)
    return MissionItem(
        seq=msg.seq,
        frame=msg.frame,
        command=msg.command,
        current=msg.current,
        autocontinue=msg.autocontinue,
        param1=msg.param1,
        param2=msg.param2,
        param3=msg.param3,
        param4=msg.param4,
        x=x,
        y=y,
        z=float(msg.z),
        mission_type=msg.mission_type,
    )


def _deg_to_e7(v: float, frame: int) -> int:
    if not math.isfinite(v):
        return 2**31 - 1  # out of any valid range: validation answers INVALID_PARAM5_X / 6_Y
    scale = 1e7 if frame in GLOBAL_FRAMES else 1e4
    return int(max(min(round(v * scale), 2**31 - 1), -(2**31)))


def _item_fields(item: MissionItem, target: tuple[int, int], current: bool, scale: float | None) -> tuple:
    """MISSION_ITEM(_INT)'s fields in wire order; scale None keeps x, y as integers (the _INT form)."""
    x, y = (item.x, item.y) if scale is None else (item.x * scale, item.y * scale)
    return (
        target[0],
        target[1],
        item.seq,
        item.frame,
        item.command,
        int(current),
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x,
        y,
        item.z,
        item.mission_type,
    )


def item_int_msg(item: MissionItem, target: tuple[int, int], current: bool):
    return M.MAVLink_mission_item_int_message(*_item_fields(item, target, current, None))


def item_float_msg(item: MissionItem, target: tuple[int, int], current: bool):
    scale = 1e-7 if item.frame in GLOBAL_FRAMES else 1e-4
    return M.MAVLink_mission_item_message(*_item_fields(item, target, current, scale))


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    mission_type: int
    items: list[MissionItem] = field(default_factory=list)
    last_request: float = 0.0
    retries: int = 0


@dataclass
class MissionStats:
    uploads_ok: int = 0
    uploads_rejected: int = 0
    uploads_timed_out: int = 0
    downloads: int = 0


class MissionProtocol:
    """Vehicle side of the mission protocol over one Commander's mission."""

    def __init__(
        self,
        commander: Commander,
        retry_interval_s: float = 0.5,
        max_retries: int = 5,
        store: MissionStore | None = None,
    ) -> None:
        self.commander = commander
        self.store = store  # the mission is saved there (atomically) whenever an upload or clear changes it
        self.retry_interval_s = retry_interval_s
        self.max_retries = max_retries
        self.upload: _Upload | None = None
        self.stats = MissionStats()
        self.notices: list[str] = []  # one-line texts for STATUSTEXT, drained by the server

    # --- entry points --------------------------------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        """Messages to send in answer to one received mission message (others return [])."""
        t = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if t == "MISSION_COUNT":
            return self._on_count(msg, src, now)
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, src, now)
        if t == "MISSION_REQUEST_LIST":
            return self._on_request_list(msg, src)
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(msg, src)
        if t == "MISSION_CLEAR_ALL":
            return self._on_clear(msg, src)
        if t == "MISSION_SET_CURRENT":
            return self.set_current(int(msg.seq))
        return []  # MISSION_ACK from the client ends a download: nothing to do

    def tick(self, now: float) -> list:
        """Resend the pending item request, or give up on a stalled upload (old mission kept)."""
        up = self.upload
        if up is None or now - up.last_request < self.retry_interval_s:
            return []
        if up.retries >= self.max_retries:
            self.upload = None
            self.stats.uploads_timed_out += 1
            self.notices.append(f"Mission upload timed out at item {len(up.items)}/{up.count}")
            return [self._ack(up.partner, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]
        up.retries += 1
        up.last_request = now
        return [self._request(up)]

    def set_current(self, seq: int) -> list:
        ok, reason = self.commander.set_mission_current(seq)
        if not ok:
            self.notices.append(f"Set current denied: {reason}")
        return [self.mission_current_msg()]

    def mission_current_msg(self):
        c = self.commander
        return M.MAVLink_mission_current_message(c.mission_current, len(c.mission), c.mission_state(), 0)

    # --- upload ----------------------------------------------------------------------------------------
    def _on_count(self, msg, src, now: float) -> list:
        mtype = msg.mission_type
        if mtype not in (MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
            return [self._ack(src, M.MAV_MISSION_UNSUPPORTED, mtype)]
        if mtype != MISSION:
            code = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
            return [self._ack(src, code, mtype)]
        if msg.count > MAX_ITEMS:
            self.stats.uploads_rejected += 1
            return [self._ack(src, M.MAV_MISSION_NO_SPACE, mtype)]
        if msg.count == 0:
            self.upload = None
            self._replace([])
            self.stats.uploads_ok += 1
            return [self._ack(src, M.MAV_MISSION_ACCEPTED, mtype)]
        self.upload = _Upload(src, msg.count, mtype, last_request=now)
        return [self._request(self.upload)]

    def _on_item(self, msg, src, now: float) -> list:
        up = self.upload
        if up is None or src != up.partner:
            return []  # late duplicate or someone else's: ignore
        if msg.mission_type != up.mission_type:
            return [self._request(up)]
        expected = len(up.items)
        if msg.seq != expected:
            if msg.seq < expected:  # a duplicate after a resend: ask again for the one we need
                up.last_request = now
                return [self._request(up)]
            return [self._fail(up, M.MAV_MISSION_INVALID_SEQUENCE, f"item {msg.seq}, expected {expected}")]
        item = item_from_msg(msg)
        code = validate_item(item, up.count)
        if code != M.MAV_MISSION_ACCEPTED:
            name = M.enums["MAV_MISSION_RESULT"][code].name
            return [self._fail(up, code, f"item {msg.seq} (cmd {item.command}, frame {item.frame}): {name}")]
        up.items.append(item)
        up.retries = 0
        up.last_request = now
        if len(up.items) < up.count:
            return [self._request(up)]
        why = self.commander.check_mission(up.items)  # e.g. a depth/pitch law and a horizontal mission
        if why:
            return [self._fail(up, M.MAV_MISSION_ERROR, why)]
        self.upload = None
        self._replace(up.items)
        self.stats.uploads_ok += 1
        return [self._ack(up.partner, M.MAV_MISSION_ACCEPTED, up.mission_type)]

    def _replace(self, items: list[MissionItem]) -> None:
        """The new mission in force, and on disk when there is a store (a failed write is announced)."""
        self.commander.replace_mission(items)
        if self.store is not None:
            try:
                self.store.save(items)
            except OSError as exc:
                self.notices.append(f"Mission store failed: {exc.strerror or exc}")

    def _fail(self, up: _Upload, code: int, why: str):
        self.upload = None
        self.stats.uploads_rejected += 1
        self.notices.append(f"Mission rejected: {why}")
        return self._ack(up.partner, code, up.mission_type)

    def _request(self, up: _Upload):
        return M.MAVLink_mission_request_int_message(
            up.partner[0], up.partner[1], len(up.items), up.mission_type
        )

    # --- download / clear -----------------------------------------------------------------------------
    def _on_request_list(self, msg, src) -> list:
        mtype = msg.mission_type
        count = len(self.commander.mission) if mtype == MISSION else 0
        if mtype == MISSION:
            self.stats.downloads += 1
        return [M.MAVLink_mission_count_message(src[0], src[1], count, mtype)]

    def _on_request(self, msg, src) -> list:
        mission = self.commander.mission if msg.mission_type == MISSION else []
        if not 0 <= msg.seq < len(mission):
            return [self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)]
        item = mission[msg.seq]
        current = msg.seq == self.commander.mission_current
        if msg.get_type() == "MISSION_REQUEST_INT":
            return [item_int_msg(item, src, current)]
        return [item_float_msg(item, src, current)]

    def _on_clear(self, msg, src) -> list:
        mtype = msg.mission_type
        if mtype in (MISSION, ALL_TYPES):
            self.upload = None
            self._replace([])
        elif mtype not in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
            return [self._ack(src, M.MAV_MISSION_UNSUPPORTED, mtype)]
        return [self._ack(src, M.MAV_MISSION_ACCEPTED, mtype)]

    @staticmethod
    def _ack(target: tuple[int, int], code: int, mission_type: int):
        return M.MAVLink_mission_ack_message(target[0], target[1], code, mission_type)
