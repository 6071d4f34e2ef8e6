import math

from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.commander import Commander
from autopilot.gcs.mission_protocol import MissionProtocol
from tests.autopilot.gcs._gcs_wire import wire

FRAME, WP = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT


def item(seq, command=WP, frame=FRAME, x=634389000, y=103990000, z=-3.0, p1=0.0, p2=1.0, mtype=0):
    return wire(
        M.MAVLink_mission_item_int_message(
            1, 1, seq, frame, command, 0, 1, p1, p2, 0, math.nan, x, y, z, mtype
        )
    )


def upload(mp, items, now=0.0):
    out = mp.handle(wire(M.MAVLink_mission_count_message(1, 1, len(items), 0)), now)
    for it in items:
        assert out[-1].get_type() == "MISSION_REQUEST_INT" and out[-1].seq == it.seq
        out = mp.handle(it, now)
    return out[-1]


def test_upload_download_round_trip():
    c = Commander()
    mp = MissionProtocol(c)
    items = [
        item(0),
        wire(
            M.MAVLink_mission_item_int_message(
                1, 1, 1, 2, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1, 0.5, -1, 0, 0, 0, 0, 0
            )
        ),
        item(2, z=-5.0),
    ]
    ack = upload(mp, items)
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ACCEPTED and ack.target_system == 255
    assert [i.z for i in c.mission] == [-3.0, 0.0, -5.0] and c.mission_version == 1
    (count,) = mp.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 0)), 0.0)
    assert count.count == 3
    (got,) = mp.handle(wire(M.MAVLink_mission_request_int_message(1, 1, 2, 0)), 0.0)
    assert (got.x, got.y, got.z, got.command) == (634389000, 103990000, -5.0, WP)
    (old,) = mp.handle(wire(M.MAVLink_mission_request_message(1, 1, 0, 0)), 0.0)  # float MISSION_ITEM
    assert old.get_type() == "MISSION_ITEM" and abs(old.x - 63.4389) < 1e-6
    (bad,) = mp.handle(wire(M.MAVLink_mission_request_int_message(1, 1, 7, 0)), 0.0)
    assert bad.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_invalid_items_keep_old_mission():
    c = Commander()
    mp = MissionProtocol(c)
    upload(mp, [item(0), item(1)])
    before = list(c.mission)
    cases = [
        (dict(x=int(91e7)), M.MAV_MISSION_INVALID_PARAM5_X),
        (dict(y=int(-181e7)), M.MAV_MISSION_INVALID_PARAM6_Y),
        (dict(z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
        (dict(frame=M.MAV_FRAME_BODY_FRD), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (dict(command=M.MAV_CMD_DO_REPEAT_SERVO), M.MAV_MISSION_UNSUPPORTED),
        (dict(p1=-1.0), M.MAV_MISSION_INVALID_PARAM1),
    ]
    for kw, code in cases:
        ack = upload(mp, [item(0), item(1, **kw)])
        assert ack.type == code, kw
        assert c.mission == before
    assert mp.notices  # each rejection explained


def test_partial_upload_times_out_and_keeps_old():
    c = Commander()
    mp = MissionProtocol(c, retry_interval_s=0.5, max_retries=3)
    upload(mp, [item(0)])
    before = list(c.mission)
    mp.handle(wire(M.MAVLink_mission_count_message(1, 1, 3, 0)), 10.0)
    mp.handle(item(0), 10.0)
    sent = []
    t = 10.0
    while mp.upload is not None and t < 20.0:
        t += 0.1
        sent += mp.tick(t)
    assert [m.get_type() for m in sent].count("MISSION_REQUEST_INT") == 3
    assert all(m.seq == 1 for m in sent if m.get_type() == "MISSION_REQUEST_INT")
    assert sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == M.MAV_MISSION_OPERATION_CANCELLED
    assert c.mission == before and mp.stats.uploads_timed_out == 1


def test_fence_rally_clear_and_duplicates():
    c = Commander()
    mp = MissionProtocol(c)
    (ack,) = mp.handle(wire(M.MAVLink_mission_count_message(1, 1, 0, M.MAV_MISSION_TYPE_FENCE)), 0)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == M.MAV_MISSION_TYPE_FENCE
    (ack,) = mp.handle(wire(M.MAVLink_mission_count_message(1, 1, 2, M.MAV_MISSION_TYPE_RALLY)), 0)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == M.MAV_MISSION_TYPE_RALLY
    (cnt,) = mp.handle(wire(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_FENCE)), 0)
    assert cnt.count == 0 and cnt.mission_type == M.MAV_MISSION_TYPE_FENCE
    # a duplicate item (resend) is answered with the request for the one still needed
    mp.handle(wire(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0)
    mp.handle(item(0), 0)
    (req,) = mp.handle(item(0), 0)
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 1
    mp.handle(item(1), 0)
    assert len(c.mission) == 2
    (cur,) = mp.handle(wire(M.MAVLink_mission_set_current_message(1, 1, 1)), 0)
    assert cur.seq == 1 and cur.total == 2 and c.mission_current == 1
    (ack,) = mp.handle(wire(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL)), 0)
    assert ack.type == M.MAV_MISSION_ACCEPTED and c.mission == []
