"""FailsafeMonitor's CAN bus input: refused frames, bus-off and an interface down make every ESC on the bus
lost (masked at once, surfacing for want of thrust authority), a few failures or error frames only warn,
once; recovery gives the thrusters back."""

from __future__ import annotations

import pytest

from autopilot.failsafe.monitor import (
    S_MOTOR_OUTPUTS,
    CanObservation,
    EscObservation,
    FailsafeMonitor,
    FailsafeParams,
    Observation,
)
from autopilot.types import Mode
from vehicles.model import load_vehicle

DT = 0.02  # 50 Hz control steps
FRAMES_PER_STEP = 3  # one 8-ESC RawCommand


@pytest.fixture
def mon():
    return FailsafeMonitor(FailsafeParams(), b_matrix=load_vehicle("bluerov2-heavy").b_matrix)


class Bus:
    """Counts as a bus would: each step FRAMES_PER_STEP frames offered, `refuse` of them refused."""

    def __init__(self) -> None:
        self.ok = self.refused = self.error_frames = 0
        self.state = "ok"

    def step(self, refuse: int = 0) -> CanObservation:
        self.refused += refuse
        self.ok += FRAMES_PER_STEP - refuse
        err = "send: [Errno 105] No buffer space available" if self.refused else ""
        return CanObservation(self.ok, self.refused, self.error_frames, self.state, err)


def run(mon, bus, t0, t1, refuse=lambda t: 0, escs_seen=lambda t: t):
    out, t = [], t0
    while t <= t1 + 1e-9:
        obs = Observation(
            t=t,
            wall=t,
            armed=True,
            mode=Mode.MISSION,
            imu_last=t,
            pressure_last=t,
            nav_last=t,
            escs=[EscObservation(escs_seen(t), 0, 0) for _ in range(8)],
            depth_m=2.0,
            can=bus.step(refuse(t)),
        )
        out.append(mon.update(obs))
        t += DT
    return out


def texts(ds):
    return [txt for d in ds for _s, txt in d.texts]


def test_enobufs_on_every_send_masks_every_esc_and_surfaces_then_clears(mon):
    bus = Bus()
    run(mon, bus, 0.0, 1.0)
    ds = run(mon, bus, 1.02, 2.0, refuse=lambda t: FRAMES_PER_STEP)
    first = next(i for i, d in enumerate(ds) if not d.thrusters.all())
    # a total outage passes can_fail_frac of the 0.5 s window after a quarter of it: 0.125 s, long before the
    # ESCs' 1 s Status timeout would find them silent
    assert (first + 1) * DT <= 0.25 * mon.params.can_window_s + DT, first
    assert not ds[-1].thrusters.any() and ds[-1].unhealthy & S_MOTOR_OUTPUTS
    assert Mode.SURFACE in [d.mode for d in ds]
    t = texts(ds)
    assert any("Failsafe: CAN bus" in x and "frames refused" in x and "No buffer space" in x for x in t), t
    assert not any("ESC 0 lost" in x for x in t), "the bus text covers the ESCs"
    back = run(mon, bus, 2.02, 3.0)
    assert back[-1].thrusters.all() and "Failsafe cleared: CAN bus back, ESCs reachable" in texts(back)


def test_interface_down_or_bus_off_is_a_fault_whatever_the_counts(mon):
    bus = Bus()
    run(mon, bus, 0.0, 0.5)
    for state in ("down", "bus-off"):
        bus.state = state
        ds = run(mon, bus, 0.52, 0.6)
        assert not ds[-1].thrusters.any() and any(f"CAN bus {state}" in x for x in texts(ds))
        bus.state = "ok"
        assert run(mon, bus, 0.62, 1.4)[-1].thrusters.all()


def test_a_few_failures_or_error_frames_only_warn_once(mon):
    bus = Bus()
    # one frame in 30 refused (a 3 % loss, well under can_fail_frac) for 3 s
    ds = run(mon, bus, 0.0, 3.0, refuse=lambda t: 1 if round(t / DT) % 10 == 0 else 0)
    assert all(d.thrusters.all() for d in ds) and not [d.mode for d in ds if d.mode]
    warns = [x for x in texts(ds) if x.startswith("CAN bus:")]
    assert len(warns) == 1 and "send failures" in warns[0], warns
    bus.error_frames += 5
    bus.state = "error-passive"
    assert not any(x.startswith("CAN bus:") for x in texts(run(mon, bus, 3.02, 4.0)))  # still held
    bus.state = "ok"
    quiet = run(mon, bus, 4.02, 10.0)
    assert "can_errors" not in quiet[-1].active
    bus.error_frames += 2
    assert any("error frames" in x for x in texts(run(mon, bus, 10.02, 10.1)))


def test_no_can_observation_no_can_failsafe(mon):
    d = mon.update(Observation(t=0.0, wall=0.0, armed=True, mode=Mode.MISSION))
    assert "can" not in d.active
