"""MissionGuidance: legs at cruise speed with continuous position/velocity/acceleration, heading rules, speed
changes, acceptance, loiter, home item, RTL, surface, hold, set_current, bad input; the compiled leg reference
limits (autopilot.guidance.limits.DEFAULT)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.guidance.mission import MissionGuidance
from autopilot.guidance.mission_items import MissionItem
from autopilot.types import Reference
from common.geo import DEFAULT_ORIGIN, GeoOrigin
from tests.bits import same_bits

O = DEFAULT_ORIGIN


def wp(seq, n, e, depth, yaw_deg=math.nan, hold=0.0, frame=6, cmd=16):
    lat, lon, _ = O.to_geodetic(n, e, 0.0)
    return MissionItem(
        seq, frame, cmd, param1=hold, param4=yaw_deg, x=round(lat * 1e7), y=round(lon * 1e7), z=-depth
    )


def speed_item(seq, v):
    return MissionItem(seq, 2, 178, param1=1.0, param2=v, param3=-1.0)


def fly(g, eta0=None, dt=0.05, t_max=600.0, perfect=True):
    """Follow the reference perfectly (eta = eta_r). Returns (t, refs, reached list)."""
    eta = np.zeros(6) if eta0 is None else np.asarray(eta0, dtype=float)
    ts, refs, reached = [], [], []
    t = 0.0
    while not g.finished and t < t_max:
        r = g.reference(t, eta)
        ts.append(t)
        refs.append(np.concatenate((r.eta_r, r.eta_r_dot, r.eta_r_ddot)))
        reached += [(s, t) for s in g.pop_reached()]
        if perfect:
            eta = r.eta_r.copy()
        t += dt
    return np.array(ts), np.array(refs), reached


def test_legs_reach_all_waypoints_at_cruise_speed():
    g = MissionGuidance(O)
    g.load([wp(0, 0, 0, 2), wp(1, 10, 0, 2), wp(2, 10, 10, 2)], np.zeros(6))
    _, refs, reached = fly(g)
    assert g.finished and [s for s, _ in reached] == [0, 1, 2]
    speed = np.linalg.norm(refs[:, 6:9], axis=1)
    assert speed.max() == pytest.approx(0.25, rel=1e-6)  # seed 000's cruise speed
    np.testing.assert_allclose(refs[-1, :3], [10, 10, 2], atol=0.02)
    # depth = -altitude and heading along the leg (north, then east)
    mid1 = np.argmin(np.abs(refs[:, 0] - 5.0) + np.abs(refs[:, 1]))
    assert refs[mid1, 5] == pytest.approx(0.0, abs=1e-9)
    mid2 = np.argmin(np.abs(refs[:, 1] - 5.0))
    assert refs[mid2, 5] == pytest.approx(math.pi / 2, abs=1e-6)


def test_reference_is_smooth():
    """Velocity and acceleration continuous: step-to-step changes bounded by a_max dt and jerk dt."""
    g = MissionGuidance(O, max_accel=0.05)
    g.load([wp(0, 3, 0, 1), wp(1, 3, 4, 2), wp(2, 0, 0, 1)], np.zeros(6))
    dt = 0.02
    _, refs, _ = fly(g, dt=dt)
    vel, acc = refs[:, 6:9], refs[:, 12:15]
    assert np.max(np.linalg.norm(acc, axis=1)) <= 0.05 + 1e-9
    assert np.max(np.abs(np.diff(refs[:, :3], axis=0))) <= 0.25 * dt + 1e-9
    assert np.max(np.abs(np.diff(vel, axis=0))) <= 0.05 * dt * 1.01
    assert np.max(np.abs(np.diff(acc, axis=0))) < 0.01  # no acceleration steps (a_max would be 0.05)
    # velocity is the derivative of position (checked numerically)
    num = np.diff(refs[:, :3], axis=0) / dt
    np.testing.assert_allclose(num, 0.5 * (vel[1:] + vel[:-1]), atol=2e-4)
    yaw_rate = refs[:, 11]
    assert np.max(np.abs(yaw_rate)) <= 0.2 + 1e-9


def test_change_speed_and_set_speed():
    g = MissionGuidance(O)
    g.load(
        [wp(0, 5, 0, 1), speed_item(1, 0.5), wp(2, 15, 0, 1), speed_item(3, -1), wp(4, 25, 0, 1)], np.zeros(6)
    )
    _, refs, reached = fly(g)
    x, u = refs[:, 0], np.linalg.norm(refs[:, 6:9], axis=1)
    assert u[x < 5].max() == pytest.approx(0.25, rel=1e-6)
    assert u[(x > 5) & (x < 15)].max() == pytest.approx(0.5, rel=1e-6)
    assert u[x > 15].max() == pytest.approx(0.5, rel=1e-6)  # -1 = no change
    assert [s for s, _ in reached] == [0, 2, 4]  # DO_ item not "reached"
    with pytest.raises(ValueError, match="speed"):
        g.set_speed(float("nan"))
    g.set_speed(0.1)
    assert g.cruise_speed == 0.1


def test_yaw_param_and_hold_time():
    g = MissionGuidance(O)
    g.load([wp(0, 2, 0, 1, yaw_deg=90.0, hold=10.0), wp(1, 4, 0, 1)], np.zeros(6))
    ts, refs, reached = fly(g)
    t0 = dict(reached)[0]
    holding = refs[(ts >= t0) & (ts < t0 + 10.0)]
    assert len(holding) > 100
    assert np.all(np.abs(holding[:, 5] - math.pi / 2) < 1e-6)  # held heading 90 deg
    assert np.all(np.abs(holding[:, 0] - 2.0) < 0.02)
    t_leave = ts[np.argmax((ts > t0) & (refs[:, 0] > 2.01))]
    assert t_leave - t0 >= 10.0  # held 10 s before going on


def test_acceptance_waits_for_the_vehicle():
    g = MissionGuidance(O, acceptance_radius=0.3)
    g.load([wp(0, 2, 0, 0)], np.zeros(6))
    far = np.array([0.0, 0.0, 0.0, 0, 0, 0])
    for k in range(2000):  # reference arrives long before; the vehicle stays at 0
        g.reference(k * 0.1, far)
    assert not g.finished and g.pop_reached() == []
    g.reference(200.0, np.array([1.8, 0.1, 0.0, 0, 0, 0]))  # inside 0.3 m
    assert g.finished and g.reached == [0]


def test_loiter_unlimited_never_finishes():
    g = MissionGuidance(O)
    g.load([wp(0, 1, 0, 1, cmd=17), wp(1, 2, 0, 1)], np.zeros(6))
    _, refs, reached = fly(g, t_max=200)
    assert not g.finished and [s for s, _ in reached] == [0] and g.current_seq == 0
    g.set_current(1)
    fly(g, eta0=refs[-1, :6])
    assert g.finished


def test_item0_home_flag_and_frames():
    items = [wp(0, 50, 50, 0), wp(1, 2, 0, 1)]
    g = MissionGuidance(O, item0_is_home=True)
    g.load(items, np.zeros(6))
    assert g.current_seq == 1
    _, refs, _ = fly(g)
    assert np.max(np.abs(refs[:, 0])) < 2.1  # never went to the home item
    # PX4 convention: item 0 is flown
    g2 = MissionGuidance(O)
    g2.load(items, np.zeros(6))
    assert g2.current_seq == 0
    # AMSL frame with a non-zero origin altitude: z = -(alt - origin alt)
    o2 = GeoOrigin(O.lat_deg, O.lon_deg, 100.0)
    g3 = MissionGuidance(o2)
    lat, lon, _ = o2.to_geodetic(1.0, 0.0, 0.0)
    g3.load(
        [MissionItem(0, 0, 16, param4=math.nan, x=round(lat * 1e7), y=round(lon * 1e7), z=97.0)], np.zeros(6)
    )
    _, refs3, _ = fly(g3)
    assert refs3[-1, 2] == pytest.approx(3.0, abs=1e-6)
    # local NED
    g4 = MissionGuidance(O)
    g4.load([MissionItem(0, 1, 16, param4=math.nan, x=20000, y=-10000, z=-1.5)], np.zeros(6))
    _, refs4, _ = fly(g4)
    np.testing.assert_allclose(refs4[-1, :3], [2.0, -1.0, 1.5], atol=1e-6)


def test_unsupported_commands_skipped_and_bad_frame_rejected():
    g = MissionGuidance(O)
    g.load(
        [wp(0, 1, 0, 1), MissionItem(1, 2, 206, param1=1.0), wp(2, 2, 0, 1)], np.zeros(6)
    )  # 206: DO_SET_CAM
    _, _, reached = fly(g)
    assert [s for s, _ in reached] == [0, 2]
    g.load([wp(0, 1, 0, 1)], np.zeros(6))
    with pytest.raises(ValueError, match="frame 7"):
        g.load([wp(0, 1, 0, 1, frame=7)], np.zeros(6))
    assert g.current_seq == 0  # the old mission is kept
    with pytest.raises(ValueError):
        g.load([wp(0, 1, 0, 1)], [0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="no NAV item"):
        g.set_current(7)
    with pytest.raises(ValueError):
        g.reference(0.0, np.full(6, np.nan))


def test_rtl_surface_hold_and_resume():
    g = MissionGuidance(O)
    start = np.array([1.0, 1.0, 0.0, 0, 0, 0])
    g.load([wp(0, 6, 1, 3), wp(1, 6, 6, 3)], start)
    _, refs, _ = fly(g, eta0=start, t_max=15)  # part way down the first leg
    here = refs[-1, :6]
    g.hold(here)
    _, refs_h, _ = fly(g, eta0=here, t_max=30)
    np.testing.assert_allclose(refs_h[-1, :3], here[:3], atol=1e-9)
    assert g.current_seq == 0  # still the mission's item while holding
    g.resume()
    assert g.current_seq == 0
    g.return_to_launch()
    _, refs_r, _ = fly(g, eta0=here)
    assert g.finished
    np.testing.assert_allclose(refs_r[-1, :3], [1.0, 1.0, 0.0], atol=1e-6)
    # went across at depth first, then up
    mid = refs_r[np.argmin(np.linalg.norm(refs_r[:, :2] - [1.0, 1.0], axis=1))]
    assert mid[2] == pytest.approx(here[2], abs=1e-6)
    g.surface()
    eta_deep = np.array([3.0, 2.0, 4.0, 0, 0, 1.0])
    _, refs_s, _ = fly(g, eta0=eta_deep)
    np.testing.assert_allclose(refs_s[-1, :3], [3.0, 2.0, 0.0], atol=1e-6)
    assert refs_s[-1, 5] == pytest.approx(1.0)  # heading kept on a vertical leg


def test_set_current_ends_a_hold():
    g = MissionGuidance(O)
    g.load([wp(0, 2, 0, 1), wp(1, 4, 0, 1), wp(2, 6, 0, 1)], np.zeros(6))
    g.reference(0.0, np.zeros(6))
    g.hold(np.zeros(6))
    with pytest.raises(ValueError, match="no NAV item"):
        g.set_current(9)
    assert g.mode == "hold"
    g.set_current(2)
    assert g.mode == "mission" and g.current_seq == 2
    _, refs, reached = fly(g)
    assert [s for s, _ in reached] == [2]
    np.testing.assert_allclose(refs[-1, :3], [6, 0, 1], atol=0.02)


def _hold_ref_fresh(g):
    """The oracle: the hold reference built afresh every call (the code before the hold was kept)."""
    rows = np.zeros((3, 6))
    if g._last_ref is not None:
        rows[0] = g._last_ref.eta_r
    return Reference.of_rows(rows)


def test_the_kept_hold_reference_is_the_fresh_one_bit_for_bit():
    """A mission with holds, approaches that wait for a lagging vehicle, a hold and RTL on the way: every
    reference equals, bit for bit, what a twin that builds each hold afresh returns; a new last reference
    gives a new hold."""
    items = [wp(0, 2, 1, 1, hold=1.0), wp(1, 2, 3, 2, yaw_deg=90.0), wp(2, 0, 0, 0.5, hold=0.5)]
    a, b = MissionGuidance(O), MissionGuidance(O)
    b._hold_ref = lambda: _hold_ref_fresh(b)
    rng = np.random.default_rng(5)
    eta = np.zeros(6)
    for g in (a, b):
        g.load(items, eta)
    held_ids, held, t = set(), 0, 0.0
    for k in range(5000):
        t += 0.02
        if k == 900:
            for g in (a, b):
                g.hold(eta)
        if k == 1200:
            for g in (a, b):
                g.resume()
        if k == 2400:
            for g in (a, b):
                g.return_to_launch()
        ra, rb = a.reference(t, eta), b.reference(t, eta)
        for x, y in ((ra.eta_r, rb.eta_r), (ra.eta_r_dot, rb.eta_r_dot), (ra.eta_r_ddot, rb.eta_r_ddot)):
            assert same_bits(x, y), k
        assert a.pop_reached() == b.pop_reached() and a.finished == b.finished
        if not ra.eta_r_dot.any() and not ra.eta_r_ddot.any():
            held_ids.add(id(ra))
            held += 1
        eta = eta + 0.1 * (ra.eta_r - eta) + rng.normal(0.0, 0.002, 6)  # a vehicle that lags behind
    # holds kept (a few objects for hundreds of held steps), and renewed with each last reference
    assert a.finished and held > 500 and 3 <= len(held_ids) < 100, (held, len(held_ids))


def test_acceptance_test_equals_its_elementwise_form():
    """_accepted on Python floats read by tolist: the answer of the element-by-element form on every
    acceptance-axes choice, radii, targets with NaN or infinite coordinates and points on the radius."""
    from autopilot.guidance.mission import _Target

    rng = np.random.default_rng(21)

    def plain(g, eta, tg):
        p, ax, r = tg.pos, g.axes, tg.radius or g.acceptance_radius
        d2 = 0.0
        for i in range(3):
            if ax[i]:
                d = float(eta[i]) - float(p[i])
                d2 += d * d
        return d2 <= r * r

    n = 0
    for axes in [(True, True, True), (False, False, True), (True, True, False), (False, False, False)]:
        g = MissionGuidance(DEFAULT_ORIGIN, acceptance_axes=axes)
        for _ in range(400):
            pos = rng.normal(0, 1, 3)
            if rng.random() < 0.1:
                pos[rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
            radius = None if rng.random() < 0.5 else float(rng.uniform(0.01, 2))
            tg = _Target(-1, pos, 0.0, 0.0, None, radius)
            eta = rng.normal(0, 1, 6)
            if rng.random() < 0.2:  # exactly on the radius along one axis
                eta[:3] = pos
                eta[0] = pos[0] + (radius or g.acceptance_radius)
            assert g._accepted(eta, tg) == plain(g, eta, tg)
            n += 1
    assert n == 1600
