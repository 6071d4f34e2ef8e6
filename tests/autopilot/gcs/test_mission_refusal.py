"""A depth/pitch law (l1, ansf: they control Z and M only) refuses a horizontal mission at upload with a
MISSION_ACK error and a STATUSTEXT naming the items, and MISSION mode is refused for one already stored; a
vertical mission is accepted. The real AutopilotCore installs the check in its Commander."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.commander import Commander
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.gcs.mission_protocol import MissionProtocol
from autopilot.types import Mode
from common.geo import DEFAULT_ORIGIN
from tests.autopilot.gcs.test_mission_protocol import item, upload
from vehicles.model import load_vehicle


def _item_at(seq, n, e, depth):
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)
    return item(seq, x=round(lat * 1e7), y=round(lon * 1e7), z=-depth, p2=0.3)


def _core(controller):
    return AutopilotCore(load_vehicle("ac-rov"), Commander(), CoreConfig(controller=controller))


def test_depth_pitch_law_refuses_a_horizontal_mission_at_upload():
    for law in ("l1", "ansf"):
        core = _core(law)
        mp = MissionProtocol(core.commander)
        ack = upload(mp, [_item_at(0, 0, 0, 1), _item_at(1, 3, 0, 1), _item_at(2, 3, 3, 1)])
        assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ERROR
        assert core.commander.mission == []  # nothing stored
        (text,) = mp.notices
        assert "this vehicle cannot move horizontally" in text and "items 1, 2" in text and law in text
        # a dive in place is fine
        ack = upload(mp, [_item_at(0, 0, 0, 1), _item_at(1, 0, 0, 2)])
        assert ack.type == M.MAV_MISSION_ACCEPTED and len(core.commander.mission) == 2


def test_mission_mode_refused_when_the_stored_mission_is_horizontal():
    core = _core("pid")  # pid controls all six: accepted
    mp = MissionProtocol(core.commander)
    assert upload(mp, [_item_at(0, 0, 0, 1), _item_at(1, 3, 0, 1)]).type == M.MAV_MISSION_ACCEPTED
    core.set_controller("l1")
    ok, why = core.commander.set_mode(Mode.MISSION)
    assert not ok and "cannot move horizontally" in why and core.commander.mode is not Mode.MISSION
