"""Waypoints passed without stopping: the reference blends through corners inside the acceptance radius, at
the speed the vehicle's limits allow, and stops only at holds and at the end; heading modes; the GCS's speed
change on the leg being flown. bluerov2-heavy with pid's limits (autopilot.guidance.limits), the reference
followed perfectly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.guidance.limits import controller_limits
from autopilot.guidance.mission import (
    HEADING_ALONG,
    HEADING_HOLD,
    HEADING_ITEM,
    HEADING_NEXT,
    HEADING_THRUST,
    MissionGuidance,
)
from autopilot.guidance.planner import BLEND_SHARE
from tests.autopilot.guidance.test_guidance import O, fly, wp
from vehicles.model import load_vehicle

LIM = controller_limits(load_vehicle("bluerov2-heavy"), "pid")
SQUARE = [(0, 0, 2), (3, 0, 2), (3, 3, 2), (0, 3, 2), (0, 0, 2)]  # hil/scenarios/bluerov2-square.toml
R = 0.3


def square(hold_at=(), **kw):
    g = MissionGuidance(O, cruise_speed=0.3, acceptance_radius=R, limits=LIM, **kw)
    items = [wp(i, *p, hold=5.0 if i in hold_at else 0.0) for i, p in enumerate(SQUARE)]
    g.load(items, np.array([0, 0, 1.66, 0, 0, 0.0]))
    return g


def _inside(ts, refs, corner, radius=R):
    """(first, last) time the reference is within radius of corner."""
    d = np.linalg.norm(refs[:, :3] - np.asarray(corner, dtype=float), axis=1)
    w = ts[d <= radius]
    return w[0], w[-1]


def test_corners_are_passed_moving_and_quickly():
    """The corner pause of the rest-to-rest legs (yaw turn in place, 14.7 s for 90 deg at 0.2 rad/s, plus
    two 9 s ramps) is gone: at each corner the reference keeps > 2/3 of the cruise speed, spends < 3 s within
    the radius, and the 12 m square takes < 50 s (was ~122 s flown)."""
    g = square()
    ts, refs, reached = fly(g, eta0=[0, 0, 1.66, 0, 0, 0], dt=0.02)
    assert [s for s, _ in reached] == [0, 1, 2, 3, 4]
    speed = np.linalg.norm(refs[:, 6:9], axis=1)
    for corner in SQUARE[1:4]:
        t_in, t_out = _inside(ts, refs, corner)
        assert t_out - t_in < 3.0
        near = (ts >= t_in) & (ts <= t_out)
        assert speed[near].min() > 0.2
        # the blend stays within its share of the radius
        assert np.linalg.norm(refs[:, :3] - corner, axis=1).min() <= BLEND_SHARE * R + 1e-9
    assert ts[-1] < 50.0
    assert speed[-1] == 0.0  # the last waypoint at rest
    np.testing.assert_allclose(refs[-1, :3], g._targets[-1].pos, atol=1e-9)


def test_limits_and_continuity():
    g = square()
    dt = 0.01
    _, refs, _ = fly(g, eta0=[0, 0, 1.66, 0, 0, 0], dt=dt)
    vel, acc = refs[:, 6:9], refs[:, 12:15]
    assert np.max(np.linalg.norm(acc, axis=1)) <= LIM.accel * (1 + 1e-9)
    assert np.max(np.linalg.norm(np.diff(vel, axis=0), axis=1)) <= LIM.accel * dt * 1.01  # no velocity step
    jerk = np.linalg.norm(np.diff(acc, axis=0), axis=1) / dt
    assert jerk.max() <= 6 * 0.3 * math.sqrt(2) / LIM.min_ramp_s**2 * 1.05  # smoothstep's peak jerk, no steps
    num = np.diff(refs[:, :3], axis=0) / dt  # velocity is the derivative of position
    np.testing.assert_allclose(num, 0.5 * (vel[1:] + vel[:-1]), atol=1e-5)
    assert np.max(np.abs(refs[:, 11])) <= LIM.yaw_rate * (1 + 1e-9)
    assert np.max(np.abs(refs[:, 17])) <= LIM.yaw_accel * (1 + 1e-6)


def test_a_hold_waypoint_is_reached_at_rest_and_held():
    g = square(hold_at=(2,))
    ts, refs, reached = fly(g, eta0=[0, 0, 1.66, 0, 0, 0], dt=0.02)
    t2 = dict(reached)[2]
    speed = np.linalg.norm(refs[:, 6:9], axis=1)
    held = (ts >= t2) & (ts < t2 + 5.0)
    at = g._targets[2].pos  # SQUARE[2] as lat/lon degE7 carry it (within 1 cm)
    assert np.all(speed[held] == 0.0) and np.all(np.linalg.norm(refs[held, :3] - at, axis=1) < 1e-9)
    t_in, t_out = _inside(ts, refs, SQUARE[1])  # the corner before it is still passed moving
    assert speed[(ts >= t_in) & (ts <= t_out)].min() > 0.2


def _heading_on_leg(ts, refs, a, b):
    mid = (np.asarray(a, float) + np.asarray(b, float)) / 2
    k = np.argmin(np.linalg.norm(refs[:, :3] - mid, axis=1))
    return refs[k, 5]


@pytest.mark.parametrize("mode", [HEADING_ITEM, HEADING_NEXT, HEADING_ALONG])
def test_heading_follows_the_track_while_moving(mode):
    g = square(heading_mode=mode)
    ts, refs, _ = fly(g, eta0=[0, 0, 1.66, 0, 0, 0], dt=0.02)
    want = [0.0, math.pi / 2, math.pi, -math.pi / 2]
    for k, psi in enumerate(want):
        got = _heading_on_leg(ts, refs, SQUARE[k], SQUARE[k + 1])
        assert abs(math.remainder(got - psi, 2 * math.pi)) < 0.05, (mode, k)
    speed = np.linalg.norm(refs[:, 6:9], axis=1)
    turning = np.abs(refs[:, 11]) > 1e-6
    assert speed[turning & (ts > 5)].min() > 0.1  # turns happen while moving, not in place
    t_turn = ts[turning & (np.abs(refs[:, 1]) > 0.01)]  # first turn: at the corner (3, 0)
    t_in, _ = _inside(ts, refs, SQUARE[1])
    if mode == HEADING_NEXT:
        assert t_turn[0] >= t_in  # turns once the target changes
    else:
        assert t_turn[0] < t_in + 1.0  # centred on the corner


def test_held_heading_and_item_yaw():
    g = square(heading_mode=HEADING_HOLD)
    _, refs, _ = fly(g, eta0=[0, 0, 1.66, 0, 0, 0.3], dt=0.05)
    assert np.all(np.abs(refs[:, 5] - 0.3) < 1e-12)
    g = MissionGuidance(O, cruise_speed=0.3, limits=LIM, heading_mode=HEADING_ITEM)
    g.load([wp(0, 0, 0, 2), wp(1, 3, 0, 2, yaw_deg=90.0), wp(2, 3, 3, 2)], np.array([0, 0, 2, 0, 0, 0.0]))
    _, refs, _ = fly(g, eta0=[0, 0, 2, 0, 0, 0], dt=0.05)
    k = np.argmin(np.abs(refs[:, 0] - 2.0))  # on the leg to item 1: its yaw, turned while moving
    assert refs[k, 5] == pytest.approx(math.pi / 2, abs=1e-6)


def test_thrust_heading_flies_every_leg_off_its_course_with_small_turns():
    """WP_YAW_MODE 4: the first leg turns to the least-thrust offset nearest the start heading (-38 deg, the
    first on the tie); at each 90 deg corner the nearest offset off the next course is 14 deg away (-52 deg =
    90 - 142), so the square is flown between -38 and -52 deg (14 deg turns instead of 90), every leg 38 or
    142 deg off its course (a vectored thruster pair nearly along the track)."""
    g = square(heading_mode=HEADING_THRUST)
    ts, refs, reached = fly(g, eta0=[0, 0, 1.66, 0, 0, 0], dt=0.02)
    assert [s for s, _ in reached] == [0, 1, 2, 3, 4]
    late = refs[ts > 5.0, 5]
    assert late.min() >= math.radians(-52) - 1e-9 and late.max() <= math.radians(-38) + 1e-9
    for k in range(4):
        a, b = np.asarray(SQUARE[k], float), np.asarray(SQUARE[k + 1], float)
        course = math.atan2(b[1] - a[1], b[0] - a[0])
        off = math.degrees(math.remainder(_heading_on_leg(ts, refs, a, b) - course, 2 * math.pi))
        assert round(abs(off)) in (38, 142), (k, off)


def test_gcs_speed_change_takes_effect_on_the_current_leg():
    g = MissionGuidance(O, cruise_speed=0.3, limits=LIM)
    g.load([wp(0, 0, 0, 2), wp(1, 20, 0, 2)], np.array([0, 0, 2, 0, 0, 0.0]))
    eta, t, dt = np.array([0, 0, 2, 0, 0, 0.0]), 0.0, 0.02
    refs = []
    while not g.finished and t < 200:
        if abs(t - 20.0) < dt / 2:
            g.set_speed(0.6)  # mid-leg, cruising at 0.3
        r = g.reference(t, eta)
        refs.append(np.concatenate((r.eta_r, r.eta_r_dot, r.eta_r_ddot)))
        eta = r.eta_r.copy()
        t += dt
    refs = np.array(refs)
    speed = np.linalg.norm(refs[:, 6:9], axis=1)
    assert speed[: int(19.9 / dt)].max() == pytest.approx(0.3, rel=1e-9)
    assert speed.max() == pytest.approx(0.6, rel=1e-9)  # the same leg, faster
    assert np.max(np.linalg.norm(np.diff(refs[:, 6:9], axis=0), axis=1)) <= LIM.accel * dt * 1.01
    assert np.max(np.linalg.norm(refs[:, 12:15], axis=1)) <= LIM.accel * (1 + 1e-9)
    np.testing.assert_allclose(refs[-1, :3], g._targets[-1].pos, atol=1e-9)
