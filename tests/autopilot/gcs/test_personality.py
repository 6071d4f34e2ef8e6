import math

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import get_personality, px4_custom_mode
from autopilot.types import Mode


def test_px4_custom_mode_layout():
    # main << 16 | sub << 24 (px4_custom_mode.h): AUTO.MISSION = main 4, sub 4
    assert px4_custom_mode(4, 4) == 0x04040000
    px4 = get_personality("px4")
    assert px4.autopilot == M.MAV_AUTOPILOT_PX4
    assert px4.encode(Mode.MISSION) == 0x04040000
    assert px4.encode(Mode.DEPTH_HOLD) == 2 << 16
    assert px4.decode(3 << 16) is Mode.POSITION_HOLD
    assert px4.decode(0x7F << 16) is None


@pytest.mark.parametrize("name", ["px4", "ardusub"])
def test_decode_encode_round_trip(name):
    p = get_personality(name)
    for cm, mode in p.decode_table.items():
        assert p.encode(mode) == cm
    for mode in Mode:  # every internal mode has some wire form
        assert p.decode(p.encode(mode)) is not None


def test_names_match_pymavlink():
    """The names MAVProxy/pymavlink show for our custom_mode words are the ones we mean."""
    sub = get_personality("ardusub")
    names = mavutil.mode_mapping_bynumber(M.MAV_TYPE_SUBMARINE)
    assert names[sub.encode(Mode.DEPTH_HOLD)] == "ALT_HOLD"
    assert names[sub.encode(Mode.POSITION_HOLD)] == "POSHOLD"
    assert names[sub.encode(Mode.MANUAL)] == "MANUAL"
    px4 = get_personality("px4")
    hb = M.MAVLink_heartbeat_message(
        M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_PX4, 1, px4.encode(Mode.MISSION), 3, 3
    )
    assert mavutil.mode_string_v10(hb) == "MISSION"


def test_decode_command_rejects_bad_numbers():
    px4 = get_personality("px4")
    assert px4.decode_command(4, 4) is Mode.MISSION
    assert px4.decode_command(1, math.nan) is Mode.MANUAL  # unused sub mode may be NaN
    for bad in [(math.nan, 0), (4.5, 4), (-1, 0), (300, 0), (4, 1e9), (99, 0)]:
        assert px4.decode_command(*bad) is None
    sub = get_personality("ardusub")
    assert sub.decode_command(2, math.nan) is Mode.DEPTH_HOLD
    assert sub.decode_command(5, 0) is None  # ArduSub has no mode 5
    assert sub.decode_command(math.inf, 0) is None


def test_unknown_personality():
    with pytest.raises(ValueError, match="unknown personality"):
        get_personality("betaflight")
