"""hil.hardware.can_links: CAN interfaces from iproute2's JSON and from sysfs, and the line each gets.

The JSON below has the shape `ip -details -statistics -json link show` prints for a gs_usb adapter, a vcan
and an ethernet link (iproute2's ip/iplink_can.c names the fields: state, berr_counter, restart_ms,
bittiming.bitrate); this machine has no CAN controller, so the real `ip` run here shows the "none" path.
"""

from __future__ import annotations

import json

import pytest

from bridge.can import socketcan_available
from hil.hardware.can_links import CanIface, check_can_interfaces, from_sysfs, judge, parse_ip_json
from hil.hardware.check import FAIL, OK, WARN


def _can(name="can0", up=True, state="ERROR-ACTIVE", bitrate=1000000, restart_ms=100, berr=(0, 0)):
    flags = ["NOARP", "UP", "LOWER_UP", "ECHO"] if up else ["NOARP", "ECHO"]
    data = {"ctrlmode": ["ONE-SHOT"], "state": state, "berr_counter": {"tx": berr[0], "rx": berr[1]},
            "restart_ms": restart_ms,
            "bittiming": {"bitrate": bitrate, "sample_point": "0.875", "tq": 62, "prop_seg": 6,
                          "phase_seg1": 7, "phase_seg2": 2, "sjw": 1}, "clock": 48000000}  # fmt: skip
    return {"ifindex": 5, "ifname": name, "flags": flags, "mtu": 16, "operstate": "UP" if up else "DOWN",
            "link_type": "can", "linkinfo": {"info_kind": "can", "info_data": data}}  # fmt: skip


IP_JSON = json.dumps(
    [
        {"ifindex": 1, "ifname": "eth0", "flags": ["UP"], "link_type": "ether", "operstate": "UP"},
        _can(),
        {
            "ifindex": 6,
            "ifname": "vcan0",
            "flags": ["NOARP", "UP", "LOWER_UP"],
            "link_type": "can",
            "operstate": "UNKNOWN",
            "linkinfo": {"info_kind": "vcan"},
        },
    ]
)


def test_parse_keeps_only_can_links():
    got = parse_ip_json(IP_JSON)
    assert [(i.name, i.kind, i.up) for i in got] == [("can0", "can", True), ("vcan0", "vcan", True)]
    can0 = got[0]
    assert (can0.state, can0.bitrate, can0.berr, can0.restart_ms) == ("ERROR-ACTIVE", 1000000, (0, 0), 100)


@pytest.mark.parametrize(
    ("link", "level", "says"),
    [
        (_can(), OK, "ERROR-ACTIVE, 1000000 bit/s, berr tx 0 rx 0, restart-ms 100"),
        (_can(bitrate=500000), WARN, "our ESCs run at 1000000 bit/s"),
        (_can(state="BUS-OFF", berr=(255, 0)), FAIL, "sends nothing"),
        (_can(state="ERROR-PASSIVE", berr=(130, 2)), WARN, "errors on the bus"),
        (_can(restart_ms=0), WARN, "after a bus-off it stays off"),
        (_can(up=False), WARN, "down: sudo ip link set can0 up type can bitrate 1000000"),
    ],
)
def test_each_state_gets_its_level(link, level, says):
    (iface,) = parse_ip_json(json.dumps([link]))
    c = judge(iface, needed=False)
    assert c.level == level and says in c.text, c


def test_a_needed_interface_that_is_down_fails():
    (iface,) = parse_ip_json(json.dumps([_can(up=False)]))
    assert judge(iface, needed=True).level == FAIL
    assert judge(CanIface("vcan0", "vcan", True, None, None, None, None, None), True).level == OK


def test_sysfs_fallback(tmp_path):
    for name, kind, flags in (("can0", 280, "0x40"), ("can1", 280, "0x1003"), ("eth0", 1, "0x1003")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "type").write_text(f"{kind}\n")
        (tmp_path / name / "flags").write_text(f"{flags}\n")
    got = from_sysfs(str(tmp_path))
    assert [(i.name, i.up, i.bitrate) for i in got] == [("can0", False, None), ("can1", True, None)]
    assert "bitrate unknown" in judge(got[1], needed=False).text


def test_this_machine_never_crashes_and_names_a_missing_interface():
    lines = check_can_interfaces(("can9",))
    assert lines[0].name == "CAN can9" and lines[0].level == FAIL and "no such interface" in lines[0].text


@pytest.mark.vcan
def test_vcan0_is_seen_up():
    ok, reason = socketcan_available("vcan0")
    if not ok:
        pytest.skip(reason)
    lines = {c.name: c for c in check_can_interfaces(("vcan0",))}
    assert lines["CAN vcan0"].level == OK and "vcan, up" in lines["CAN vcan0"].text
