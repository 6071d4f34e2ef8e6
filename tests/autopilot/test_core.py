"""AutopilotCore in-process: modes, arming, missions, controller sample time, bad input, fresh output arrays.

The neighbours are real (vehicle_sim Plant and SensorSuite) but wired directly, without transport: this is the
pure pipeline the autopilot process and the scenario runner share.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.guidance.mission_items import MissionItem
from autopilot.types import Mode
from common.geo import DEFAULT_ORIGIN
from tests.autopilot._streams import imu_stream
from tests.bits import same_bits
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.sensors.suite import SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.model import load_vehicle

MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16


class Loop:
    """Simulator core and autopilot core in one loop (IMU period ticks, control at the core's rate)."""

    def __init__(self, vehicle: str = "bluerov2-heavy", controller: str = "pid", seed: int = 1):
        self.vehicle = load_vehicle(vehicle)
        self.sim = SimulatorCore(Plant(self.vehicle), SensorSuite(seed=seed), len(self.vehicle.thrusters))
        self.cmd = Commander()
        self.core = AutopilotCore(self.vehicle, self.cmd, CoreConfig(controller=controller))
        self.outputs = []

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.sim.period_s)):
            frame, _truth, _ = self.sim.sense()
            t = frame.t_us * 1e-6
            if frame.imu is not None:
                self.core.on_imu(
                    t, frame.imu.accel, frame.imu.gyro, frame.imu.mag if frame.imu.mag_fresh else None
                )
            if frame.pressure is not None:
                self.core.on_pressure(t, frame.pressure.abs_pressure_pa)
            if frame.navfix is not None:
                self.core.on_navfix(t, frame.navfix.position_ned, frame.navfix.velocity_body)
            if self.core.control_due(t):
                out = self.core.step(t)
                self.outputs.append(out)
                self.sim.set_commands(out.commands)
            self.sim.advance()

    def truth_pos(self) -> np.ndarray:
        return np.asarray(self.sim.plant.eta())[:3]


def waypoint(seq: int, north: float, east: float, depth: float) -> MissionItem:
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(north, east, 0.0)
    return MissionItem(
        seq,
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        MAV_CMD_NAV_WAYPOINT,
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=-depth,
        param2=0.3,
    )


def test_disarmed_gives_zero_thrust_and_armed_hold_keeps_the_point():
    loop = Loop()
    loop.run(2.0)
    assert all(np.all(o.commands == 0) for o in loop.outputs)
    assert len(loop.outputs) == pytest.approx(2.0 * 50, abs=1)  # 50 Hz grid over 2 s
    ok, why = loop.cmd.arm()
    assert ok, why
    loop.cmd.set_mode(Mode.HOLD)
    start = loop.truth_pos().copy()
    loop.run(20.0)
    assert np.any(loop.outputs[-1].commands != 0)
    assert np.linalg.norm(loop.truth_pos() - start) < 0.05
    # the estimator knows the simulated earth field's declination (3.4 deg): heading within 0.6 deg of truth
    eta_hat, _ = loop.core.estimator.estimate()
    assert abs(eta_hat[5] - loop.sim.plant.eta()[5]) < 0.01


def test_mission_runs_to_completion_and_reports_progress():
    loop = Loop()
    loop.run(1.0)
    loop.cmd.replace_mission([waypoint(0, 1.0, 0.0, 0.5), waypoint(1, 1.0, 1.0, 1.0)])
    assert loop.cmd.arm()[0]
    assert loop.cmd.start_mission()[0]
    reached: list[int] = []
    for _ in range(60):
        loop.run(1.0)
        reached += [s for o in loop.outputs for s in o.reached]
        loop.outputs.clear()
        if loop.cmd.mission_complete:
            break
    assert loop.cmd.mission_complete
    assert reached == [0, 1]
    assert np.linalg.norm(loop.truth_pos() - [1.0, 1.0, 1.0]) < 0.3


def test_bad_sensor_values_are_refused_and_the_output_stays_finite():
    loop = Loop()
    loop.run(1.0)
    with pytest.raises(ValueError):
        loop.core.on_imu(1.0, [np.nan, 0, -9.8], [0, 0, 0])
    with pytest.raises(ValueError):
        loop.core.on_pressure(1.0, np.inf)
    loop.cmd.arm()
    loop.cmd.set_mode(Mode.HOLD)
    loop.run(1.0)
    assert all(np.all(np.isfinite(o.commands)) for o in loop.outputs)


def test_controller_runs_at_its_own_sample_time():
    loop = Loop()
    loop.run(0.5)
    loop.core.controller.h = 0.2  # a slow controller (seed 000 uses h = 0.2 s) under a 50 Hz loop
    loop.cmd.arm()
    loop.cmd.set_mode(Mode.HOLD)
    loop.outputs.clear()
    loop.run(2.0)
    ran = [o.t for o in loop.outputs if o.controller_ran]
    assert len(loop.outputs) == pytest.approx(100, abs=1)
    assert len(ran) == pytest.approx(10, abs=1)
    assert np.allclose(np.diff(ran), 0.2, atol=1e-6)


def test_core_step_hands_out_fresh_arrays_every_step():
    """The recorder keeps StepOutput's arrays: no step may reuse (and so overwrite) an earlier one's."""
    from autopilot.commander import Commander
    from autopilot.core import AutopilotCore, CoreConfig
    from hil.commands.bench import depth_step_mission
    from vehicles.model import load_vehicle

    core = AutopilotCore(load_vehicle("bluerov2-heavy"), Commander(), CoreConfig())
    outs = []
    for t, acc, gyr, mag in imu_stream(500):
        core.on_imu(t, acc, gyr, mag)
        core.on_pressure(t, 101325.0 + 997.0 * 9.80665 * 0.5)
        if abs(t - 0.2) < 1e-9:
            core.commander.replace_mission(depth_step_mission())
            core.commander.start_mission()
            core.commander.arm(force=True)
        if core.control_due(t):
            out = core.step(t)
            outs.append((out, [x.copy() for x in (out.commands, out.tau, out.eta, out.nu)]))
    assert sum(o.controller_ran for o, _ in outs) > 10
    for out, saved in outs:  # nothing handed out earlier was changed by a later step
        for x, y in zip((out.commands, out.tau, out.eta, out.nu), saved, strict=True):
            assert same_bits(x, y)
    ids = {id(a) for o, _ in outs for a in (o.commands, o.tau, o.eta, o.nu)}
    assert len(ids) == 4 * len(outs)


def test_controller_hooks_follow_a_swapped_controller():
    """The core looks a controller's optional hooks (warnings, notify_saturation) up once per controller
    object: a controller swapped in by set_controller or by assignment gets its own hooks called, the old
    one's no more."""
    from autopilot.control.pid import PIDController

    class Counting(PIDController):
        def __init__(self, vehicle):
            super().__init__(vehicle)
            self.notified = self.warned = 0

        def notify_saturation(self, scale: float) -> None:
            self.notified += 1
            super().notify_saturation(scale)

        def warnings(self) -> list[str]:
            self.warned += 1
            return [f"w{self.warned}"]

    loop = Loop()
    loop.run(0.5)
    loop.cmd.arm()
    loop.cmd.set_mode(Mode.HOLD)
    first, second = Counting(loop.vehicle), Counting(loop.vehicle)
    loop.core.controller = first
    loop.run(0.2)
    assert first.notified == first.warned == 10
    assert loop.outputs[-1].warnings == ["w10"]
    loop.core.controller = second
    loop.run(0.2)
    assert first.notified == 10 and second.notified == second.warned == 10
    loop.core.set_controller("pid")
    loop.run(0.2)
    assert second.notified == 10 and loop.outputs[-1].warnings == []
    loop.core.controller = first  # back to an object seen before
    loop.run(0.1)
    assert first.notified == first.warned == 15


def test_zero_thrust_modes_give_zero_commands():
    loop = Loop()
    loop.run(0.5)
    loop.cmd.arm()
    for mode in (Mode.HOLD, Mode.MANUAL, Mode.HOLD, Mode.ACRO):
        loop.cmd.mode = mode
        loop.outputs.clear()
        loop.run(0.2)
        zero = all(not o.commands.any() and not o.tau.any() for o in loop.outputs)
        assert zero == (mode in (Mode.MANUAL, Mode.ACRO)), mode
