"""The HIL link's byte budget per message set (vehicle-sim --hil-profile), measured on the real core and
HilServer: bluerov2-heavy's sensors as the vehicle file sets them, 10 sim s, every byte the server writes
captured and tallied per message type. The figures are those of docs/px4-hitl.md; the bounds are the baud
rates' budgets (baud / 10 bytes per second, 8N1), so a message set that grows past a link fails here.

Run with ``-s`` to print the table."""

from __future__ import annotations

from collections import Counter

import pytest

from bridge.mavlink import endpoint as ep
from bridge.mavlink.codec import MavCodec
from bridge.mavlink.transports.serial import byte_budget
from vehicle_sim.faces.px4_hil import HIL_PROFILES, HilServer
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.model import load_vehicle

SIM_S = 10.0
# the link is "fitted with margin" when the offered load is at most 60 % of the budget: a UART link has no
# retransmission, and the rest covers the bursts of messages that fall due on the same tick, the other
# direction's answers sharing a half-duplex radio, and a HIL_SENSOR rate raised to 400 Hz (x1.6)
MARGIN = 0.6


class _Capture:
    """A serving transport that keeps what the server writes (the bytes a UART would carry)."""

    address, datagram, serves, connects = "HOST:PORT", False, True, False
    connected, connections, disconnects = True, 1, 0

    def __init__(self) -> None:
        self.data = bytearray()

    def serve(self, endpoint):
        return self

    def poll(self, timeout_s: float = 0.0):
        return b"", False

    def send(self, data: bytes) -> bool:
        self.data += data
        return True

    def close(self) -> None:
        pass


def measure(profile: str, navfix_hz: float | None = None, monkeypatch=None) -> dict[str, float]:
    """Bytes per second of each message type the HIL server sends for bluerov2-heavy, and "total"."""
    cap = _Capture()
    monkeypatch.setitem(ep.TRANSPORTS, "capture", cap)
    veh = load_vehicle("bluerov2-heavy")
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    cfg = cfg.with_rates(navfix_hz=navfix_hz)
    core = SimulatorCore(Plant(veh), SensorSuite(cfg, seed=0), len(veh.thrusters))
    hil = HilServer(ep.Endpoint("capture", "x", 0), core.n, cfg.pressure, profile=profile)
    ticks = round(SIM_S / core.period_s)
    for _ in range(ticks):
        frame, truth, due = core.sense()
        hil.send_frame(frame, truth if due else None)
        core.advance()
    sizes: Counter = Counter()
    codec = MavCodec(2, 1)
    for m in codec.decode(bytes(cap.data)):
        sizes[m.get_type()] += len(m.get_msgbuf())
    assert codec.counters.bad_bytes == 0
    out = {k: v / SIM_S for k, v in sizes.items()}
    out["total"] = len(cap.data) / SIM_S
    return out


def test_profiles_are_known_and_a_bad_one_is_refused():
    assert HIL_PROFILES == ("full", "lean")
    with pytest.raises(ValueError, match="full, lean"):
        HilServer(ep.Endpoint("tcp", "127.0.0.1", 0), 8, profile="tiny")


def test_byte_budget_per_profile(monkeypatch):
    full = measure("full", monkeypatch=monkeypatch)
    lean = measure("lean", monkeypatch=monkeypatch)
    lean10 = measure("lean", navfix_hz=10.0, monkeypatch=monkeypatch)  # ODOMETRY at 10 Hz (EKF2's EV limit)
    for name, m in (("full", full), ("lean", lean), ("lean, ODOMETRY 10 Hz", lean10)):
        row = ", ".join(f"{k} {v:.0f}" for k, v in sorted(m.items()) if k != "total")
        print(f"{name}: {m['total']:.0f} B/s = {m['total'] * 10 / 1000:.0f} kbaud ({row})")
    # what each profile carries
    assert {"HIL_SENSOR", "ODOMETRY", "SCALED_PRESSURE", "HIL_STATE_QUATERNION"} <= set(full)
    assert "HIL_STATE_QUATERNION" not in lean and "SCALED_PRESSURE" not in lean
    assert {"HIL_SENSOR", "ODOMETRY", "NAMED_VALUE_INT"} <= set(lean)
    # HIL_SENSOR at 250 Hz is most of it; full is about 25 kB/s (~250 kbaud)
    # (a frame is 10 header + 2 CRC + the 64-byte payload less its trailing zeros: 73-74 bytes)
    assert 250 * 70 < full["HIL_SENSOR"] < 250 * 77
    assert 20_000 < full["total"] < 30_000
    # full fits 921600 with margin, not 115200; lean fits 460800 with margin (ODOMETRY at 10 Hz included)
    assert full["total"] <= MARGIN * byte_budget(921600)
    assert full["total"] > byte_budget(115200)
    assert lean10["total"] <= MARGIN * byte_budget(460800)
    assert lean["total"] < full["total"] - 3000  # the truth stream alone is ~3.5 kB/s
