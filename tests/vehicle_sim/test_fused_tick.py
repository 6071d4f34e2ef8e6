"""vehicle_sim.fused_tick against the plain tick it replaces: the same draws, IMU state, HIL bytes on a real
TCP socket, plant state and truth, bit for bit, over ticks where it runs; and it declines (changing nothing)
on the ticks whose outcome it does not know (a fault, commands that change, a slower sensor or the leak probe
due, the truth due, no client)."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from bridge.mavlink import hil_contract as ls
from bridge.mavlink.codec import MavCodec, accept_mask, mavlink2
from bridge.mavlink.endpoint import parse_endpoint
from bridge.mavlink.hil_frames import HIL_TYPES
from common.geo import GeoOrigin
from vehicle_sim.faces.px4_hil import HilServer
from vehicle_sim.faults.board import FaultSpec
from vehicle_sim.fused_tick import FusedTick
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore, SimulatorLoop
from vehicles.model import load_vehicle

_CONTROLS = mavlink2.MAVLink_hil_actuator_controls_message


class Twin:
    """A core and a HIL server with a connected client socket (the bytes as the wire carries them)."""

    def __init__(self, eta0, seed: int = 4) -> None:
        veh = load_vehicle("bluerov2-heavy")
        plant = Plant(veh)
        plant.reset(eta0=eta0)
        cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
        self.core = SimulatorCore(plant, SensorSuite(cfg, seed=seed), len(veh.thrusters))
        self.hil = HilServer(parse_endpoint("tcp:127.0.0.1:0"), self.core.n, cfg.pressure)
        self.cli = socket.create_connection(self.hil.address, timeout=5)
        self.cli.setblocking(False)  # a loopback send is in the peer's socket when it returns
        for _ in range(100):
            self.hil.poll(0.01)
            if self.hil.connected:
                break
        assert self.hil.connected
        self.wire = bytearray()

    def plain(self, cmds, hold: bool) -> bool:
        """The tick the plain way (the oracle): sense, send, commands, advance, state check."""
        core = self.core
        frame, truth, due = core.sense()
        self.hil.send_frame(frame, truth if due else None, hold=hold)
        core.set_commands(cmds)
        core.advance()
        return core.state_ok()

    def drain(self) -> None:
        """Send what is queued and read what the client's socket holds."""
        self.hil.flush()
        while True:
            try:
                data = self.cli.recv(1 << 16)
            except BlockingIOError:
                break
            if not data:
                break
            self.wire += data

    def state(self) -> tuple:
        core, p, imu = self.core, self.core.plant, self.core.sensors.imu
        return (
            core.t_us,
            p._y.tobytes(),
            p._tv.tobytes(),
            p._tv_ok,
            p._steps,
            imu._st.tobytes(),
            imu._z._i,
            imu._z._buf.tobytes(),
            tuple(g.next_us for g in core.sensors._g),
            bytes(self.hil._buf[: self.hil._pos]),
        )

    def close(self) -> None:
        self.cli.close()
        self.hil.close()


def _commands(k: int, n: int) -> np.ndarray:
    """Commands of the control grid (every 5th tick), held in between as the loop holds them."""
    j = k - k % 5
    return np.array([0.6 * np.sin(0.05 * j + i) for i in range(n)])


@pytest.mark.parametrize("block", [False, True])
@pytest.mark.parametrize("eta0", [[0.0, 0.0, 0.1, 0.0, 0.0, 0.0], [1.0, -2.0, 3.0, 0.2, -0.1, 0.7]])
def test_fused_ticks_equal_the_plain_ticks_bit_for_bit(eta0, block):
    """Two twins from one seed; A the plain way every tick, B fused wherever ready() says so (the plain way
    elsewhere): one tick per call, or (block) as many as span() allows up to the next waited tick. After
    every call: the same state and queued bytes; at the end the same bytes on the wire. At the surface
    (first case) GPS fixes come too."""
    a, b = Twin(eta0), Twin(eta0)
    fused = FusedTick.make(b.core, b.hil)
    assert fused is not None
    used = calls = 0
    k = 0
    try:
        while k < 1500:  # 6 s: navfix, pressure, mag, truth, leak and GPS ticks among them
            cmds = _commands(k, a.core.n)
            if fused.ready(cmds):
                m = fused.span(5 - k % 5) if block else 1
                hold = (k + m - 1) % 5 != 4
                for j in range(m):
                    assert a.plain(_commands(k + j, a.core.n), hold or j < m - 1)
                done, ok = fused.run(m, hold)
                assert (done, ok) == (m, True)
                used += m
                calls += 1
            else:
                m = 1
                hold = k % 5 != 4
                assert a.plain(cmds, hold) and b.plain(cmds, hold)
            assert a.state() == b.state(), f"tick {k}"
            k += m
            if k % 100 < m:
                a.drain()
                b.drain()
        a.drain()
        b.drain()
        assert len(a.wire) > 100_000 and a.wire == b.wire
        # every tick off the 50 Hz grid: there the pressure, magnetometer and truth are due (and the fix at
        # 10 Hz, the leak probe at 1 Hz) and the commands change; the plain set_commands then applies them
        assert used == 1500 * 4 // 5
        if block:  # the 4 unwaited ticks of a period in one call, but where the IMU's draw stream refills
            # (a block stops there: at most n_max draws a tick from its 2048-draw blocks)
            nm = b.core.sensors.imu._n_max
            assert used // 4 <= calls <= used // 4 + 1500 * nm // 2048 + 1
        else:
            assert calls == used
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("eta0", [[0.0, 0.0, 0.1, 0.0, 0.0, 0.0], [1.0, -2.0, 3.0, 0.2, -0.1, 0.7]])
def test_fused_waited_sensing_equals_the_plain_sense_and_send_bit_for_bit(eta0):
    """Every tick waited (PX4's lockstep): A senses and sends the plain way, B through FusedTick.sense
    wherever senses() says so; both then step the plain way with the same commands (changing every 5th
    tick, so the plant's commands differ from the last tick's there). After every tick: the same state,
    nothing held, the sample equal to the plain SensorFrame's (on a control tick also the pressure, the
    samples the fault board keeps, the server's pressure fields and the draws); at the end the same bytes on
    the wire. At the surface (first case) GPS fixes come too."""
    a, b = Twin(eta0), Twin(eta0)
    fused = FusedTick.make(b.core, b.hil)
    used = control = 0
    try:
        for k in range(1500):  # 6 s: navfix, pressure, mag, truth, leak and GPS ticks among them
            cmds = _commands(k, a.core.n)
            if fused.senses():
                frame, truth, due = a.core.sense()
                assert frame.imu is not None and frame.navfix is None and frame.gps is None
                assert due == (frame.pressure is not None) == frame.imu.mag_fresh  # IMU-only or control tick
                a.hil.send_frame(frame, truth if due else None)
                fused.sense()
                b.hil.flush()
                got = fused.frame()
                assert got.t_us == frame.t_us and got.imu.t_s == frame.imu.t_s
                for name in ("accel", "gyro", "mag"):
                    assert getattr(got.imu, name).tobytes() == getattr(frame.imu, name).tobytes()
                assert (got.imu.fresh, got.imu.mag_fresh) == (frame.imu.fresh, frame.imu.mag_fresh)
                assert got.pressure == frame.pressure  # (dataclass equality: time, pressure, temperature)
                if due:
                    control += 1
                    fa, fb = a.core.faults.last, b.core.faults.last
                    assert fa["pressure"] == fb["pressure"]
                    assert fa["imu"].accel.tobytes() == fb["imu"].accel.tobytes()
                    assert a.hil._pfields[2].tobytes() == b.hil._pfields[2].tobytes()
                    assert a.core.sensors.pressure._z._i == b.core.sensors.pressure._z._i
                    assert a.core.truth_gate.next_us == b.core.truth_gate.next_us
                for t in (a, b):
                    t.core.set_commands(cmds)
                    t.core.advance()
                    assert t.core.state_ok()
                used += 1
            else:
                assert a.plain(cmds, False) and b.plain(cmds, False)
            assert a.state() == b.state(), f"tick {k}"
            if k % 100 == 99:
                a.drain()
                b.drain()
        a.drain()
        b.drain()
        assert len(a.wire) > 100_000 and a.wire == b.wire
        assert used - control == 1500 * 4 // 5  # every tick off the 50 Hz grid of the pressure, mag and truth
        # and the control ticks on that grid but those with a fix (10 Hz at most) or the leak probe due
        assert 1500 // 5 - 1500 // 25 <= control < 1500 // 5
    finally:
        a.close()
        b.close()


def test_fused_sensing_frames_what_the_kernel_refuses_the_plain_way():
    """A frame the compiled framing cannot take (a finite value beyond float32, which struct refuses: the
    kernel's -1) goes to the plain builder, as send_frame's does: the same outcome on both twins."""
    a, b = Twin([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]), Twin([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    fused = FusedTick.make(b.core, b.hil)
    try:
        cmds = np.full(a.core.n, 0.2)
        for _ in range(7):
            assert a.plain(cmds, False) and b.plain(cmds, False)
        assert fused.senses()
        for t in (a, b):  # the last pressure sample's HIL_SENSOR fields, as send_frame keeps them
            t.hil._pfields[2][0] = 1e39
        frame, _, _ = a.core.sense()
        try:
            a.hil.send_frame(frame, None)
        except Exception as e:  # pymavlink's verdict on the value, whatever it is, is the plain outcome
            plain = type(e)
        else:
            plain = None
        try:
            fused.sense()
            b.hil.flush()
        except Exception as e:
            got = type(e)
        else:
            got = None
        assert got is plain
        assert fused.frame().imu.accel.tobytes() == frame.imu.accel.tobytes()
        assert a.state()[:-1] == b.state()[:-1]
        a.drain()
        b.drain()
        assert a.wire == b.wire
    finally:
        a.close()
        b.close()


def _to_control_tick(a: Twin, b: Twin, cmds) -> None:
    """Both twins stepped the plain way up to the next control tick (pressure, mag and truth due, no fix)."""
    for _ in range(100):
        c = b.core
        if c.t_us >= c.sensors.slow_next_us and c.sensors.imu_pressure_instant(c.t_us) and c.t_us > 40_000:
            return
        assert a.plain(cmds, False) and b.plain(cmds, False)
    raise AssertionError("no control tick")


@pytest.mark.parametrize("what", ["origin", "pressure"])
def test_fused_control_sensing_takes_what_the_kernel_refuses_the_plain_way(what):
    """A control tick whose values the compiled framing cannot take (a non-finite geodetic origin: the
    kernel's -1) goes through send_frame's builders, and one whose pressure cannot be quantised (an
    infinite depth: water_sample's False) through PressureSensor.sample_v: the same outcome (here the
    same error) and the same state on both twins."""
    a, b = Twin([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]), Twin([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    fused = FusedTick.make(b.core, b.hil)
    try:
        cmds = np.full(a.core.n, 0.2)
        _to_control_tick(a, b, cmds)
        assert fused.senses()
        for t in (a, b):
            if what == "origin":
                t.hil.origin = GeoOrigin(float("nan"), 10.0, 0.0)
            else:
                t.core.plant._tv[2] = np.inf  # the kept truth (the plain sense reads the same numbers)
        try:
            frame, truth, _ = a.core.sense()
            a.hil.send_frame(frame, truth)
        except Exception as e:
            plain = (type(e), str(e))
        else:
            plain = None
        try:
            fused.sense()
            b.hil.flush()
        except Exception as e:
            got = (type(e), str(e))
        else:
            got = None
        assert got == plain and plain is not None
        assert a.state() == b.state()
    finally:
        a.close()
        b.close()


def test_fused_control_sensing_declines_what_it_frames_otherwise():
    """A control tick goes the plain way when the server sends the pressure as air, has no truth stream,
    or the pressure stream holds one draw (one() refills between the two)."""
    t = Twin([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    fused = FusedTick.make(t.core, t.hil)
    try:
        _to_control_tick(t, t, np.full(t.core.n, 0.2))
        assert fused.senses()
        before = t.state()
        t.hil.baro = "air"
        assert not fused.senses()
        t.hil.baro = "water"
        t.hil._extras = False
        assert not fused.senses()
        t.hil._extras = True
        z = t.core.sensors.pressure._z
        i = z._i
        z._i = z._buf.shape[0] - 1
        assert not fused.senses()
        z._i = i
        assert fused.senses() and t.state() == before
    finally:
        t.close()


def test_fused_tick_declines_what_it_does_not_know_and_changes_nothing():
    t = Twin([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    fused = FusedTick.make(t.core, t.hil)
    try:
        cmds = np.full(t.core.n, 0.2)
        for _ in range(7):  # past the first pressure/mag/truth/navfix tick and the first leak probe
            t.plain(cmds, True)
        assert fused.ready(cmds)
        before = t.state()
        assert not fused.ready(cmds + 1e-9)  # new commands: the plain set_commands changes the plant
        assert not fused.ready(cmds.astype(np.float32))
        t.core.faults.schedule(FaultSpec("imu", "dropout"), 5.0)  # a fault scheduled: the plain way
        assert not fused.ready(cmds)
        t.core.faults._scheduled.clear()
        t.hil.leak = True  # the leak probe changed: its message goes out with this tick
        assert not fused.ready(cmds)
        t.hil.leak = False
        t.core.set_truth_rate(250.0)  # the truth due at every tick
        assert not fused.ready(cmds)
        t.core.set_truth_rate(50.0)
        assert t.state() == before
        t.cli.close()  # no client: the plain way (it drops what it would send)
        for _ in range(20):
            t.hil.poll(0.01)
        assert not t.hil.connected and not fused.ready(cmds)
    finally:
        t.hil.close()


class _Recording(SimulatorCore):
    """A subclass that changes the tick (as hil.run.sim_side's warm-up hold) and does not say otherwise."""

    def advance(self) -> None:
        super().advance()


class _Declared(SimulatorCore):
    """A subclass that says its tick is still the plain one."""

    plain_tick = True


def test_only_the_plain_core_and_the_hil_server_are_fused():
    t = Twin([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    try:
        assert t.core.plain_tick
        t.core.plain_tick = False  # what an instance's wrapper sets (the scenario runner's recorder)
        assert not t.core.plain_tick and SimulatorCore.plain_tick
        assert not _Recording.plain_tick and _Declared.plain_tick
        assert FusedTick.make(t.core, object()) is None
    finally:
        t.close()


def test_a_wrapped_core_runs_the_plain_tick_in_the_lockstep_loop():
    """A core whose flag says its tick is wrapped gets no fused tick from the loop (the flag, not the
    method's identity, decides); the plain core does."""
    t = Twin([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    try:
        assert SimulatorLoop(t.core, hil=t.hil, lockstep=True, lockstep_every=5)._fused is not None
        t.core.plain_tick = False
        assert SimulatorLoop(t.core, hil=t.hil, lockstep=True, lockstep_every=5)._fused is None
    finally:
        t.close()


class _Answerer(threading.Thread):
    """A lockstep client on its own thread: answers each HIL_SENSOR with HIL_ACTUATOR_CONTROLS(LOCKSTEP) whose
    commands change every 5th tick (a control grid), and keeps every byte the simulator sent."""

    def __init__(self, address, n: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.create_connection(address, timeout=5)
        self.codec, self.tx, self.n = MavCodec(), MavCodec(), n
        self.wire = bytearray()

    def run(self) -> None:
        sensor = HIL_TYPES.index(mavlink2.MAVLink_hil_sensor_message)
        try:
            while data := self.sock.recv(1 << 16):
                self.wire += data
                frames, _ = self.codec.decode_frames(data, accept_mask(HIL_TYPES))
                for p, t_us in zip(frames.plans, frames.time_usec, strict=True):
                    if p == sensor:
                        k = t_us // 4000 // 5 * 5
                        cmds = [0.5 * np.sin(0.03 * k + i) for i in range(self.n)] + [0.0] * (16 - self.n)
                        self.sock.sendall(self.tx.encode_args(_CONTROLS, (t_us, cmds, 0, ls.LOCKSTEP)))
        except OSError:
            pass


def _every_tick_loop(fused: bool) -> tuple:
    """Two sim s of the lockstep loop, every tick waited, against an _Answerer: (bytes sent, state, answers,
    ticks whose sensing was fused). fused False: the loop's FusedTick taken away, the plain way every tick."""
    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(eta0=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    cfg, _ = SensorConfig.from_dict(veh.sensors, rho_kg_m3=veh.rho_kg_m3, g=veh.g)
    core = SimulatorCore(plant, SensorSuite(cfg, seed=3), len(veh.thrusters))
    hil = HilServer(parse_endpoint("tcp:127.0.0.1:0"), core.n, cfg.pressure)
    peer = _Answerer(hil.address, core.n)
    loop = SimulatorLoop(
        core, hil=hil, actuators="mavlink", lockstep=True, free_run="off", out=lambda s: None
    )
    if not fused:
        loop._fused = None
    senses = 0
    if fused:
        real = loop._fused.sense

        def counted() -> None:
            nonlocal senses
            senses += 1
            real()

        loop._fused.sense = counted
    peer.start()
    try:
        loop.run(duration_s=2.0)
    finally:
        hil.close()
        peer.join(5)
        peer.sock.close()
    return bytes(peer.wire), plant._y.tobytes(), loop.counters.lockstep_answers, senses


def test_every_tick_waited_loop_with_fused_sensing_equals_the_plain_loop():
    """SimulatorLoop, lockstep_every 1 over a real socket: with FusedTick.sense on the waited IMU-only ticks
    the same bytes go out and the plant ends in the same state as with the plain sense and send on every
    tick; the fused sensing took the 4 of 5 ticks off the 50 Hz grid (but the leak probe's) and the control
    ticks on it without a fix."""
    wire, state, answers, senses = _every_tick_loop(True)
    plain_wire, plain_state, plain_answers, _ = _every_tick_loop(False)
    assert answers == plain_answers == 499  # 500 ticks, the first one physics alone
    assert len(wire) > 40_000 and wire == plain_wire
    assert state == plain_state
    assert 380 + 80 <= senses <= 400 + 100  # and the control ticks but those with a fix (10 Hz)
