"""SimulatorLoop._fused_span against its plain form (every tick's ESC bank tick and mux choice run ahead, one
by one): the same block lengths and the same bank and mux state after each, over runs where RawCommands
stop and time out inside blocks, MAVLink controls go stale, the bank's commands are fresh, and the status
and telemetry ticks and the write boundary fall anywhere."""

from __future__ import annotations

import numpy as np

from bridge.can import open_bus
from bridge.dronecan.port import RawCommandPublisher
from tests.vehicle_sim._esc_rigs import bus_name
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop


def plain_span(loop, fused, esc_tick, k_in, release, end_us):
    """The plain form: the time limits and the commands checked tick by tick."""
    core = loop.core
    per, t0 = core.period_us, core.t_us
    most = fused.span(loop.lockstep_every - k_in)
    if end_us is not None:
        most = min(most, (end_us - t0 + per - 1) // per)
    cb = core.cmd_bytes
    m = 1
    while m < most:
        t_us = t0 + m * per
        t_s = t_us * 1e-6
        if (
            k_in + m - 1 >= release
            or not t_us % 100_000
            or t_s >= loop._status_next_sim - 1e-9
            or (loop.esc is not None and (loop._telem_period <= 0 or t_s + 1e-9 >= loop._telem_next))
        ):
            break
        cmds = loop._unwaited_commands(esc_tick, t_s)
        if cmds.dtype != np.float64 or cmds.tobytes() != cb:
            break
        m += 1
    return m


class _Span:
    def span(self, most: int) -> int:
        return most


class _Rig:
    def __init__(self, rov, name: str, every: int) -> None:
        bus = open_bus(name)
        escs = [(t.esc_index, t.node_id, t.name) for t in rov.thrusters]
        n = len(escs)
        self.core = SimulatorCore(Plant(rov), SensorSuite(), n)
        self.esc = EscBank(bus, escs, timeout_s=0.011, status_rate_hz=10.0)
        self.loop = SimulatorLoop(
            self.core, esc=self.esc, lockstep=True, lockstep_every=every, out=lambda s: None
        )
        self.loop.mux.timeout_s = 0.013
        self.loop._status_next_sim = 1e9
        self.esc_tick = self.loop._unwaited_esc_tick(True)
        self.bus = bus

    def state(self) -> tuple:
        e, mux = self.esc, self.loop.mux
        return (
            self.core.t_us,
            e._now,
            e._timeout_check,
            e._fresh,
            dict(e._own),
            [(x.cmd, x.fresh, x.last_cmd) for x in e._escs],
            e.commands_view().tobytes(),
            mux.source,
            mux._can_t,
            mux._can_count,
        )

    def close(self) -> None:
        self.esc.close()
        self.bus.close()


def test_fused_span_equals_its_plain_form(rov):
    every = 5
    name = bus_name("span")
    ap_bus = open_bus(name)
    pub = RawCommandPublisher(ap_bus, node_id=100)
    new, ref = _Rig(rov, name, every), _Rig(rov, name, every)
    n = new.core.n
    rng = np.random.default_rng(3)
    lengths = []
    per = new.core.period_us
    for period in range(1500):
        # the waited tick: maybe a RawCommand (both banks read it), maybe MAVLink controls, then the step
        now = new.core.t_s
        if rng.random() < 0.6:
            pub.publish(list(rng.uniform(-1, 1, n) if rng.random() < 0.5 else np.full(n, 0.25)))
        mav = rng.uniform(-1, 1, n) if rng.random() < 0.3 else None
        for r in (new, ref):
            r.esc.poll(now)
            r.loop.mux.can_count(r.esc.raw_command_count, now)
            if mav is not None:
                r.loop.mux.mavlink(mav, now)
            r.core.set_commands(r.loop.mux.select(r.loop._esc_commands(), now))
            r.core.t_us += per
            while r.loop._telem_next <= r.core.t_s + 1e-9:  # (as _stepped moves it on)
                r.loop._telem_next += r.loop._telem_period
        release = int(rng.integers(1, every + 1))
        k = 1
        while k < every:
            got = []
            for r, span in ((new, SimulatorLoop._fused_span), (ref, plain_span)):
                cmds = r.loop._unwaited_commands(r.esc_tick, r.core.t_s)
                if cmds.tobytes() == r.core.cmd_bytes:
                    m = span(r.loop, _Span(), r.esc_tick, k, release, None)
                else:
                    r.core.set_commands(cmds)
                    m = 1
                r.core.t_us += m * per
                got.append((m, r.state()))
            assert got[0] == got[1], (period, k)
            lengths.append(got[0][0])
            k += got[0][0]
    assert max(lengths) == every - 1 and lengths.count(1) > 100 and len(set(lengths)) == every - 1
    for x in (new, ref):
        x.close()
    pub.close()
    ap_bus.close()
