"""FailsafeMonitor (autopilot.failsafe.monitor): every trigger's action, edge behaviour, recovery; the
Commander's
failsafe mode changes and heartbeat state; re-allocation without a lost thruster; degraded control axes;
the estimator coasting without an IMU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.allocation.thrusters import ThrustAllocator
from autopilot.commander import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY, Commander
from autopilot.core import AutopilotCore
from autopilot.estimation.navigation import NavigationEstimator
from autopilot.failsafe.monitor import (
    AXES_FULL,
    AXES_HEAVE_ONLY,
    AXES_NO_XY,
    S_GEOFENCE,
    S_GYRO,
    S_MOTOR_OUTPUTS,
    S_PRESSURE,
    S_VISION_POSITION,
    S_XY_CONTROL,
    SX_LEAK,
    EscObservation,
    FailsafeMonitor,
    FailsafeParams,
    Observation,
    param_specs,
)
from autopilot.gcs.params import ParamRegistry
from autopilot.types import Mode, ParamError
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def rov():
    return load_vehicle("bluerov2-heavy")


def healthy(t: float, n: int = 8, **kw) -> Observation:
    """An observation with every source fresh at loop time t (s); kw overrides."""
    base = dict(
        t=t,
        wall=t,
        armed=True,
        mode=Mode.MISSION,
        gcs_last=t,
        imu_last=t,
        pressure_last=t,
        nav_last=t,
        escs=[EscObservation(t, 0, 0) for _ in range(n)],
        depth_m=2.0,
        home_distance_m=3.0,
    )
    base.update(kw)
    return Observation(**base)


def run(mon: FailsafeMonitor, t0: float, t1: float, dt: float = 0.02, **kw):
    """Step the monitor from t0 to t1; kw are callables of t giving Observation fields. Returns all
    decisions."""
    out = []
    t = t0
    while t <= t1 + 1e-9:
        fields = {k: (v(t) if callable(v) else v) for k, v in kw.items()}
        out.append(mon.update(healthy(t, **fields)))
        t += dt
    return out


def texts(decisions) -> list[str]:
    return [txt for d in decisions for _sev, txt in d.texts]


def modes(decisions) -> list[Mode]:
    return [d.mode for d in decisions if d.mode is not None]


@pytest.fixture
def mon(rov):
    return FailsafeMonitor(FailsafeParams(), b_matrix=rov.b_matrix)


def test_all_healthy_does_nothing(mon):
    ds = run(mon, 0.0, 10.0)
    assert not texts(ds) and not modes(ds)
    assert ds[-1].axes == AXES_FULL and ds[-1].thrusters.all() and ds[-1].unhealthy == 0


@pytest.mark.parametrize(
    "enable,want_mode,word", [(1, None, "warning"), (2, Mode.HOLD, "holding"), (3, Mode.SURFACE, "surfacing")]
)
def test_gcs_loss_per_fs_gcs_enable_and_recovery(rov, enable, want_mode, word):
    mon = FailsafeMonitor(FailsafeParams(gcs_enable=enable, gcs_timeout_s=3.0), b_matrix=rov.b_matrix)
    ds = run(mon, 0.0, 10.0, gcs_last=lambda t: min(t, 2.0))  # last heartbeat at 2 s
    lost_at = next(d for d in ds if d.texts)
    assert "GCS heartbeat lost" in lost_at.texts[0][1] and word in lost_at.texts[0][1]
    assert modes(ds) == ([want_mode] if want_mode else [])  # once, on the edge
    assert "gcs" in ds[-1].active
    back = run(mon, 10.02, 11.0)
    assert texts(back) == ["Failsafe cleared: GCS heartbeat back"] and not modes(back)
    assert "gcs" not in back[-1].active


def test_gcs_loss_needs_a_gcs_first_and_is_off_at_zero(rov):
    mon = FailsafeMonitor(FailsafeParams(gcs_enable=3), b_matrix=rov.b_matrix)
    assert not texts(run(mon, 0.0, 20.0, gcs_last=None))
    off = FailsafeMonitor(FailsafeParams(gcs_enable=0), b_matrix=rov.b_matrix)
    assert not texts(run(off, 0.0, 20.0, gcs_last=0.0))


def test_gcs_hold_is_depth_hold_without_nav(rov):
    mon = FailsafeMonitor(FailsafeParams(gcs_enable=2, gcs_timeout_s=3.0), b_matrix=rov.b_matrix)
    ds = run(mon, 0.0, 6.0, gcs_last=0.0, nav_last=0.0, mode=Mode.DEPTH_HOLD)  # nav lost at 2 s, GCS at 3 s
    assert modes(ds) == [Mode.DEPTH_HOLD]


def test_disarmed_announces_but_changes_no_mode(mon):
    ds = run(mon, 0.0, 3.0, armed=False, imu_last=0.0)
    assert any("IMU lost" in x for x in texts(ds)) and not modes(ds)


def test_imu_loss_surfaces_heave_only_and_clears(mon):
    ds = run(mon, 0.0, 2.0, imu_last=lambda t: min(t, 0.5))
    assert modes(ds) == [Mode.SURFACE]
    assert ds[-1].axes == AXES_HEAVE_ONLY and ds[-1].unhealthy & S_GYRO
    assert ds[-1].disabled & S_XY_CONTROL
    back = run(mon, 2.02, 2.5)
    assert "Failsafe cleared: IMU back" in texts(back) and back[-1].axes == AXES_FULL


def test_nav_loss_degrades_to_depth_heading_hold(mon):
    ds = run(mon, 0.0, 5.0, nav_last=lambda t: min(t, 1.0))
    assert modes(ds) == [Mode.DEPTH_HOLD]
    d = ds[-1]
    assert d.axes == AXES_NO_XY and d.position_lost and d.unhealthy & S_VISION_POSITION
    assert any("nav fix lost" in x for x in texts(ds))
    back = run(mon, 5.02, 6.0)
    assert back[-1].axes == AXES_FULL and not back[-1].position_lost
    assert "Failsafe cleared: nav fix back" in texts(back)


def test_nav_loss_outside_position_modes_keeps_the_mode(mon):
    ds = run(mon, 0.0, 5.0, nav_last=0.0, mode=Mode.DEPTH_HOLD)
    assert not modes(ds) and ds[-1].axes == AXES_NO_XY


@pytest.mark.parametrize("enable,want", [(0, None), (1, None), (2, Mode.DEPTH_HOLD), (3, Mode.SURFACE)])
def test_pressure_loss_per_fs_press_enable(rov, enable, want):
    mon = FailsafeMonitor(FailsafeParams(press_enable=enable), b_matrix=rov.b_matrix)
    ds = run(mon, 0.0, 4.0, pressure_last=0.0)
    assert modes(ds) == ([want] if want else [])
    assert bool(texts(ds)) == (enable > 0)
    assert ds[-1].unhealthy & S_PRESSURE  # the sensor is unhealthy whatever the action


def test_silent_esc_is_masked_then_restored(mon):
    def escs(t):
        e = [EscObservation(t, 0, 0) for _ in range(8)]
        e[3] = EscObservation(min(t, 1.0), 0, 0)
        return e

    ds = run(mon, 0.0, 3.0, escs=escs)
    d = ds[-1]
    assert list(d.thrusters) == [True, True, True, False, True, True, True, True]
    assert d.unhealthy & S_MOTOR_OUTPUTS and not modes(ds)  # 7 of 8 still act on all 6 DOF
    assert any("ESC 3 lost (silent)" in x for x in texts(ds))
    back = run(mon, 3.02, 3.5)
    assert back[-1].thrusters.all() and "Failsafe cleared: ESC 3 back, full allocation" in texts(back)


def test_esc_error_count_rising_or_node_error(mon):
    ds = run(
        mon, 0.0, 1.0, escs=lambda t: [EscObservation(t, int(t > 0.5) * 3, 0)] + [EscObservation(t, 0, 0)] * 7
    )
    assert not ds[-1].thrusters[0] and any("ESC 0 lost (reporting errors)" in x for x in texts(ds))
    later = run(mon, 1.02, 4.0, escs=lambda t: [EscObservation(t, 3, 0)] + [EscObservation(t, 0, 0)] * 7)
    assert later[-1].thrusters[0]  # count stopped rising for esc_error_hold_s: back
    bad = run(mon, 4.02, 4.5, escs=lambda t: [EscObservation(t, 3, 0)] * 7 + [EscObservation(t, 3, 2)])
    assert not bad[-1].thrusters[7]  # NodeStatus health ERROR


def test_dead_thruster_masked_retried_and_back(mon):
    def escs(rpm2):
        return lambda t: (
            [EscObservation(t, 0, 0, 0.3, 1000.0)] * 2
            + [EscObservation(t, 0, 0, 0.3, rpm2(t))]
            + [EscObservation(t, 0, 0, 0.3, 1000.0)] * 5
        )

    ds = run(mon, 0.0, 2.0, escs=escs(lambda t: 0.0))
    assert not ds[-1].thrusters[2] and ds[-1].thrusters.sum() == 7
    assert [x for x in texts(ds) if "thruster 2 not turning" in x] and ds[-1].unhealthy & S_MOTOR_OUTPUTS
    # still dead: masked, given back on trial after dead_retry_s, masked again, announced only once
    ds = run(mon, 2.02, 9.0, escs=escs(lambda t: 0.0))
    assert not [x for x in texts(ds) if "thruster 2" in x]
    assert any(d.thrusters[2] for d in ds) and not ds[-1].thrusters[2]
    # repaired: at its next trial it turns with its command -> back
    ds = run(mon, 9.02, 16.0, escs=escs(lambda t: 1100.0))
    assert "Failsafe cleared: thruster 2 turning again" in texts(ds) and ds[-1].thrusters.all()
    assert ds[-1].unhealthy & S_MOTOR_OUTPUTS == 0


def _esc(t: float, cmd: float, rpm: float, fresh: bool = True) -> EscObservation:
    """An ESC at command cmd reporting rpm; fresh False: the same decoded Status as before (rpm_t 0)."""
    return EscObservation(t, 0, 0, cmd, rpm, rpm_t=t if fresh else 0.0)


def _sweep(t: float) -> float:  # a command swinging 0.2..0.6 with a 2 s period
    return 0.4 + 0.2 * math.sin(math.pi * t)


def test_stuck_thruster_masked_while_its_command_moves_and_back_when_it_follows(mon):
    healthy = run(mon, 0.0, 4.0, escs=lambda t: [_esc(t, _sweep(t), 3000.0 * _sweep(t))] * 8)
    assert healthy[-1].thrusters.all() and not texts(healthy)

    def one_stuck(t):
        return [_esc(t, _sweep(t), 1200.0 if i == 5 else 3000.0 * _sweep(t)) for i in range(8)]

    stuck = run(mon, 4.02, 8.0, escs=one_stuck)
    assert not stuck[-1].thrusters[5] and stuck[-1].thrusters.sum() == 7
    assert [x for x in texts(stuck) if "thruster 5 stuck (rpm 1200" in x]
    assert stuck[-1].unhealthy & S_MOTOR_OUTPUTS

    # masked, it is commanded 0: still at 1200 rpm it stays masked; once it stops, it is given back
    def masked(rpm5):
        return lambda t: [_esc(t, 0.0 if i == 5 else 0.3, rpm5 if i == 5 else 900.0) for i in range(8)]

    held = run(mon, 8.02, 9.0, escs=masked(1200.0))
    assert not held[-1].thrusters[5] and not [x for x in texts(held) if "thruster 5" in x]
    back = run(mon, 9.02, 10.0, escs=masked(0.0))
    assert "Failsafe cleared: thruster 5 follows its command again" in texts(back)
    assert back[-1].thrusters.all() and back[-1].unhealthy & S_MOTOR_OUTPUTS == 0


def test_stale_rpm_or_a_late_command_step_is_not_stuck(mon):
    # the rpm of an undecoded (stale) Status repeats: no judgement without fresh samples
    stale = run(mon, 0.0, 6.0, escs=lambda t: [_esc(t, _sweep(t), 1000.0, fresh=False)] * 8)
    assert stale[-1].thrusters.all() and not texts(stale)

    # a command step the rpm follows 0.3 s later (motor lag + CAN + decoding)
    def step(t):
        c = 0.2 if t < 8.0 else 0.6
        r = 600.0 if t < 8.3 else 1800.0
        return [_esc(t, c, r)] * 8

    late = run(mon, 6.02, 12.0, escs=step)
    assert late[-1].thrusters.all() and not texts(late)

    # a reversal the rpm follows 0.3 s later is no stuck thruster either
    def reverse(t):
        return [_esc(t, 0.4 if t < 14.0 else -0.4, 1500.0 if t < 14.3 else -1500.0)] * 8

    flip = run(mon, 12.02, 18.0, escs=reverse)
    assert flip[-1].thrusters.all() and not texts(flip)


def test_a_stale_zero_rpm_never_makes_a_thruster_dead(mon):
    # the only decoded Status is from before the thrusters started (rpm 0, rpm_t unchanged since)
    ds = run(mon, 0.0, 5.0, escs=lambda t: [_esc(t, 0.3, 0.0, fresh=False)] * 8)
    assert ds[-1].thrusters.all() and not texts(ds)
    # fresh samples of rpm 0 at a real command do
    ds = run(mon, 5.02, 7.0, escs=lambda t: [_esc(t, 0.3, 0.0 if i == 1 else 900.0) for i in range(8)])
    assert not ds[-1].thrusters[1] and [x for x in texts(ds) if "thruster 1 not turning" in x]


def test_thruster_turning_against_its_command_is_stuck(mon):
    def held(t):  # thruster 2 keeps -1222 rpm (its old command) while commanded +0.5
        return [_esc(t, 0.5, -1222.0 if i == 2 else 1900.0) for i in range(8)]

    ds = run(mon, 0.0, 4.0, escs=held)
    assert not ds[-1].thrusters[2] and ds[-1].thrusters.sum() == 7
    assert [x for x in texts(ds) if "thruster 2 stuck (rpm -1222 while commanded +0.50..+0.50)" in x]


def test_small_commands_never_judge_a_thruster(mon):
    ds = run(mon, 0.0, 10.0, escs=lambda t: [EscObservation(t, 0, 0, 0.02, 0.0)] * 8)
    assert ds[-1].thrusters.all() and not texts(ds)


def test_all_escs_silent_surfaces(mon):
    ds = run(mon, 0.0, 3.0, escs=lambda t: [EscObservation(min(t, 1.0), 0, 0)] * 8)
    assert not ds[-1].thrusters.any() and Mode.SURFACE in modes(ds)
    assert any("cannot control every axis" in x for x in texts(ds))


def test_depth_limit_with_hysteresis(rov):
    mon = FailsafeMonitor(FailsafeParams(depth_max_m=10.0), b_matrix=rov.b_matrix)
    ds = run(mon, 0.0, 1.0, depth_m=lambda t: 9.0 + 2 * t)
    assert modes(ds) == [Mode.SURFACE] and ds[-1].unhealthy & S_GEOFENCE
    assert not texts(run(mon, 1.02, 1.5, depth_m=9.8))  # within the 0.5 m hysteresis: still active
    assert "Failsafe cleared: back above FS_DEPTH_MAX" in texts(run(mon, 1.52, 2.0, depth_m=9.0))
    off = FailsafeMonitor(FailsafeParams(depth_max_m=0.0), b_matrix=rov.b_matrix)
    assert not modes(run(off, 0.0, 1.0, depth_m=500.0))


def test_geofence(rov):
    mon = FailsafeMonitor(FailsafeParams(fence_enable=1, fence_radius_m=20.0), b_matrix=rov.b_matrix)
    ds = run(mon, 0.0, 2.0, home_distance_m=lambda t: 15.0 + 5 * t)
    assert modes(ds) == [Mode.SURFACE] and any("geofence" in x for x in texts(ds))
    assert "Failsafe cleared: back inside the geofence" in texts(run(mon, 2.02, 2.5, home_distance_m=10.0))
    off = FailsafeMonitor(FailsafeParams(fence_enable=0, fence_radius_m=20.0), b_matrix=rov.b_matrix)
    assert not modes(run(off, 0.0, 1.0, home_distance_m=100.0))


@pytest.mark.parametrize("enable,want", [(0, None), (1, None), (2, Mode.SURFACE)])
def test_leak(rov, enable, want):
    mon = FailsafeMonitor(FailsafeParams(leak_enable=enable), b_matrix=rov.b_matrix)
    ds = run(mon, 0.0, 1.0, leak=lambda t: t > 0.5)
    assert modes(ds) == ([want] if want else [])
    assert ds[-1].unhealthy_ext & SX_LEAK
    assert bool(texts(ds)) == (enable > 0)


def test_overrun_rate_warns_and_clears(mon):
    ds = run(mon, 0.0, 10.0, overruns=lambda t: int(5 * t))  # 5 overruns/s > FS_OVR_RATE 2
    assert any("overruns" in x for x in texts(ds)) and not modes(ds)
    assert "overruns" in ds[-1].active
    calm = run(mon, 10.02, 20.0, overruns=50)
    assert "Control loop overruns back to normal" in texts(calm)


def test_params_registered_with_bounds_and_whole_numbers():
    p = FailsafeParams()
    reg = ParamRegistry()
    for spec, g, s in param_specs(p):
        assert len(spec.name) <= 16
        reg.add(spec, getter=g, setter=s)
    assert reg.set("FS_GCS_ENABLE", 3) == 3 and p.gcs_enable == 3
    assert reg.set("FENCE_RADIUS", 42.5) == 42.5 and p.fence_radius_m == 42.5
    with pytest.raises(ParamError, match="whole number"):
        reg.set("FS_LEAK_ENABLE", 1.5)
    with pytest.raises(ParamError, match="out of range"):
        reg.set("FS_GCS_ENABLE", 4)
    assert p.leak_enable == 2


def test_commander_failsafe_mode_until_operator_and_heartbeat_state():
    c = Commander()
    c.armed = True
    c.mode = Mode.MISSION
    assert c.system_state() == MAV_STATE_ACTIVE
    assert c.failsafe_set_mode(Mode.SURFACE, "leak")
    assert c.mode is Mode.SURFACE and c.system_state() == MAV_STATE_EMERGENCY
    assert not c.failsafe_set_mode(Mode.HOLD, "GCS lost")  # a hold never replaces a failsafe surface
    ok, _ = c.set_mode(Mode.DEPTH_HOLD)  # the operator takes over
    assert ok and c.failsafe_mode is None and c.system_state() == MAV_STATE_ACTIVE
    c.degraded = True
    assert c.system_state() == MAV_STATE_CRITICAL
    c.position_lost = True
    ok, why = c.set_mode(Mode.HOLD)
    assert not ok and "nav fix lost" in why and c.mode is Mode.DEPTH_HOLD


def test_reallocation_without_a_column_is_its_pseudo_inverse(rov):
    a = ThrustAllocator(rov)
    mask = np.ones(8, dtype=bool)
    mask[3] = False
    a.set_enabled(mask)
    tau = np.array([5.0, -3.0, 8.0, 0.2, -0.3, 0.4])
    f = a.allocate(tau)
    assert f[3] == 0.0
    expect = np.linalg.pinv(rov.b_matrix[:, mask]) @ tau
    np.testing.assert_allclose(f[mask], expect, atol=1e-9)
    np.testing.assert_allclose(a.achieved(f), tau, atol=1e-9)  # 7 thrusters still reach every DOF
    a.set_enabled(np.ones(8, dtype=bool))
    np.testing.assert_allclose(a.allocate(tau), np.linalg.pinv(rov.b_matrix) @ tau, atol=1e-9)


def test_core_axes_and_thruster_mask(rov):
    core = AutopilotCore(rov)
    assert core.set_thrusters_enabled([True] * 7 + [False]) and not core.set_thrusters_enabled(
        [True] * 7 + [False]
    )
    assert not core.allocator.enabled[7]
    core._tau = np.array([10.0, 10.0, 5.0, 1.0, 1.0, 1.0])
    core.set_axes(AXES_NO_XY)
    f, _ = core.allocator.allocate_with_scale(core._tau * core.axes)
    tau = core.allocator.achieved(f)
    assert abs(tau[0]) < 1e-9 and abs(tau[1]) < 1e-9 and tau[2] == pytest.approx(5.0)


def test_estimator_keeps_tracking_depth_without_imu():
    est = NavigationEstimator()
    t = 0.0
    for _ in range(250):  # 1 s of IMU + pressure at 2 m
        t += 0.004
        est.update_imu(t, [0, 0, -9.80665], [0, 0, 0])
        if round(t / 0.004) % 5 == 0:
            est.update_pressure(t, est.p_atm + est.rho * 9.80665 * 2.0)
    # IMU lost; the vehicle rises at 0.2 m/s for 10 s (2 m -> 0 m), pressure still at 50 Hz
    for k in range(500):
        t += 0.02
        depth = max(2.0 - 0.2 * 0.02 * (k + 1), 0.0)
        est.update_pressure(t, est.p_atm + est.rho * 9.80665 * depth)
    eta, _ = est.estimate()
    assert eta[2] == pytest.approx(0.0, abs=0.15), "depth estimate froze without the IMU"
    assert math.isfinite(est.x[2, 1])


def test_heartbeat_state_and_sys_status_extended_bits_on_the_wire():
    from autopilot.gcs.personality import get_personality
    from autopilot.gcs.telemetry import TelemetryBuilder
    from autopilot.gcs.view import VehicleView

    c = Commander()
    b = TelemetryBuilder(get_personality("ardusub"), c)
    c.armed, c.mode = True, Mode.MISSION
    assert b.heartbeat().system_status == MAV_STATE_ACTIVE
    c.failsafe_set_mode(Mode.SURFACE, "leak")
    hb = b.heartbeat()
    assert hb.system_status == MAV_STATE_EMERGENCY and hb.custom_mode == 9  # ArduSub SURFACE
    view = VehicleView(sensors_present_ext=SX_LEAK, sensors_enabled_ext=SX_LEAK, sensors_health_ext=0)
    (msg,) = b.build("SYS_STATUS", view)
    assert msg.onboard_control_sensors_present_extended == SX_LEAK
    assert msg.onboard_control_sensors_health_extended == 0
