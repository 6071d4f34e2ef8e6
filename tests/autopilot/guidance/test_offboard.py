"""autopilot.guidance.offboard: OFFBOARD set-points -> Reference (type_mask, frames, stamps, extrapolation,
loss)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.core import AutopilotCore
from autopilot.guidance.offboard import (
    ACC_IGNORE,
    ATTITUDE_IGNORE,
    MAV_FRAME_LOCAL_NED,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_RATE_IGNORE,
    OffboardSetpoints,
)
from autopilot.types import Mode, Reference
from common.frames import euler_to_quat
from hil.run.gcs_side import setpoint_messages, wire_roundtrip


def pos_msg(ms=0, frame=MAV_FRAME_LOCAL_NED, mask=0, p=(1.0, 2.0, 3.0), v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0),
            yaw=0.5, yaw_rate=0.0):  # fmt: skip
    return mav.MAVLink_set_position_target_local_ned_message(ms, 1, 1, frame, mask, *p, *v, *a, yaw, yaw_rate)


def att_msg(
    ms=0, phi=0.0, theta=0.2, rates=(0.0, 0.0, 0.0), mask=mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
):
    return mav.MAVLink_set_attitude_target_message(
        ms, 1, 1, mask, list(euler_to_quat(phi, theta, 1.0)), *rates, 0
    )


def test_position_target_with_velocity_and_acceleration_extrapolates():
    """p = (1, 2, 3), v = (0.5, 0, -0.1), a = (0, 0.2, 0) at t = 10 s; at t = 12 s (hand):
    x = 1 + 0.5 * 2 = 2; y = 2 + 0.2 * 4 / 2 = 2.4; z = 3 - 0.2 = 2.8; y_dot = 0.4; yaw = 0.5 + 0.1 * 2."""
    ob = OffboardSetpoints()
    ob.engage(10.0, np.zeros(6))
    assert ob.on_message(pos_msg(p=(1, 2, 3), v=(0.5, 0, -0.1), a=(0, 0.2, 0), yaw=0.5, yaw_rate=0.1), 10.0)
    ob.reference(10.0)
    r = ob.reference(12.0)
    assert r.eta_r[:3] == pytest.approx([2.0, 2.4, 2.8])
    assert r.eta_r_dot[:3] == pytest.approx([0.5, 0.4, -0.1])
    assert r.eta_r_ddot[1] == pytest.approx(0.2)
    assert r.eta_r[5] == pytest.approx(0.7) and r.eta_r_dot[5] == pytest.approx(0.1)
    assert r.eta_r[3] == 0.0 and r.eta_r[4] == 0.0  # roll, pitch: the pose at entry


def test_type_mask_ignored_groups():
    """Velocity-only x/y/z (position ignored) integrates from where the reference is; yaw ignored keeps it."""
    ob = OffboardSetpoints()
    ob.engage(0.0, np.array([5.0, 6.0, 7.0, 0.0, 0.0, 1.0]))
    mask = POS_IGNORE | ACC_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE | YAW_RATE_IGNORE
    ob.on_message(pos_msg(mask=mask, p=(math.nan,) * 3, v=(1.0, 0.0, 0.5)), 1.0)
    r = ob.reference(3.0)
    assert r.eta_r[:3] == pytest.approx([7.0, 6.0, 8.0])  # from (5, 6, 7) at t = 1 s, 2 s at (1, 0, 0.5)
    assert r.eta_r[5] == 1.0 and r.eta_r_dot[5] == 0.0
    ob.on_message(pos_msg(mask=VEL_IGNORE | ACC_IGNORE, p=(0.0, 0.0, 1.0), v=(math.nan,) * 3), 3.0)
    r = ob.reference(4.0)
    assert r.eta_r[:3] == pytest.approx([0.0, 0.0, 1.0]) and np.all(r.eta_r_dot[:3] == 0.0)


def test_attitude_target_gives_roll_pitch_and_euler_rates():
    """q of (phi, theta, psi) = (0.1, 0.2, 1.0): roll 0.1, pitch 0.2; yaw not taken. Body rates (0, 0.05, 0)
    at phi = 0.1: theta_dot = cos(0.1) * 0.05, phi_dot = sin(0.1) tan(0.2) * 0.05 (Fossen 2.28)."""
    ob = OffboardSetpoints()
    ob.engage(0.0, np.zeros(6))
    ob.on_message(att_msg(phi=0.1, theta=0.2, rates=(0.0, 0.05, 0.0)), 0.0)
    r = ob.reference(0.0)
    assert r.eta_r[3:5] == pytest.approx([0.1, 0.2]) and r.eta_r[5] == 0.0
    assert r.eta_r_dot[4] == pytest.approx(math.cos(0.1) * 0.05)
    assert r.eta_r_dot[3] == pytest.approx(math.sin(0.1) * math.tan(0.2) * 0.05)
    ob.on_message(att_msg(mask=ATTITUDE_IGNORE | 64, rates=(0.0, 0.0, 0.0)), 0.0)  # rates only: hold attitude
    r = ob.reference(1.0)
    assert r.eta_r[4] == pytest.approx(0.2 + math.cos(0.1) * 0.05 * 0.0) and r.eta_r_dot[4] == 0.0


def test_malformed_setpoints_are_counted_and_change_nothing():
    ob = OffboardSetpoints()
    ob.engage(0.0, np.zeros(6))
    assert not ob.on_message(pos_msg(p=(math.nan, 0, 0)), 0.0)
    assert not ob.on_message(pos_msg(frame=mav.MAV_FRAME_BODY_NED), 0.0)
    assert not ob.on_message(pos_msg(mask=mav.POSITION_TARGET_TYPEMASK_FORCE_SET), 0.0)
    assert not ob.on_message(pos_msg(yaw=math.inf), 0.0)
    bad_q = mav.MAVLink_set_attitude_target_message(0, 1, 1, 64, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0)
    assert not ob.on_message(bad_q, 0.0)
    assert not ob.on_message(att_msg(rates=(math.nan, 0.0, 0.0)), 0.0)
    assert not ob.on_message(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 0.0)
    assert (ob.stats.bad_value, ob.stats.bad_frame, ob.stats.received) == (4, 2, 0)
    assert np.all(ob.reference(1.0).eta_r == 0.0)


def test_stamped_setpoints_apply_when_due_and_late_ones_are_counted():
    """Stamped: a set-point for t = 2.0 s (time_boot_ms 2000) waits until the step at 2.0 s; one that arrives
    after its step still applies (extrapolated from its stamp) and counts as late."""
    ob = OffboardSetpoints(stamped=True)
    ob.engage(1.0, np.zeros(6))
    ob.on_message(pos_msg(ms=2000, p=(1.0, 0.0, 0.0)), 0.5)
    assert ob.reference(1.98).eta_r[0] == 0.0
    assert ob.reference(2.0).eta_r[0] == 1.0
    ob.reference(2.02)  # the step at 2.02 s runs before the set-point for 2.01 s arrives
    ob.on_message(pos_msg(ms=2010, p=(2.0, 0.0, 0.0), v=(1.0, 0.0, 0.0)), 2.02)
    assert ob.stats.late == 1
    assert ob.reference(2.03).eta_r[0] == pytest.approx(2.02)


def test_wire_setpoints_reproduce_the_reference():
    """setpoint_messages + wire (float32) + decode gives the reference back to float32 precision."""
    ref = Reference(
        [3.0, -1.0, 0.8, 0.0, 0.17, 0.39], [1.0, 0.2, 0.02, 0.0, 0.004, 0.01], [0, 0.1, 0, 0, 0, 0]
    )
    ob = OffboardSetpoints(stamped=True)
    ob.engage(0.0, np.zeros(6))
    for m in wire_roundtrip(setpoint_messages(ref, 5000)):
        assert ob.on_message(m, 0.0)
    r = ob.reference(5.0)
    assert r.eta_r == pytest.approx(ref.eta_r, abs=1e-6)
    assert r.eta_r_dot == pytest.approx(ref.eta_r_dot, abs=1e-6)
    assert r.eta_r_ddot[:3] == pytest.approx(ref.eta_r_ddot[:3], abs=1e-6)


def test_core_follows_setpoints_and_holds_when_they_stop():
    """AutopilotCore in GUIDED: the set-point is the reference; 1 s (OFB timeout) without set-points
    switches to HOLD with a notice, holding where the vehicle is."""
    from vehicles.model import load_vehicle

    core = AutopilotCore(load_vehicle("bluerov2-heavy"))
    core.estimator.estimate = lambda: (np.zeros(6), np.zeros(6))
    core.commander.arm(force=True)
    core.commander.set_mode(Mode.GUIDED)
    core.offboard.on_message(pos_msg(p=(1.0, 0.0, 2.0), yaw=0.0), 0.0)
    out = core.step(0.0)
    assert out.ref.eta_r[:3] == pytest.approx([1.0, 0.0, 2.0])
    t, notices = 0.0, []
    while core.commander.mode is Mode.GUIDED and t < 2.0:
        t += core.period
        notices += core.step(t).notices
    assert core.commander.mode is Mode.HOLD and 1.0 < t <= 1.0 + 2 * core.period
    assert notices and "lost" in notices[0]
    assert core.step(t + core.period).ref.eta_r[:3] == pytest.approx([0.0, 0.0, 0.0])


class _PlainTrajectories:
    """The oracle of the compiled set-point trajectories (autopilot.guidance.kernels.setpoint_apply and
    setpoint_reference): the same per-DOF formulas on numpy scalars, one DOF at a time."""

    def __init__(self, eta, t):
        self.p, self.v, self.a, self.t = np.array(eta, float), np.zeros(6), np.zeros(6), np.full(6, float(t))

    def at(self, i, t):
        dt = t - self.t[i]
        return self.p[i] + self.v[i] * dt + 0.5 * self.a[i] * dt * dt, self.v[i] + self.a[i] * dt

    def apply(self, sp):
        for i in sp.dofs:
            p_now, _ = self.at(i, sp.stamp_s)
            self.p[i] = sp.pos[i] if math.isfinite(sp.pos[i]) else p_now
            self.v[i] = sp.rate[i] if math.isfinite(sp.rate[i]) else 0.0
            self.a[i] = sp.acc[i] if math.isfinite(sp.acc[i]) else 0.0
            self.t[i] = sp.stamp_s

    def reference(self, t):
        pairs = [self.at(i, t) for i in range(6)]
        return np.array([p for p, _ in pairs]), np.array([d for _, d in pairs]), self.a.copy()


def test_compiled_trajectories_equal_the_plain_formulas_bit_for_bit():
    """Random stamped set-points (ignored groups as NaN, DOFs of both messages, out-of-order stamps) through
    OffboardSetpoints and through the plain per-DOF formulas: every reference equal to the last bit."""
    from autopilot.guidance.offboard import Setpoint

    rng = np.random.default_rng(7)
    eta0 = rng.normal(size=6)
    off = OffboardSetpoints(stamped=True)
    off.engage(0.0, eta0)
    plain = _PlainTrajectories(eta0, 0.0)
    t = 0.0
    for k in range(300):
        t += 0.02
        for _ in range(int(rng.integers(0, 3))):
            rows = rng.normal(size=(3, 6))
            rows[rng.random((3, 6)) < 0.3] = np.nan  # ignored fields: continue / zero
            dofs = (0, 1, 2, 5) if rng.random() < 0.5 else (3, 4)
            stamp = t + float(rng.uniform(-0.03, 0.01))  # some late, some due now
            sp = Setpoint(stamp, rows[0], rows[1], rows[2], dofs)
            off.push(sp)
        due = sorted((e for e in off._queue if e[0] <= t + 1e-6), key=lambda e: (e[0], e[1]))
        for _stamp, _seq, sp in due:
            plain.apply(sp)
        ref = off.reference(t)
        want = plain.reference(t)
        for got, exp in zip((ref.eta_r, ref.eta_r_dot, ref.eta_r_ddot), want):
            assert got.tobytes() == exp.tobytes(), k
    assert off.stats.applied > 200


def test_setpoints_out_of_order_are_queued_by_stamp_then_arrival():
    """push: the in-order append and the sorted insert keep the queue ordered by (stamp, arrival)."""
    from autopilot.guidance.offboard import Setpoint

    off = OffboardSetpoints(stamped=True)
    nan = np.full(6, np.nan)
    for stamp in (0.1, 0.3, 0.2, 0.3, 0.05, 0.3):
        off.push(Setpoint(stamp, nan, nan, nan, (0,)))
    keys = [(e[0], e[1]) for e in off._queue]
    assert keys == sorted(keys) and [k[0] for k in keys] == [0.05, 0.1, 0.2, 0.3, 0.3, 0.3]
    assert [k[1] for k in keys[3:]] == [1, 3, 5]


def test_attitude_target_angles_are_those_of_the_normalised_quaternion_array():
    """decode_attitude_target's roll and pitch: bit for bit the ZYX angles of np.array(q) / |q| through
    common.frames.quat_to_euler (the numpy form it stands for), for quaternions of any accepted norm."""
    from autopilot.guidance.offboard import decode_attitude_target
    from common.frames import quat_to_euler

    rng = np.random.default_rng(11)
    for _ in range(300):
        q = rng.normal(size=4)
        q *= rng.uniform(0.6, 3.0) / np.linalg.norm(q)
        msg = mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, list(q), 0.1, -0.2, 0.0, 0.0)
        sp = decode_attitude_target(msg, 0.0)
        qf = [float(v) for v in msg.q]
        phi, theta, _ = quat_to_euler(np.array(qf) / math.sqrt(sum(v * v for v in qf)))
        assert (sp.pos[3], sp.pos[4]) == (phi, theta)
