"""Mission file parsers (hil.missions.files): .plan JSON and QGC WPL 110 text, and their one-line errors."""

from __future__ import annotations

import json
import math

import pytest

from common.geo import DEFAULT_ORIGIN
from hil.missions.files import (
    MissionFileError,
    bundled_missions,
    load_mission,
    parse_plan,
    parse_wpl,
    resolve_mission,
)

LAT, LON = 63.4389, 10.3990


def plan_doc(items, home=(LAT, LON, 0.0)) -> dict:
    return {"fileType": "Plan", "version": 1, "mission": {"items": items, "plannedHomePosition": list(home)}}


def wp(lat, lon, alt, frame=3, accept=0.0, hold=0.0, cmd=16) -> dict:
    return {
        "type": "SimpleItem",
        "command": cmd,
        "frame": frame,
        "params": [hold, accept, 0, None, lat, lon, alt],
    }


def speed(v) -> dict:
    return {"type": "SimpleItem", "command": 178, "frame": 2, "params": [1, v, -1, 0, 0, 0, 0]}


def test_plan_waypoints_depths_and_speed():
    doc = plan_doc([wp(LAT, LON, -1.0), speed(0.3), wp(LAT + 1e-5, LON, -2.5, accept=0.7, hold=4)])
    m = parse_plan(json.dumps(doc), "t.plan")
    assert m.kind == "plan" and len(m) == 2
    a, b = m.waypoints
    assert a.depth_m == pytest.approx(1.0) and a.speed_m_s is None and a.acceptance_m is None
    assert b.depth_m == pytest.approx(2.5) and b.speed_m_s == pytest.approx(0.3)
    assert b.acceptance_m == pytest.approx(0.7) and b.hold_s == pytest.approx(4.0)
    assert b.yaw_deg is None  # QGC's null param4 = "no yaw"
    assert m.home == (LAT, LON, 0.0)


def test_plan_amsl_frame_uses_home_altitude():
    doc = plan_doc([wp(LAT, LON, 8.0, frame=0)], home=(LAT, LON, 10.0))
    assert parse_plan(json.dumps(doc)).waypoints[0].depth_m == pytest.approx(2.0)


def test_mavsdk_items_carry_relative_altitude_and_defaults():
    m = parse_plan(json.dumps(plan_doc([wp(LAT, LON, -2.0), speed(0.4), wp(LAT, LON + 1e-5, -1.0)])))
    items = m.to_mavsdk(default_speed_m_s=0.25, default_acceptance_m=0.6)
    assert [i.relative_altitude_m for i in items] == [-2.0, -1.0]
    assert items[0].speed_m_s == pytest.approx(0.25) and items[1].speed_m_s == pytest.approx(0.4)
    assert items[0].acceptance_radius_m == pytest.approx(0.6)
    assert math.isnan(items[0].loiter_time_s)


def test_wire_items_insert_speed_changes():
    m = parse_plan(json.dumps(plan_doc([speed(0.4), wp(LAT, LON, -2.0), wp(LAT, LON + 1e-5, -1.0)])))
    items = m.to_mission_items()
    assert [i.command for i in items] == [178, 16, 16]
    assert [i.seq for i in items] == [0, 1, 2]
    assert items[1].x == round(LAT * 1e7) and items[1].z == pytest.approx(-2.0) and items[1].frame == 6


def wpl(*rows, header="QGC WPL 110") -> str:
    return "\n".join([header, *("\t".join(str(c) for c in r) for r in rows)]) + "\n"


HOME = (0, 1, 0, 16, 0, 0, 0, 0, LAT, LON, 0.0, 1)


def test_wpl_skips_home_and_reads_items():
    text = wpl(
        HOME,
        (1, 0, 3, 16, 0, 0.5, 0, 0, LAT + 1e-5, LON, -1.5, 1),
        (2, 0, 3, 19, 5, 0, 0, 0, LAT, LON, -1, 1),
    )
    m = parse_wpl(text, "t.waypoints")
    assert m.kind == "wpl" and len(m) == 2 and m.home == (LAT, LON, 0.0)
    assert m.waypoints[0].depth_m == pytest.approx(1.5) and m.waypoints[0].acceptance_m == pytest.approx(0.5)
    assert m.waypoints[1].hold_s == pytest.approx(5.0)


def test_bundled_missions_all_parse_and_are_near_the_origin(tmp_path):
    found = bundled_missions()
    assert {"square", "lawnmower"} <= set(found)
    for path in found.values():
        m = load_mission(path)
        assert len(m) >= 3
        for w in m.waypoints:
            n, e, _ = DEFAULT_ORIGIN.to_ned(w.lat_deg, w.lon_deg, 0.0)
            assert math.hypot(n, e) < 50 and 0 <= w.depth_m < 10
    assert resolve_mission("square") == found["square"]


@pytest.mark.parametrize(
    "text, needle",
    [
        ("{not json", "not valid JSON (line 1"),
        (json.dumps({"fileType": "Fence"}), "not a QGroundControl plan"),
        (json.dumps({"fileType": "Plan", "mission": {}}), '"items"'),
        (json.dumps(plan_doc([])), "no waypoints"),
        (json.dumps(plan_doc([wp(LAT, LON, -1, cmd=22)])), "item 1: command 22 is not supported"),
        (json.dumps(plan_doc([{"type": "ComplexItem", "complexItemType": "survey"}])), "survey items"),
        (json.dumps(plan_doc([wp(LAT, LON, 5.0)])), "above the surface"),
        (json.dumps(plan_doc([wp(0.0, 0.0, -1)])), "coordinates missing"),
        (json.dumps(plan_doc([wp(95.0, LON, -1)])), "not a place on Earth"),
        (json.dumps(plan_doc([wp(LAT, LON, -1, frame=10)])), "frame 10 not supported"),
        (json.dumps(plan_doc([wp(LAT, LON, "deep")])), "param7 must be a number"),
        (json.dumps(plan_doc([{"command": 16, "params": [0, 0, 0]}])), "list of 7 numbers"),
        (json.dumps(plan_doc([speed(0)])), "speed > 0"),
    ],
)
def test_plan_errors_are_one_line(text, needle):
    with pytest.raises(MissionFileError) as e:
        parse_plan(text, "bad.plan")
    msg = str(e.value)
    assert needle in msg and msg.startswith("bad.plan: ") and "\n" not in msg


@pytest.mark.parametrize(
    "text, needle",
    [
        ("", "first line must be"),
        (wpl(HOME, header="QGC WPL 100"), "first line must be"),
        (wpl(HOME, (1, 0, 3, 16, 0, 0)), "expected 12 columns"),
        (wpl(HOME, (1, 0, 3, 16, 0, 0, 0, 0, "north", LON, -1, 1)), "not a number"),
        (wpl(HOME, (3, 0, 3, 16, 0, 0, 0, 0, LAT, LON, -1, 1)), "out of order"),
        (wpl(HOME), "no waypoints"),
        (wpl(HOME, (1, 0, 0, 16, 0, 0, 0, 0, LAT, LON, 3, 1)), "above the surface"),
    ],
)
def test_wpl_errors_are_one_line(text, needle):
    with pytest.raises(MissionFileError) as e:
        parse_wpl(text, "bad.waypoints")
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_load_mission_refuses_missing_and_unknown_files(tmp_path):
    with pytest.raises(MissionFileError, match="no such file"):
        load_mission(tmp_path / "nope.plan")
    other = tmp_path / "x.txt"
    other.write_text("hello\n")
    with pytest.raises(MissionFileError, match="neither"):
        load_mission(other)
    with pytest.raises(MissionFileError, match="bundled"):
        resolve_mission("no-such-mission")


def test_altitude_check_can_be_disabled_for_aerial_vehicles():
    m = parse_plan(json.dumps(plan_doc([wp(LAT, LON, 20.0)])), max_altitude_m=None)
    assert m.waypoints[0].depth_m == pytest.approx(-20.0)
