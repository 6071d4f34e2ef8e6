"""The simulated board (vehicle_sim.faces.board.face.BoardFace) against the autopilot's real BoardSource and
PWM sinks over a loopback TCP link, in one process: the simulator core is stepped here and both sides take
their clocks from a fake one that follows sim time, so a 4 s run takes a fraction of that and the rates are
exact.

What it shows: the board streams 1 Hz until asked; the source's SET_MESSAGE_INTERVAL requests bring each
stream to its rate (or REQUEST_DATA_STREAM for a legacy ArduSub); pre-arm passes then, and names a stream a
capped board cannot deliver; the samples arrive mapped onto the host clock through the board's own boot
time; a reboot is seen and the streams requested again; RC_CHANNELS_OVERRIDE and DO_SET_ACTUATOR move the
thrusters, an override times out to neutral after RC_OVERRIDE_TIME, and one from another system is refused.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.io.board.link import BoardLink
from autopilot.io.board.profiles import profile
from autopilot.io.board.source import BoardSource
from autopilot.io.pwm_sink import ArduSubOverrideSink, Px4ActuatorSink
from autopilot.io.samples import ImuSample, NavFixSample, PressureSample, RangeSample
from bridge.mavlink.endpoint import parse_server_endpoint
from vehicle_sim.faces.board.face import BoardFace
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.model import load_vehicle

HOST0 = 5000.0  # the host clock at sim time 0


class Rig:
    """Core + BoardFace on tcp:PORT + BoardSource (profile) connected to it; `run(s)` steps both."""

    def __init__(self, port: int, board: str, source_profile: str | None = None, **face_opts) -> None:
        self.veh = load_vehicle("bluerov2-heavy")
        cfg, _ = SensorConfig.from_dict(self.veh.sensors, rho_kg_m3=self.veh.rho_kg_m3, g=self.veh.g)
        self.core = SimulatorCore(Plant(self.veh), SensorSuite(cfg, seed=0), len(self.veh.thrusters))
        self.now = HOST0
        clock = lambda: self.now  # noqa: E731
        pwm = [t.pwm for t in self.veh.thrusters]
        self.face = BoardFace(parse_server_endpoint(f"tcp:{port}"), board, pwm, wall=clock, **face_opts)
        link = BoardLink(f"tcp:127.0.0.1:{port}")
        self.source = BoardSource(link, profile(source_profile or board), clock=clock)
        self.source.connect(2.0)
        self.samples: list = []
        self.controls: list = []

    def run(self, seconds: float, each=None) -> None:
        for _ in range(round(seconds / self.core.period_s)):
            frame, truth, due = self.core.sense()
            self.face.send_frame(frame, truth if due else None)
            ctls, _new = self.face.poll(0.0)
            self.controls += ctls
            self.samples += self.source.poll(self.now)
            if each is not None:
                each()
            self.core.advance()
            self.now = HOST0 + self.core.t_s

    def close(self) -> None:
        self.source.close()
        self.face.close()


@pytest.fixture
def rig(free_tcp_port):
    rigs = []

    def make(board: str, source_profile: str | None = None, **opts) -> Rig:
        r = Rig(free_tcp_port, board, source_profile, **opts)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def test_requested_rates_prearm_and_samples_on_the_host_clock(rig):
    r = rig("ardusub")
    assert r.face.rates.hz["SCALED_IMU2"] == 1.0
    assert r.source.status_fields(r.now).startswith("board=no-heartbeat board_hb=- board_link=tcp:127.0.0.1:")
    r.run(0.5)
    assert r.face.rates.hz == {
        "SCALED_IMU2": 50.0,
        "SCALED_PRESSURE2": 20.0,
        "SCALED_PRESSURE": 2.0,
        "ATTITUDE": 10.0,
        "SYSTEM_TIME": 1.0,
        "GLOBAL_POSITION_INT": 1.0,  # not asked for with nav=dvl: they stay at their start-up rates
        "HOME_POSITION": 1.0,
        "GPS_GLOBAL_ORIGIN": 1.0,
    }
    r.run(3.0)
    rates = r.source.stream_rates(r.now)
    assert rates["SCALED_IMU2"] == pytest.approx(50.0, abs=1.0)
    assert rates["SCALED_PRESSURE2"] == pytest.approx(20.0, abs=1.0)
    assert r.source.pre_arm(r.now) is None
    fields = r.source.status_fields(r.now)  # the status line's (hil up's) view of the board
    assert fields.startswith("board=ok board_hb=") and fields.endswith(" board_rates=imu:50,pressure:20")
    imu = [s for s in r.samples if isinstance(s, ImuSample)]
    # the board stamps on its boot clock (sim time + 12.345 s); the source maps it back onto the host's
    # TIMESYNC: answered at the next 4 ms tick of this rig, so within half a tick
    assert r.source._clocks[(1, 1)].offset == pytest.approx(HOST0 - 12.345, abs=0.0021)
    assert imu[-1].t == pytest.approx(r.now, abs=0.021)  # within one 50 Hz period of now
    assert np.all(np.diff([s.t for s in imu]) > 0)
    p = [s for s in r.samples if isinstance(s, PressureSample)]
    depth = float(r.core.plant.eta()[2])  # the heavy vehicle sinks from the surface
    assert p[-1].pressure_pa == pytest.approx(101325.0 + 1000.0 * 9.81 * depth, abs=150.0)
    fixes = [s for s in r.samples if isinstance(s, NavFixSample)]
    assert len(fixes) >= 17 and fixes[-1].vel_body is not None  # one per 5 Hz DVL fix, with its velocity
    assert r.source.counters()["timesyncs"] >= 3 and r.source.counters()["altitude_m"] == pytest.approx(
        30.0 - depth, abs=0.08
    )  # the last 5 Hz fix
    ranges = [s for s in r.samples if isinstance(s, RangeSample)]  # the DVL's altitude, to the estimator
    assert len(ranges) >= 10 and ranges[-1].range_m == pytest.approx(30.0 - depth, abs=0.08)


def test_nav_board_takes_ardusubs_global_position_as_the_fix(free_tcp_port):
    r = Rig(free_tcp_port, "ardusub")
    try:
        r.source = BoardSource(r.source.link, profile("ardusub", nav="board"), clock=lambda: r.now)
        r.source.monitor.restart()
        r.run(2.0)
        assert r.face.rates.hz["GLOBAL_POSITION_INT"] == 10.0
        assert r.source.board_home is not None
        # position only: ArduSub's GLOBAL_POSITION_INT velocity is not taken (BoardSource._global_fix); the
        # fixes with a velocity are the simulated DVL's (5 Hz)
        fixes = [s for s in r.samples if isinstance(s, NavFixSample) and s.vel_body is None]
        assert len(fixes) >= 10
        truth_p = r.core.plant.eta()[:3]
        assert fixes[-1].pos_ned == pytest.approx(truth_p, abs=0.1)  # degE7 = 1 cm; the 5 Hz fix's noise
    finally:
        r.close()


def test_legacy_ardusub_gets_its_rates_from_request_data_stream(rig):
    r = rig("ardusub", message_interval=False)
    r.run(2.5)
    assert r.face.rates.hz["SCALED_IMU2"] == 1.0 and r.source.pre_arm(r.now) is not None
    r.run(3.0)
    assert r.face.counters.group_requests >= 3
    assert r.face.rates.hz["SCALED_IMU2"] == 50.0
    r.run(2.0)
    assert r.source.pre_arm(r.now) is None


def test_pre_arm_names_what_a_capped_board_delivers_and_a_wrong_autopilot(rig):
    r = rig("ardusub", max_rate_hz=5.0)
    r.run(3.0)
    why = r.source.pre_arm(r.now)
    assert "board: SCALED_IMU2 at 5.0 Hz (need >= 25 Hz)" in why
    assert "board: SCALED_PRESSURE2 at 5.0 Hz (need >= 10 Hz)" in why
    fields = r.source.status_fields(r.now)
    assert fields.startswith("board=degraded ") and fields.endswith(" board_rates=imu:5,pressure:5")


def test_a_px4_board_read_as_ardusub_is_refused(rig):
    r = rig("px4", source_profile="ardusub")
    r.run(2.0)
    assert "board: HEARTBEAT says PX4, profile ardusub expects ArduPilot" in r.source.pre_arm(r.now)


def test_a_reboot_is_seen_and_the_streams_are_requested_again(rig):
    r = rig("ardusub")
    r.run(2.0)
    sent = r.source.monitor.requests_sent
    r.face.boot_s = -r.core.t_s + 0.2  # the board restarts: its boot clock reads 0.2 s now
    r.face.rates.__init__("ardusub")  # and streams at its start-up rates
    r.run(1.0)
    assert r.source.reboots == 1
    assert r.source.monitor.requests_sent >= sent + 5
    assert r.face.rates.hz["SCALED_IMU2"] == 50.0
    imu = [s.t for s in r.samples if isinstance(s, ImuSample)]
    assert np.all(np.diff(imu) > 0)  # the estimator's time kept going forward


def test_rc_override_moves_the_thrusters_then_times_out(rig):
    r = rig("ardusub", rc_override_time_s=0.5)
    sink = ArduSubOverrideSink(r.source.link, [t.pwm for t in r.veh.thrusters], lambda: r.source.board_sysid)
    cmds = np.array([0.5, -0.5, 0.25, 0.0, 1.0, -1.0, 0.1, 0.0])
    r.run(0.5, each=lambda: sink.send(0, cmds, 0))
    assert r.controls and r.controls[-1].controls == pytest.approx(cmds, abs=1.0 / 375)
    r.controls.clear()
    r.run(0.4)  # the autopilot went silent: held within RC_OVERRIDE_TIME ...
    assert r.controls and r.controls[-1].controls == pytest.approx(cmds, abs=1.0 / 375)
    r.run(0.3)  # ... then neutral
    assert np.all(r.controls[-1].controls == 0.0)


def test_an_override_from_another_system_is_refused(rig, free_tcp_port):
    r = rig("ardusub")
    other = BoardLink(r.source.link.endpoint, sysid=42)
    other.sock = r.source.link.sock  # the same wire, another sender's system id
    ArduSubOverrideSink(other, [t.pwm for t in r.veh.thrusters], lambda: 1).send(0, np.ones(8), 0)
    r.run(0.1)
    assert r.face.counters.rejected_controls == 1 and not r.controls


def test_px4_actuators_are_set_and_held(rig):
    r = rig("px4")
    sink = Px4ActuatorSink(r.source.link, [t.pwm for t in r.veh.thrusters], lambda: r.source.board_sysid)
    cmds = np.array([0.3, -0.3, 0.6, -0.6, 0.9, -0.9, 0.0, 0.05])
    r.run(0.3, each=lambda: sink.send(0, cmds, 0))
    assert r.controls[-1].controls == pytest.approx(cmds, abs=1.0 / 375)
    r.controls.clear()
    r.run(1.0)  # PX4 holds the last values: no timeout
    assert r.controls and r.controls[-1].controls == pytest.approx(cmds, abs=1.0 / 375)


# junk, then a frame of an id no dialect knows (its CRC unjudgeable), in either direction of the wire
_JUNK = b"\x00junk\x01"
_UNKNOWN_ID = bytes([0xFD, 2, 0, 0, 0, 1, 1, 0x60, 0xEA, 0, 7, 7, 0x12, 0x34])  # msgid 60000


def test_junk_and_unknown_ids_are_counted_on_both_ends_and_the_streams_go_on(rig):
    r = rig("ardusub")
    r.run(0.5)  # the rates are requested and up
    r.source.link.sock.send(_JUNK + _UNKNOWN_ID)  # autopilot -> board
    r.face._server.send(_JUNK + _UNKNOWN_ID)  # board -> autopilot
    before = r.source.counters()["messages"]
    r.run(1.0)
    face = r.face.counters
    assert face.bad_bytes == len(_JUNK) and face.unknown_messages == 1
    link = r.source.counters()
    assert link["bad_bytes"] == len(_JUNK) and link["unknown"] == 1
    assert link["messages"] - before >= 50  # the IMU's 50 Hz alone
    asks = r.face.counters.interval_requests
    r.source.link.sock.send(_JUNK)  # a request right behind junk still gets through
    r.source.link.send(M.MAVLink_command_long_message(1, 1, 511, 0, 116, 40_000, 0, 0, 0, 0, 0))
    r.run(0.02)
    assert r.face.counters.interval_requests == asks + 1 and r.face.rates.hz["SCALED_IMU2"] == 25.0
