"""The DroneCAN nodes on a bus: listen (passively, sending nothing) for NodeStatus and esc.Status for a few
seconds and compare with the ESC nodes the vehicle file expects.

NodeStatus comes at least once a second from every node (DroneCAN's rule, and our ESC nodes' 1 Hz), so the
default 3 s listen sees each node two or three times. Per node: health, mode, uptime and, for an ESC, its
esc.Status rate (our nodes send 20 Hz). The autopilot's ESC failsafe calls an ESC lost after 1 s without an
esc.Status (esc_timeout_s, autopilot/failsafe/monitor.py), so an expected ESC heard without esc.Status, or
not heard at all, is FAIL, and one below 5 Hz (under five Status per timeout: one lost burst trips it) is
WARN; a node in health WARNING is WARN, ERROR or CRITICAL is FAIL.
"""

from __future__ import annotations

import time
from collections import Counter

from bridge.can import CanBusError
from bridge.dronecan.port import ESC_STATUS, DroneCanPort, NodeMonitor
from hil.hardware.check import FAIL, OK, WARN, Check
from vehicles import load

LISTEN_S = 3.0  # NodeStatus >= 1 Hz: two or three of each node
MIN_STATUS_HZ = 5.0  # five esc.Status per 1 s ESC timeout of the failsafe (module docstring)
HEALTH = {0: "OK", 1: "WARNING", 2: "ERROR", 3: "CRITICAL"}
MODE = {0: "OPERATIONAL", 1: "INITIALIZATION", 2: "MAINTENANCE", 3: "SOFTWARE_UPDATE", 7: "OFFLINE"}


def expected_escs(vehicle: str | None) -> dict[int, int]:
    """node id -> esc_index of the vehicle file's thrusters (empty without a vehicle)."""
    if not vehicle:
        return {}
    return {int(t.node_id): int(t.esc_index) for t in load(vehicle).thrusters}


def listen(spec: str, listen_s: float) -> tuple[NodeMonitor, Counter, dict[str, int]]:
    """NodeStatus per node and esc.Status counts per (node id, esc_index) heard on `spec` in `listen_s`."""
    port = DroneCanPort(spec, node_id=None, name="org.hilstack.doctor")
    mon = NodeMonitor(port, query_info=False)
    esc: Counter = Counter()
    port.subscribe(
        ESC_STATUS, lambda tr, now: esc.update([(int(tr.source_node_id), int(tr.payload.esc_index))])
    )
    try:
        end = time.monotonic() + listen_s
        while (now := time.monotonic()) < end:
            port.poll(now)
            port.bus.wait(min(0.05, end - now))
        return mon, esc, dict(port.counters)
    finally:
        port.close()


def judge(
    nodes: dict, esc: Counter, listen_s: float, expected: dict[int, int], vehicle: str | None
) -> list[Check]:
    out = []
    for nid in sorted(set(nodes) | {n for n, _ in esc}):
        e = nodes.get(nid)
        rates = {i: c / listen_s for (n, i), c in esc.items() if n == nid}
        what = f"ESC {expected[nid]}" if nid in expected else ("ESC" if rates else "node")
        parts = []
        if e is not None:
            parts.append(
                f"health {HEALTH.get(e.health, e.health)}, mode {MODE.get(e.mode, e.mode)}, up {e.uptime_s} s"
            )
        else:
            parts.append("no NodeStatus")
        parts += [f"esc.Status[{i}] {r:.1f} Hz" for i, r in sorted(rates.items())]
        level = OK
        if e is None or e.health == 1 or (rates and min(rates.values()) < MIN_STATUS_HZ):
            level = WARN
        if (e is not None and e.health >= 2) or (nid in expected and not rates):
            level = FAIL
            if not rates:
                parts.append("no esc.Status: the ESC failsafe will call it lost")
        out.append(Check(f"CAN node {nid} ({what})", level, ", ".join(parts)))
    missing = sorted(n for n in expected if n not in nodes and all(k != n for k, _ in esc))
    if expected:
        seen = len(expected) - len(missing)
        if missing:
            names = ", ".join(f"node {n} (ESC {expected[n]})" for n in missing)
            out.append(
                Check(
                    "CAN ESC nodes",
                    FAIL,
                    f"{seen}/{len(expected)} of {vehicle} heard; missing {names}: power, wiring, node id?",
                )
            )
        else:
            out.append(
                Check("CAN ESC nodes", OK, f"{seen}/{len(expected)} of {vehicle} heard in {listen_s:g} s")
            )
    elif not nodes and not esc:
        out.append(
            Check("CAN nodes", WARN, f"none heard in {listen_s:g} s: ESC power on? bitrate? termination?")
        )
    return out


def check_can_nodes(spec: str, listen_s: float = LISTEN_S, vehicle: str | None = None) -> list[Check]:
    """Listen on `spec` (bridge.can.open_bus syntax) and judge what is heard against `vehicle`'s ESCs."""
    try:
        expected = expected_escs(vehicle)
    except Exception as e:  # a bad vehicle name/file: VehicleFileError, one line
        return [Check(f"vehicle {vehicle}", FAIL, str(e).splitlines()[0])]
    try:
        mon, esc, counters = listen(spec, listen_s)
    except (CanBusError, OSError, ValueError) as e:
        return [Check(f"CAN bus {spec}", FAIL, f"cannot open: {str(e).splitlines()[0]}")]
    bad = counters.get("bad_frames", 0)
    head = Check(
        f"CAN bus {spec}", WARN if bad else OK, f"listened {listen_s:g} s, passive; {bad} bad frames"
    )
    return [head, *judge(mon.nodes, esc, listen_s, expected, vehicle)]
