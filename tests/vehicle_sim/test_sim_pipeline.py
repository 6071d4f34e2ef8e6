"""Pipelined lockstep (SimulatorLoop pipeline="split"/"each", lockstep_every > 1): the unwaited ticks'
HIL_SENSORs go out before the waited one, no CAN frame goes on the bus between two waited steps (what falls
due is published right after the waited step's answer, before the next HIL_SENSOR), the physics is
bit-identical to the held ("off") way, and EscBank.tick(publish=False) only runs the command timeout."""

from __future__ import annotations

import os

import numpy as np
import pytest

from bridge.can import open_bus
from bridge.dronecan.port import NodeMonitor, RawCommandPublisher
from bridge.mavlink import hil_contract as ls
from tests.vehicle_sim._esc_rigs import ESCS, bus_name, esc_rig
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.faces.px4_hil import ActuatorControls, HilCounters
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop
from vehicles.model import load_vehicle

EVERY = 5


class PeerHil:
    """The autopilot's side in one object: answers each waited HIL_SENSOR (t % EVERY == 0) after broadcasting
    one RawCommand (CAN_SENT), and notes, at every HIL_SENSOR handed to it, whether it went out at once and
    which frames of the ESC bank reached the bus since the last one."""

    def __init__(self, bus, n_escs: int) -> None:
        self.pub = RawCommandPublisher(bus, node_id=100)
        self.listener = bus.driver()
        self.connected, self.leak, self.last_controls = True, False, None
        self.counters = HilCounters()
        # (tick, held, frames of the bank seen since the last HIL_SENSOR)
        self.sends: list[tuple[int, bool, int]] = []
        self._answer: ActuatorControls | None = None
        self.n = n_escs

    def _bank_frames(self) -> int:
        n = 0
        while (f := self.listener.receive(0)) is not None:
            n += f.id & 0x7F != 100  # not the publisher's own RawCommand
        return n

    def send_frame(self, frame, truth=None, hold=False) -> bool:
        if frame.imu is not None:
            k = frame.t_us // 4000
            self.sends.append((k, hold, self._bank_frames()))
            if k % EVERY == 0:
                cmds = [0.6 * np.sin(0.07 * k + j) for j in range(4)]
                self.pub.publish(cmds)
                self._answer = ActuatorControls(frame.t_us, np.zeros(self.n), ls.LOCKSTEP | ls.CAN_SENT, 0)
        return True

    def resend_sensor(self, frame) -> bool:
        return True

    def flush(self) -> bool:
        return True

    def poll(self, timeout_s=0.0):
        out, self._answer = ([self._answer] if self._answer is not None else []), None
        return out, False


def _run(mode: str, seconds: float = 1.0):
    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(eta0=[0, 0, 2.0, 0, 0, 0])
    core = SimulatorCore(plant, SensorSuite(seed=2), len(veh.thrusters))
    name = bus_name(mode)
    sim_bus, ap_bus = open_bus(name), open_bus(name)
    escs = [(t.esc_index, t.node_id, t.name) for t in veh.thrusters]
    bank = EscBank(sim_bus, escs, timeout_s=0.5, status_rate_hz=20.0)
    hil = PeerHil(ap_bus, core.n)
    loop = SimulatorLoop(
        core, hil=hil, esc=bank, actuators="can", lockstep=True, lockstep_every=EVERY, pipeline=mode,
        out=lambda s: None,
    )  # fmt: skip
    try:
        loop.run(duration_s=seconds)
        return loop, hil, bank, plant.x.copy()
    finally:
        for x in (hil.listener, hil.pub, bank, sim_bus, ap_bus):
            x.close()


@pytest.mark.parametrize("mode", ["split", "each", "one"])
def test_pipelined_sends_early_keeps_can_off_the_bus_between_waited_steps_and_the_same_physics(mode):
    loop, hil, bank, x = _run(mode)
    off_loop, off_hil, off_bank, off_x = _run("off")
    held = [(k, h) for k, h, _ in hil.sends]
    if mode == "each":
        assert not any(h for _, h in held)  # every HIL_SENSOR out at once
    elif mode == "one":  # every unwaited tick held for the waited one: one write per period
        assert all(h == (k % EVERY != 0) for k, h in held)
    else:  # held up to the last unwaited tick, which sends them; the waited tick in its own write
        assert all(h == (k % EVERY not in (0, EVERY - 1)) for k, h in held)
    assert all(h == (k % EVERY != 0) for k, h, _ in off_hil.sends)  # off: all held for the waited tick
    # the bank's frames reach the bus only between a waited step's answer and the next HIL_SENSOR
    assert all(n == 0 for k, _, n in hil.sends if k % EVERY != 1)
    assert sum(n for _, _, n in hil.sends) > 50
    # the held way published between waited steps too (what this test would catch)
    assert any(n > 0 for k, _, n in off_hil.sends if k % EVERY != 1)
    # same rate of esc.Status and NodeStatus, same commands and timeouts: the physics bit for bit
    c, oc = bank.counters, off_bank.counters
    assert abs(c["status_sent"] - oc["status_sent"]) <= len(bank.node_ids)
    assert c["node_status_sent"] == oc["node_status_sent"] and c["raw_commands"] == oc["raw_commands"]
    # 250 ticks, the first lockstep period not sent (the first HIL_SENSOR at tick 5): 49 waited
    assert loop.counters.lockstep_answers == off_loop.counters.lockstep_answers == 49
    assert loop.counters.lockstep_misses == 0 and loop.counters.can_wait_misses == 0
    np.testing.assert_array_equal(x, off_x)


def test_pipeline_mode_is_checked():
    veh = load_vehicle("bluerov2-heavy")
    core = SimulatorCore(Plant(veh), SensorSuite(seed=0), len(veh.thrusters))
    with pytest.raises(ValueError, match="pipeline must be one of"):
        SimulatorLoop(core, lockstep=True, lockstep_every=5, pipeline="sometimes")


@pytest.mark.parametrize(("cpus", "mode"), [({0}, "one"), ({0, 1}, "split")])
def test_auto_pipeline_is_one_write_per_period_on_one_cpu(monkeypatch, cpus, mode):
    """On one CPU the pair cannot overlap: "auto" holds every unwaited tick for the waited one."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: cpus)
    veh = load_vehicle("bluerov2-heavy")
    core = SimulatorCore(Plant(veh), SensorSuite(seed=0), len(veh.thrusters))
    loop = SimulatorLoop(core, lockstep=True, lockstep_every=5)
    assert loop.pipeline == "auto" and loop.pipeline_mode() == mode
    assert loop._release() == (5 if mode == "one" else 4)  # "one": no unwaited tick sent before the waited


def test_tick_without_publish_times_out_like_poll_and_defers_what_is_due_to_the_next_poll():
    """Bank A polls every tick; bank B polls only on the waited ticks (every 5th, when commands come) and
    ticks with publish=False in between: same commands and timeouts at every tick; B's frames only come out
    at its polls, each ESC at most once per poll, at the same rate as A's."""
    rigs = [esc_rig(tag) for tag in ("a", "b")]
    rng = np.random.default_rng(5)
    frames_b = []
    for k in range(600):  # 2.4 s at 4 ms: commands for 1 s, then none (timeout after 0.5 s)
        now = k * 0.004
        cmds = rng.uniform(-1, 1, 4).tolist()
        state = []
        for which, r in enumerate(rigs):
            bank, pub, listener = r.bank, r.pub, r.listener
            if k % 5 == 0 and k < 250:
                pub.publish(cmds)
            if which == 0 or k % 5 == 0:
                bank.poll(now)
            else:
                bank.tick(now, publish=False)
            n = 0
            while (f := listener.receive(0)) is not None:
                n += f.id & 0x7F != 100
            if which == 1:
                frames_b.append(n)
                assert n == 0 or k % 5 == 0, k
                assert n <= 2 * len(ESCS)  # each ESC's Status and NodeStatus at most once
            state.append((bank.commands().tolist(), bank.counters["timeouts"]))
        assert state[0] == state[1], k
    a, b = rigs[0].bank.counters, rigs[1].bank.counters
    assert a["timeouts"] == len(ESCS)
    assert abs(a["status_sent"] - b["status_sent"]) <= len(ESCS) and b["status_sent"] > 100
    assert a["node_status_sent"] == b["node_status_sent"]
    for r in rigs:
        r.close()


def test_deferred_get_node_info_is_answered_at_the_next_poll_only():
    """defer_answers (set by a pipelined lockstep loop): a GetNodeInfo request read by read() or
    wait_raw_commands() is answered by the next poll(), so nothing of the bank's goes out while it waits."""
    name = bus_name("info")
    sim_bus, ap_bus = open_bus(name), open_bus(name)
    bank = EscBank(sim_bus, ESCS, timeout_s=0.5, status_rate_hz=20.0)
    bank.defer_answers = True
    pub = RawCommandPublisher(ap_bus, node_id=100)
    mon = NodeMonitor(pub.port)  # shares the autopilot's node, which asks each new node for GetNodeInfo
    try:
        deferred_seen = 0
        for k in range(40):
            t = 0.05 * k
            bank.poll(t)  # what was deferred is answered here
            answered = bank.counters["info_requests"]
            pub.poll(t)  # the autopilot reads the bus; NodeStatus seen -> GetNodeInfo requests go out
            bank.read()  # the simulator waiting: the requests are read, not answered
            pub.publish([0.1, 0.2, 0.3, 0.4])
            assert bank.wait_raw_commands(bank.raw_command_count + 1, 1.0)
            assert bank.counters["info_requests"] == answered  # nothing answered while waiting
            deferred_seen += len(bank._deferred)
        assert deferred_seen >= 3 and bank.counters["info_requests"] >= 3
        assert mon.names() == {10: "e0", 11: "e1", 13: "e3"}  # every request answered in the end
    finally:
        for x in (pub, bank, sim_bus, ap_bus):
            x.close()


def test_poll_without_read_after_a_read_equals_poll_and_leaves_the_bus_alone():
    """poll(now, read=False) right after read() (the lockstep loop after its peer's answer): the same
    commands, timeouts, deferred GetNodeInfo answers and frames on the bus as poll(now); a frame that comes
    between the two stays on the bus for the next read."""
    rigs = [esc_rig(tag) for tag in ("full", "noread")]
    for r in rigs:
        r.bank.defer_answers = True
    mons = [NodeMonitor(r.pub.port) for r in rigs]  # ask the new nodes for GetNodeInfo: deferred, answered
    rng = np.random.default_rng(8)
    for k in range(300):  # 1.2 s at 4 ms: commands for 0.6 s, then none (timeout after 0.5 s)
        now = k * 0.004
        cmds = rng.uniform(-1, 1, 4).tolist()
        got = []
        for which, r in enumerate(rigs):
            r.pub.poll(now)
            if k < 150:
                r.pub.publish(cmds)
            r.bank.read()
            r.bank.poll(now, read=which == 0)
            frames = []
            while (f := r.listener.receive(0)) is not None:
                if f.id & 0x7F != 100:
                    frames.append((f.id, bytes(f.data)))
            c = r.bank.counters
            got.append((r.bank.commands().tolist(), c["timeouts"], c["status_sent"], len(frames)))
        assert got[0] == got[1], k
    assert rigs[1].bank.counters["info_requests"] >= 3
    assert mons[0].names() == mons[1].names() == {10: "e0", 11: "e1", 13: "e3"}
    bank = rigs[1].bank
    count = bank.raw_command_count
    rigs[1].pub.publish([0.5] * 4)
    bank.poll(2.0, read=False)
    assert bank.raw_command_count == count
    bank.read()
    assert bank.raw_command_count == count + 1
    for r in rigs:
        r.close()
