"""The fast paths of the hot loops give the same results as the reference implementations they stand in for
(the dronecan package's CRC, the numpy PID law and allocation, ...)."""

from __future__ import annotations

import random

import numpy as np
import pytest
from dronecan.dsdl.common import crc16_from_bytes

from bridge.can.mcast import crc16_ccitt


def test_mcast_crc_equals_dronecan_crc16_on_random_bodies():
    rng = random.Random(7)
    for n in [0, 1, 2, 6, 14, 64, 74, *range(3, 80, 7)]:
        for _ in range(20):
            body = bytes(rng.randrange(256) for _ in range(n))
            assert crc16_ccitt(body) == crc16_from_bytes(body)
    assert crc16_ccitt(b"123456789") == 0x29B1  # the check value of CRC-16-CCITT-FALSE


# --------------------------------------------------------------------------------------------- PID law
def _pid_numpy(c, t, eta, nu, ref):
    """The PID law in its numpy form (the controller's update() before autopilot.control.pid_kernel)."""
    from common.frames import cross3, jacobian_inv, restoring_forces, rot_nb, t_theta_inv, wrap_angle

    if c._in_hold(t):
        return c.tau.copy()
    dt = c._elapsed(t)
    v = c._values
    jinv = jacobian_inv(eta)
    r = rot_nb(eta[3], eta[4], eta[5])
    err = eta - ref.eta_r
    err[3:] = wrap_angle(err[3:])
    e = jinv @ err
    nu_r = jinv @ ref.eta_r_dot
    e_v = nu - nu_r
    a_r = np.zeros(6)
    a_r[:3] = r.T @ ref.eta_r_ddot[:3] - cross3(nu[3:], r.T @ ref.eta_r_dot[:3])
    a_r[3:] = t_theta_inv(eta[3], eta[4]) @ ref.eta_r_ddot[3:]
    if dt > 0:
        zone = np.repeat([v["PID_IZONE_T"], v["PID_IZONE_R"]], 3)
        e_int = np.concatenate((err[:3], e[3:]))
        new_i = c.integral + np.where(np.abs(e_int) <= zone, e_int, 0.0) * dt
        if c.saturated:
            grow = np.abs(new_i) > np.abs(c.integral)
            new_i = np.where(grow, c.integral, new_i)
        c.integral = new_i
        c._clamp_integral()
    ff = (
        v["PID_FF_ACC"] * (c.m @ a_r)
        + v["PID_FF_DAMP"] * (c.d_lin @ nu_r + c.d_quad @ (np.abs(nu_r) * nu_r))
        + v["PID_FF_G"] * restoring_forces(eta, c.weight_n, c.buoyancy_n, c.r_g, c.r_b)
    )
    i_body = np.concatenate((r.T @ c.integral[:3], c.integral[3:]))
    tau = ff - c.kp * e - c.kd * e_v - c.ki * i_body
    c.tau, c.e, c.e_v, c.t_last = tau, e, e_v, float(t)
    return tau.copy()


@pytest.mark.parametrize("vehicle", ["bluerov2-heavy", "auv-6dof", "seed-uuv"])
def test_compiled_pid_law_equals_numpy_form(vehicle):
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    veh = load_vehicle(vehicle)
    fast, ref_c = PIDController(veh), PIDController(veh)
    rng = np.random.default_rng(3)
    for k in range(400):
        t = 0.02 * k
        eta = rng.normal(0, [2, 2, 2, 0.3, 0.3, 3.5])
        nu = rng.normal(0, [0.3, 0.3, 0.3, 0.2, 0.2, 0.2])
        ref = Reference(rng.normal(0, [2, 2, 2, 0.1, 0.1, 3]), rng.normal(0, 0.2, 6), rng.normal(0, 0.05, 6))
        if k % 50 == 0:
            ref = Reference(eta + rng.normal(0, 0.05, 6))  # inside the integration zone
        sat = bool(k % 7 == 0)
        fast.saturated = ref_c.saturated = sat
        a = fast.update(t, eta, nu, ref)
        b = _pid_numpy(ref_c, t, eta.copy(), nu.copy(), ref)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fast.integral, ref_c.integral, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(fast.e, ref_c.e, rtol=1e-12, atol=1e-14)
    assert np.any(fast.integral != 0)


def test_compiled_pid_still_refuses_bad_input():
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    c = PIDController(load_vehicle("bluerov2-heavy"))
    with pytest.raises(ValueError, match="non-finite"):
        c.update(0.0, np.array([0, 0, np.nan, 0, 0, 0]), np.zeros(6), Reference(np.zeros(6)))
    with pytest.raises(ValueError, match="6 elements"):
        c.update(0.0, np.zeros(5), np.zeros(6), Reference(np.zeros(6)))
    bad = Reference(np.zeros(6))
    bad.eta_r_dot[2] = np.inf
    with pytest.raises(ValueError, match="non-finite reference"):
        c.update(0.0, np.zeros(6), np.zeros(6), bad)
    assert c.t_last is None and not c.integral.any()


# --------------------------------------------------------------------------------------------- allocation
@pytest.mark.parametrize("vehicle", ["bluerov2-heavy", "ac-rov", "auv-6dof"])
def test_compiled_allocation_equals_numpy_form(vehicle):
    from autopilot.allocation.thrusters import ThrustAllocator
    from vehicles.model import load_vehicle

    al = ThrustAllocator(load_vehicle(vehicle))
    rng = np.random.default_rng(5)
    saw_saturation = False
    for k in range(300):
        if k == 150 and al.n > 2:
            mask = np.ones(al.n, dtype=bool)
            mask[1] = False
            al.set_enabled(mask)
        tau = rng.normal(0, 60.0 if k % 3 else 5.0, 6)
        f, s = al.allocate_with_scale(tau)
        f_ref = al.pinv @ tau  # the numpy form of the allocator before allocation_kernels
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(f_ref > 0, al.f_max / f_ref, np.where(f_ref < 0, al.f_min / f_ref, np.inf))
        s_ref = max(float(min(1.0, np.min(ratio))), 0.0)
        assert s == pytest.approx(s_ref, rel=1e-13)
        np.testing.assert_allclose(f, f_ref * s_ref, rtol=1e-12, atol=1e-12)
        saw_saturation |= s < 1.0
        c = al.commands(f)
        c_ref = np.zeros(al.n)
        for i, (f_tab, c_tab) in enumerate(al._tables):
            if al.enabled[i] and f[i] != 0.0:
                c_ref[i] = np.interp(f[i], f_tab, c_tab)
        np.testing.assert_array_equal(c, np.clip(c_ref, -1.0, 1.0))
    assert saw_saturation


# --------------------------------------------------------------------------------------------- RawCommand
def test_raw_command_frames_byte_identical_to_dronecan():
    import dronecan
    from dronecan import transport

    from bridge.dronecan.raw_command_fast import raw_command_frames

    rng = random.Random(11)
    cases = [[], [0], [8191], [-8192], [-1, 1], [8191] * 20, [-8192] * 20]
    cases += [[rng.randint(-8192, 8191) for _ in range(rng.randint(1, 20))] for _ in range(300)]
    for k, raw in enumerate(cases):
        node, tid, prio = rng.randint(1, 127), k % 40, rng.choice([0, 20, 30, 31])
        ref = transport.Transfer(
            payload=dronecan.uavcan.equipment.esc.RawCommand(cmd=list(raw)),
            source_node_id=node,
            transfer_id=tid,
            transfer_priority=prio,
            service_not_message=False,
        ).to_frames()
        can_id, frames = raw_command_frames(raw, node, tid, prio)
        assert [bytes(f.bytes) for f in ref] == frames, raw
        assert all(f.message_id == can_id for f in ref)


def test_raw_command_publisher_frames_equal_dronecan_node_broadcast():
    """The publisher's fast path puts on the bus what dronecan's Node.broadcast puts there (same ids, same
    transfer-id sequence), and the simulator side decodes it with dronecan."""
    import os

    from bridge.can import open_bus
    from bridge.dronecan.port import RAW_COMMAND, DroneCanPort, RawCommandPublisher

    name = f"virtual:fast-{os.getpid()}-{random.random()}"
    bus_fast, bus_ref = open_bus(name + "a"), open_bus(name + "b")
    rx_fast, rx_ref = bus_fast.driver(), bus_ref.driver()
    pub = RawCommandPublisher(bus_fast, node_id=42)
    ref = DroneCanPort(bus_ref, node_id=42, name="org.hilstack.autopilot")
    rng = np.random.default_rng(2)
    for _ in range(70):  # past the 5-bit transfer id wrap
        cmds = list(rng.uniform(-1.1, 1.1, 8))
        raw = pub.publish(cmds)
        ref.broadcast(RAW_COMMAND(cmd=raw))
        got, want = [], []
        while (f := rx_fast.receive(0)) is not None:
            got.append((f.id, bytes(f.data), f.extended))
        while (f := rx_ref.receive(0)) is not None:
            want.append((f.id, bytes(f.data), f.extended))
        assert got == want and len(got) == 3
    pub.close()
    ref.close()


def test_fast_broadcast_of_esc_status_and_node_status_equals_node_broadcast():
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.raw_command_fast import broadcast

    name = f"virtual:bc-{os.getpid()}-{random.random()}"
    buses = open_bus(name + "a"), open_bus(name + "b")
    rx = [b.driver() for b in buses]
    nodes = [dronecan.node.Node(b.driver(), node_id=61) for b in buses]
    rng = random.Random(4)
    for k in range(80):
        st = dronecan.uavcan.equipment.esc.Status(esc_index=k % 32, error_count=rng.randrange(1 << 32))
        st.voltage, st.current = rng.uniform(0, 30), rng.uniform(-5, 80)
        st.temperature, st.power_rating_pct = rng.uniform(250, 400), 55
        st.rpm = rng.randint(-1 << 17, 1 << 17)
        ns = dronecan.uavcan.protocol.NodeStatus(uptime_sec=k, health=k % 4, mode=0)
        for msg in (st, ns):
            broadcast(nodes[0], msg)
            nodes[1].broadcast(msg)
            got, want = [], []
            while (f := rx[0].receive(0)) is not None:
                got.append((f.id, bytes(f.data), f.extended))
            while (f := rx[1].receive(0)) is not None:
                want.append((f.id, bytes(f.data), f.extended))
            assert got == want and got


def test_raw_command_fast_decoder_agrees_with_dronecan_on_good_and_bad_transfers():
    import dronecan
    from dronecan import transport

    from bridge.dronecan.raw_command_fast import decode_raw_command_frames

    rng = random.Random(9)
    cases = [[rng.randint(-8192, 8191) for _ in range(rng.randint(0, 20))] for _ in range(200)]
    for k, raw in enumerate(cases):
        frames = transport.Transfer(
            payload=dronecan.uavcan.equipment.esc.RawCommand(cmd=raw),
            source_node_id=1 + k % 127,
            transfer_id=k,
            transfer_priority=20,
        ).to_frames()
        variants = [frames]
        if len(frames) > 1:  # flip one payload bit (CRC), swap two frames (toggle), drop the last (end bit)
            bad = [transport.Frame(f.message_id, bytearray(f.bytes)) for f in frames]
            bad[0].bytes[3] ^= 0x10
            variants += [bad, [frames[1], frames[0], *frames[2:]], frames[:-1]]
        else:  # one byte too many for whole int14s after the payload
            variants.append([transport.Frame(frames[0].message_id, bytearray(b"\x01" + frames[0].bytes))])
        for j, fr in enumerate(variants):
            ref = transport.Transfer()
            try:
                ref.from_frames(fr)
                want = [int(v) for v in ref.payload.cmd]
            except Exception:
                want = None
            try:
                tr = decode_raw_command_frames(fr)
                got = tr.payload.cmd
                assert (tr.source_node_id, tr.transfer_id) == (ref.source_node_id, ref.transfer_id)
            except ValueError:
                got = None
            assert got == want, (raw, j)
            assert (want == raw) == (j == 0), (raw, j)  # the good transfer decodes, the damaged ones do not


# ----------------------------------------------------------------------------------------- sensors, estimator
def test_compiled_estimate_equals_numpy_form():
    from autopilot.estimation.navigation import NavigationEstimator
    from common.frames import quat_to_euler, quat_to_rot

    est = NavigationEstimator()
    rng = np.random.default_rng(8)
    for _ in range(200):
        q = rng.normal(size=4)
        est.q = q / np.linalg.norm(q)
        est.x = rng.normal(size=(3, 3))
        est.omega = rng.normal(size=3)
        eta, nu = est.estimate()
        np.testing.assert_allclose(eta[:3], est.x[:, 0], rtol=0, atol=0)
        np.testing.assert_allclose(eta[3:], quat_to_euler(est.q), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(nu[:3], quat_to_rot(est.q).T @ est.x[:, 1], rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(nu[3:], est.omega)


def test_compiled_imu_arithmetic_equals_numpy_form():
    from common.frames import euler_to_quat
    from vehicle_sim.sensors.imu import Imu, ImuSpec
    from vehicle_sim.sensors.truth import Truth

    spec = ImuSpec(accel_bias_rw=4e-4, gyro_bias_rw=4e-5, mag_bias_rw=1e-4, accel_bias0_std=0.01)
    fast = Imu(spec, np.random.default_rng(1))
    z_rng = np.random.default_rng(1)  # the same stream, drawn by hand below
    ba = spec.accel_bias0_std * z_rng.standard_normal(3)
    bg = spec.gyro_bias0_std * z_rng.standard_normal(3)
    bm = np.zeros(3)
    t_prev = None
    for k in range(100):
        t = 0.004 * k
        tr = Truth(
            t, np.zeros(3), euler_to_quat(0.1, -0.2, 0.3 * k), np.arange(6) * 0.1, np.array([0, 0.1, -9.8])
        )
        with_mag = k % 5 == 0
        got = fast.sample(tr, with_mag)
        dt = 0.0 if t_prev is None else t - t_prev
        t_prev = t
        walks = [(ba, spec.accel_bias_rw), (bg, spec.gyro_bias_rw), (bm, spec.mag_bias_rw)] if dt > 0 else []
        z = z_rng.standard_normal(3 * len(walks) + (9 if with_mag else 6))
        j = 0
        for b, sig in walks:
            b += sig * np.sqrt(dt) * z[j : j + 3]
            j += 3
        np.testing.assert_array_equal(
            got.accel, tr.specific_force_body + ba + spec.accel_noise_std * z[j : j + 3]
        )
        np.testing.assert_array_equal(got.gyro, tr.nu[3:6] + bg + spec.gyro_noise_std * z[j + 3 : j + 6])
        np.testing.assert_array_equal(fast.mag_bias, bm)
        if with_mag:  # numpy's product, then bias and noise; the samples between repeat it
            mag = tr.r_nb.T @ fast._field_ned + bm + spec.mag_noise_std * z[j + 6 : j + 9]
        np.testing.assert_array_equal(got.mag, mag)
        assert got.mag_fresh is with_mag and got.t_s == t


# ----------------------------------------------------------------------------------- esc.Status, NodeStatus
def _dronecan_payload(msg) -> bytes:
    from dronecan import transport

    return bytes(transport.bytes_from_bits(msg._pack(tao=True)))


_F16_EDGES = [
    0.0, -0.0, 1.0, -1.0, 0.5, 65504.0, 65519.0, 65520.0, -65520.0, 1e6, -1e6, float("inf"), float("-inf"),
    float("nan"), 6.1e-5, 6.103515625e-05, 2.0**-24, 2.0**-25, 3e-8, 1e-12, 3.4e38, 1e300, 2049.0, 2051.0,
]  # fmt: skip


def _random_float(rng: random.Random) -> float:
    return rng.choice(_F16_EDGES) if rng.random() < 0.2 else rng.uniform(-1, 1) * 10 ** rng.uniform(-9, 5.2)


def test_float16_conversions_bit_identical_to_dronecan():
    import math
    import struct

    from dronecan import transport

    from bridge.dronecan.esc_status_fast import f16_from_float, float_from_f16

    for h in range(1 << 16):  # every float16 pattern back to a float (NaN payloads included)
        a, b = transport.f32_from_f16(h), float_from_f16(h)
        assert struct.pack("<f", a) == struct.pack("<f", b), hex(h)
    rng = random.Random(12)
    import dronecan

    for v in _F16_EDGES + [_random_float(rng) for _ in range(5000)]:
        st = dronecan.uavcan.equipment.esc.Status()
        st.voltage = v  # dronecan's saturated cast + f16_from_f32
        want = int(transport.be_from_le_bits(st._pack(tao=True)[32:48], 16), 2)
        assert f16_from_float(v) == want, v
        assert math.isnan(v) or float_from_f16(want) == st.voltage


def test_esc_status_and_node_status_payloads_byte_identical_to_dronecan():
    import dronecan

    from bridge.dronecan.esc_status_fast import esc_status_payload, node_status_payload

    rng = random.Random(13)
    ints = [0, 1, 5, 31, 32, 127, 128, 131071, 131072, -131072, -131073, 2**32 - 1, 2**32, -1, -(2**40)]
    for k in range(3000):
        pick = lambda lo, hi: rng.choice(ints) if rng.random() < 0.3 else rng.randint(lo, hi)  # noqa: E731
        vals = dict(
            error_count=pick(0, 2**32 - 1),
            voltage=_random_float(rng),
            current=_random_float(rng),
            temperature=_random_float(rng),
            rpm=pick(-(2**17), 2**17 - 1),
            power_rating_pct=pick(0, 127),
            esc_index=pick(0, 31),
        )
        if k % 7 == 0:
            vals["rpm"] = np.int64(vals["rpm"])  # numpy integers are integers too
        st = dronecan.uavcan.equipment.esc.Status(**vals)
        assert esc_status_payload(**vals) == _dronecan_payload(st), vals
        ns_vals = dict(
            uptime_sec=pick(0, 2**32 - 1),
            health=rng.choice([0, 1, 2, 3, 4, -1]),
            mode=rng.choice([0, 1, 2, 3, 7, 8]),
            sub_mode=rng.randint(0, 9),
            vendor_specific_status_code=pick(0, 0xFFFF),
        )
        ns = dronecan.uavcan.protocol.NodeStatus(**ns_vals)
        got = node_status_payload(*ns_vals.values())
        assert got == _dronecan_payload(ns), ns_vals
    with pytest.raises(TypeError):  # not an integer: left to dronecan (which refuses it too)
        esc_status_payload(1, 16.0, 1.0, 300.0, 12.5, 10, 0)


def test_esc_bank_status_frames_equal_dronecan_node_broadcast():
    """What the bank puts on the bus for esc.Status and NodeStatus is what dronecan's Node.broadcast of the
    same messages puts there (ids, transfer-id sequence, bytes), faults and clamped values included."""
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.port import fill_node_status
    from vehicle_sim.faces.esc_nodes import EscBank

    name = f"virtual:escfast-{os.getpid()}-{random.random()}"
    bus_bank, bus_ref = open_bus(name + "a"), open_bus(name + "b")
    rx_bank, rx_ref = bus_bank.driver(), bus_ref.driver()
    bank = EscBank(bus_bank, [(0, 21, "e0"), (3, 22, "e3")], status_rate_hz=50.0, stagger=False)
    ref_nodes = [dronecan.node.Node(bus_ref.driver(), node_id=n) for n in (21, 22)]
    rng = np.random.default_rng(6)
    t0 = 0.0
    for k in range(120):  # past the transfer id wrap; NodeStatus once per s
        now = t0 + 0.02 * k
        if k == 60:
            bank.set_fault(1, "error")
        for i in range(2):
            bank.set_telemetry(i, *rng.uniform([-2e5, 0, -10, 250, -5], [2e5, 30, 90, 400, 140]))
        due = [(e.next_status is None or now >= e.next_status) for e in bank._escs]
        ns_due = [(e.next_node_status is None or now >= e.next_node_status) for e in bank._escs]
        bank.poll(now)
        for i, (e, node) in enumerate(zip(bank._escs, ref_nodes)):
            if not due[i]:
                continue
            st = dronecan.uavcan.equipment.esc.Status(esc_index=e.index, error_count=e.error_count)
            st.voltage, st.current, st.temperature = e.voltage, e.current, e.temperature_k
            st.rpm, st.power_rating_pct = e.rpm, e.power_pct
            node.broadcast(st)
            if ns_due[i]:
                health = bank._health(e)
                node.broadcast(fill_node_status(dronecan.uavcan.protocol.NodeStatus(), now - t0, health, 0))
        got, want = [], []
        while (f := rx_bank.receive(0)) is not None:
            got.append((f.id, bytes(f.data), f.extended))
        while (f := rx_ref.receive(0)) is not None:
            want.append((f.id, bytes(f.data), f.extended))
        assert got == want and (got or not any(due)), k
    assert bank.counters["status_sent"] > 200 and bank.counters["node_status_sent"] >= 4
    bank.close()


def test_broadcast_payload_leaves_can_fd_nodes_to_dronecan():
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.esc_status_fast import ESC_STATUS_CRC, ESC_STATUS_DTID, broadcast_payload

    bus = open_bus(f"virtual:fd-{os.getpid()}-{random.random()}")
    node = dronecan.node.Node(bus.driver(), node_id=30)
    node._send_canfd = True
    assert broadcast_payload(node, bytes(14), ESC_STATUS_DTID, ESC_STATUS_CRC) is False
    anon = dronecan.node.Node(bus.driver(), node_id=None)
    assert broadcast_payload(anon, bytes(14), ESC_STATUS_DTID, ESC_STATUS_CRC) is False
    bus.close()


def test_esc_status_fast_decoder_agrees_with_dronecan_on_good_and_bad_transfers():
    import math

    import dronecan
    from dronecan import transport

    from bridge.dronecan.esc_status_fast import decode_esc_status_frames

    rng = random.Random(14)
    fields = ("error_count", "voltage", "current", "temperature", "rpm", "power_rating_pct", "esc_index")
    for k in range(400):
        st = dronecan.uavcan.equipment.esc.Status(
            error_count=rng.randrange(2**32), rpm=rng.randint(-(2**17), 2**17 - 1),
            power_rating_pct=rng.randint(0, 127), esc_index=rng.randint(0, 31),
        )  # fmt: skip
        st.voltage, st.current, st.temperature = (_random_float(rng) for _ in range(3))
        frames = transport.Transfer(
            payload=st, source_node_id=1 + k % 127, transfer_id=k, transfer_priority=rng.choice([16, 20, 31])
        ).to_frames()
        assert len(frames) == 3
        bad = [transport.Frame(f.message_id, bytearray(f.bytes)) for f in frames]
        bad[1].bytes[rng.randrange(7)] ^= 1 << rng.randrange(8)  # one payload bit (CRC)
        tail_bad = [transport.Frame(f.message_id, bytearray(f.bytes)) for f in frames]
        tail_bad[2].bytes[-1] ^= 0x20  # toggle
        variants = [frames, bad, tail_bad, [frames[1], frames[0], frames[2]], frames[:-1], frames[1:]]
        for j, fr in enumerate(variants):
            ref = transport.Transfer()
            try:
                ref.from_frames(fr)
                want = [getattr(ref.payload, n) for n in fields]
            except Exception:
                want = None
            try:
                tr = decode_esc_status_frames(fr)
                got = [getattr(tr.payload, n) for n in fields]
                assert (tr.source_node_id, tr.transfer_id, tr.transfer_priority) == (
                    ref.source_node_id, ref.transfer_id, ref.transfer_priority,
                )  # fmt: skip
            except ValueError:
                got = None
            if want is None or got is None:
                assert got is want is None, (k, j)
            else:
                same = [a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, want)]
                assert all(same), (k, j, got, want)
            assert (want is not None) == (j == 0), (k, j)  # the good transfer decodes, the damaged ones not
    # a single-frame transfer too short for the 110 bits: both refuse
    short = [transport.Frame(frames[0].message_id, bytearray(b"\x01\x02\x03\xc5"))]
    with pytest.raises(ValueError):
        decode_esc_status_frames(short)
    with pytest.raises(Exception):  # noqa: B017 -- dronecan raises its own errors
        transport.Transfer().from_frames(short)


def test_esc_status_listener_with_fast_decoder_stores_dronecan_values():
    """The autopilot's lazy listener decodes with the fast decoder and stores what dronecan decodes."""
    import os

    from bridge.can import open_bus
    from bridge.dronecan.port import DroneCanPort, EscStatusListener
    from vehicle_sim.faces.esc_nodes import EscBank

    name = f"virtual:escl-{os.getpid()}-{random.random()}"
    bus_a, bus_b = open_bus(name), open_bus(name)
    bank = EscBank(bus_a, [(0, 31, "e0"), (1, 32, "e1")], status_rate_hz=20.0, stagger=False)
    port_fast = DroneCanPort(bus_b, node_id=90, name="org.hilstack.t")
    fast = EscStatusListener(port_fast, decode_period_s=0.01, max_decodes_per_poll=4)
    port_ref = DroneCanPort(open_bus(name), node_id=91, name="org.hilstack.r")
    ref = EscStatusListener(port_ref)  # eager: dronecan's Transfer.from_frames
    for k in range(50):
        now = 0.05 * k
        bank.set_telemetry(0, 1234.0 - 60 * k, 15.9, 3.3 + k, 301.7, 42.0)
        bank.set_telemetry(1, -800.0, 16.1, 0.01 * k, 299.0, 7.0, error=k % 10 == 0)
        bank.poll(now)
        fast.poll(now)
        ref.poll(now)
        for i in (0, 1):
            a, b = fast.get(i), ref.get(i)
            assert a is not None and a == b, (k, i)
    assert fast.count == ref.count >= 90
    for x in (bank, port_fast, port_ref):
        x.close()


def test_imu_input_checks_in_one_compiled_call_agree_with_the_step_by_step_checks(monkeypatch):
    """update_imu's fused input check (estimation_kernels.imu_sample_ok) accepts and refuses exactly what
    the one-by-one checks do, with the same error, and leaves the same state."""
    import math

    import autopilot.estimation.navigation as est_mod
    from autopilot.estimation.navigation import IMU_ACCEL_MAX, IMU_GYRO_MAX, NavigationEstimator

    rng = np.random.default_rng(15)
    good = [0.0, 0.3, -9.8]
    bad_values = [math.nan, math.inf, -math.inf, 1.01 * IMU_ACCEL_MAX, -1.01 * IMU_GYRO_MAX, 1e300]
    cases = []
    for k in range(600):
        acc = list(rng.normal(0, 2, 3) + np.array([0, 0, -9.8]))
        gyr = list(rng.normal(0, 0.3, 3))
        mag = list(rng.normal(0, 0.3, 3)) if k % 3 else None
        j = k % 10
        if j == 1:
            acc[k % 3] = bad_values[k % len(bad_values)]
        elif j == 2:
            gyr[k % 3] = bad_values[(k + 1) % len(bad_values)]
        elif j == 3 and mag is not None:
            mag[k % 3] = math.nan
        elif j == 4:
            acc = acc[:2]  # wrong length
        elif j == 5:
            gyr = ["a", 0, 0]  # not numbers
        elif j == 6:
            acc[0], gyr = math.nan, [0.0, 0.0]  # two problems: the first one is named
        elif j == 7:
            acc = np.array(acc, dtype=np.float32)  # other array types
        cases.append((0.004 * k, acc, gyr, mag))
    fast, ref = NavigationEstimator(), NavigationEstimator()
    for t, acc, gyr, mag in cases:
        outcomes = []
        for est, fused in ((fast, True), (ref, False)):
            with monkeypatch.context() as m:
                if not fused:
                    m.setattr(est_mod, "imu_sample_ok", lambda *a: False)  # the step-by-step path only
                try:
                    est.update_imu(t, acc, gyr, mag)
                    outcomes.append("ok")
                except ValueError as e:
                    outcomes.append(str(e))
        assert outcomes[0] == outcomes[1], (t, acc, gyr, mag)
        np.testing.assert_array_equal(fast.q, ref.q)
        np.testing.assert_array_equal(fast.x, ref.x)
    assert fast.attitude_init and fast.update_imu(1.0, good, [0, 0, 0]) is None
