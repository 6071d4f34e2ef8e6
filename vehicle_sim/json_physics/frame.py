"""json_physics's hot path, its only one: one compiled call per servo packet, from the received bytes to the
reply's numbers (two with an ESC bank on CAN, which is polled between them).

ArduSub SITL sends a servo packet per physics frame (1200 Hz, 400 above real time) and waits for our answer,
so the pair's speed is the sum of both sides' per-frame cost. The plain form of the rules (decode, pwm checks
and mapping, frame classification, command mux, plant step, the state in JSON: some 200 Python calls, seven
numpy arrays and a dict for json.dumps per frame) is kept as the reference in
tests/vehicle_sim/json_physics/general_path.py. ``FastJsonServer`` does the same work as

    recvfrom_into(preallocated buffer) -> _frame (numba: validate, classify, pwm -> commands, the CAN mux,
    RK4 substeps, state, attitude, velocity) -> REPLY_BYTES % floats -> sendto

inline in ``serve()``'s loop (the json_physics loop's form), with no per-frame Python objects beyond the
address tuple, the float list and the reply bytes. The reply text comes from one %-template whose fields
are ``%r`` of Python floats: the same ``float.__repr__`` that json.dumps writes, in the same field order
and separators as ``encode_state``. Rare events (a restart, the first frame's physics rate, a diverged state,
a truth-log row) go back to PlantPhysics in Python.

With ArduSub's DroneCAN ESCs (``--bus``, ``--can-motors``) the first call returns POLL_BANK once the frame
is classified new: the bank (vehicle_sim.faces.esc_nodes.EscBank, Python) is polled at the plant's time,
its RawCommand count and commands go into the kernel's state arrays, and the second call muxes and steps.
The step's telemetry (esc_telemetry and a set_telemetry per ESC, ~40 % of a frame's Python) is handed to the
bank only before a poll that will send a Status (``EscBank.publishes``: 10-20 Hz against 400 frames per s)
and before anything replaces the plant's arrays: a Status carries the figures of the frame before its poll
either way, since set_telemetry overwrites every figure. Each frame then costs the bank's poll plus the
compiled frame.

tests/vehicle_sim/json_physics/test_frame.py feeds both paths the same datagrams (and, with ESC banks on
in-process buses, the same RawCommands) and checks every reply byte for byte, every CAN frame each bank puts
on its bus, the counters and the truth log, through poll() and serve(), with bad packets, repeats, lost
frames, restarts, rate changes and a diverged state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.frames import quat_euler3, quat_rot9, quat_unit4
from vehicle_sim.faces.ardupilot_json import (
    MAGIC_16,
    MAGIC_32,
    PWM_VALID_US,
    JsonServer,
    encode_state,
)
from vehicle_sim.physics.dynamics import NX, PRM_G, PRM_TP, TP_LEN, WORK_LEN, rk4_steps, truth_vector

# _frame's return codes (>= 0) and bad-packet codes (< 0, BAD_CODES gives the counter's reason)
STEPPED, REPEAT, RESTART, NEED_RATE, DIVERGED, POLL_BANK = 0, 1, 2, 3, 4, 5
BAD_CODES = {-1: "short", -2: "magic", -3: "length", -4: "frame_rate", -5: "pwm"}

# ist (int64): the integer state kept between frames; then, from I_LEN, the CAN thrusters' indices.
# I_BANK: an ESC bank is polled before each new frame steps (POLL_BANK), I_POLLED: it was, for this one;
# I_CAN_COUNT: the bank's RawCommand count the mux saw last, I_CAN_SEEN: the count after this frame's poll;
# I_CAN_FRAMES: frames a CAN command drove; I_NCAN: how many thrusters the bank hosts
(I_LAST, I_HAVE_LAST, I_LOST, I_NO_PULSE, I_STEPS, I_SKIP_CLASSIFY, I_RATE, I_NMOT, I_BANK, I_POLLED,
 I_CAN_COUNT, I_CAN_SEEN, I_CAN_FRAMES, I_NCAN, I_LEN) = range(15)  # fmt: skip
# fst (float64): t_frame (s, the sum of the asked-for steps), the plant's t0 (s), substep (s), rate (Hz),
# max step (s), the rate is set (1.0) or pending (0.0), pwm neutral and range (us), the sim time of the last
# RawCommand count change (s, -inf: none since the start or a reset), the CAN freshness timeout (s), the
# plant's time before this frame's step (s, the bank's poll time); then, from F_LEN, the bank's commands
(F_TFRAME, F_T0, F_DT, F_RATE, F_MAXDT, F_RATE_OK, F_NEUTRAL, F_RANGE, F_TCAN, F_CAN_TIMEOUT, F_TPLANT,
 F_LEN) = range(12)  # fmt: skip
# rv: the reply's 20 numbers in encode_state's order
RV_LEN = 20

REPLY = (
    '\n{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},"position":[%r,%r,%r],'
    '"velocity":[%r,%r,%r],"quaternion":[%r,%r,%r,%r],"attitude":[%r,%r,%r]}\n'
)
# the same template as bytes: bytes' %r is ascii(repr(x)), for a float its repr, so no str is built and
# encoded per frame
REPLY_BYTES = REPLY.encode()


@njit(cache=True, fastmath=False)
def _frame(u16, nbytes, ist, fst, mot, y, c, prm, out, rv):
    """One servo packet in u16 (little-endian uint16 view of the receive buffer, nbytes long): returns a
    code (module constants). STEPPED: y advanced, rv = the reply's numbers.

    mot (3, n_motors) int64: servo channel index, thruster index, direction. The checks and their order are
    decode_servo's and PwmMapping.check's; the commands PwmMapping.commands'; the stepping PlantPhysics.step's
    (whole substeps up to t_frame); the numbers PlantPhysics.state's and encode_state's."""
    # long: the whole frame in one compiled function (each split costs a call with a dozen arrays)
    if nbytes < 8:
        return -1
    magic = u16[0]
    if magic == MAGIC_16:
        nch = 16
    elif magic == MAGIC_32:
        nch = 32
    else:
        return -2
    if nbytes != 8 + 2 * nch:
        return -3
    rate = u16[1]
    if rate == 0:
        return -4
    nmot = ist[I_NMOT]
    for k in range(nmot):
        ch = mot[0, k]
        if ch >= nch:
            return -5
        p = u16[4 + ch]
        if p != 0 and not (PWM_VALID_US[0] <= p <= PWM_VALID_US[1]):
            return -5
    if fst[F_RATE_OK] == 0.0:
        return NEED_RATE
    count = np.int64(u16[2]) | (np.int64(u16[3]) << 16)
    if ist[I_SKIP_CLASSIFY]:
        ist[I_SKIP_CLASSIFY] = 0
    elif ist[I_HAVE_LAST]:
        last = ist[I_LAST]
        ist[I_LAST] = count
        if count == last:
            return REPEAT
        if count < last:
            return RESTART
        ist[I_LOST] += count - last - 1
    else:
        ist[I_HAVE_LAST] = 1
        ist[I_LAST] = count
    t_plant = fst[F_T0] + ist[I_STEPS] * fst[F_DT]
    if ist[I_BANK] and not ist[I_POLLED]:  # the caller polls the bank at t_plant, then calls again
        fst[F_TPLANT] = t_plant
        return POLL_BANK
    ist[I_POLLED] = 0
    ist[I_RATE] = rate
    # pwm -> commands (the plain form: tests/vehicle_sim/json_physics/general_path.py pwm_commands)
    nthr = c.shape[0]
    for i in range(nthr):
        c[i] = 0.0
    zero = False
    for k in range(nmot):
        p = float(u16[4 + mot[0, k]])
        v = (p - fst[F_NEUTRAL]) / fst[F_RANGE]
        if v > 1.0:
            v = 1.0
        elif v < -1.0:
            v = -1.0
        v = v * mot[2, k]
        if p == 0.0:
            zero = True
            v = 0.0
        c[mot[1, k]] = v
    if zero:
        ist[I_NO_PULSE] += 1
    # the command mux (general_path.CommandMux): the bank's thrusters follow its commands while a new
    # RawCommand came within the timeout (sim time), then every command finite and in [-1, 1]
    ncan = ist[I_NCAN]
    if ncan > 0:
        if ist[I_CAN_SEEN] != ist[I_CAN_COUNT]:
            ist[I_CAN_COUNT] = ist[I_CAN_SEEN]
            fst[F_TCAN] = t_plant
        if t_plant - fst[F_TCAN] <= fst[F_CAN_TIMEOUT]:
            for k in range(ncan):
                c[ist[I_LEN + k]] = fst[F_LEN + k]
            ist[I_CAN_FRAMES] += 1
    for i in range(nthr):
        v = c[i]
        if not math.isfinite(v):
            c[i] = 0.0
        elif v > 1.0:
            c[i] = 1.0
        elif v < -1.0:
            c[i] = -1.0
    # whole substeps up to the asked-for time (general_path.GeneralPhysics.step)
    dt_s = min(1.0 / rate, fst[F_MAXDT])
    fst[F_TFRAME] += dt_s
    n = round((fst[F_TFRAME] - t_plant) * fst[F_RATE])
    n_y = y.shape[0]
    mats = prm[0:180].reshape((5, 6, 6))
    bp = prm[180:PRM_G]
    tp = prm[PRM_TP : PRM_TP + nthr * TP_LEN].reshape((nthr, TP_LEN))
    fout = out[0:nthr]
    acc = out[nthr : nthr + 6]
    tv = out[nthr + 6 : nthr + 6 + NX + 3]
    k0 = nthr + 9 + NX
    scr = out[k0 : k0 + 5 * n_y].reshape((5, n_y))
    work = out[k0 + 5 * n_y : k0 + 5 * n_y + WORK_LEN]
    if n > 0:
        # Plant.advance(n / rate): round(n / rate * rate) substeps (n itself, an exact small integer)
        m = round(n / fst[F_RATE] * fst[F_RATE])
        rk4_steps(y, c, m, fst[F_DT], mats, bp, tp, fout, acc, scr, work)
        ist[I_STEPS] += m
    truth_vector(y, c, mats, bp, tp, scr[0], fout, acc, work, prm[PRM_G], tv)
    # the reply (PlantPhysics.state, encode_state)
    qw, qx, qy, qz = quat_unit4(y[3], y[4], y[5], y[6])
    r = quat_rot9(qw, qx, qy, qz)
    u, v, w = y[7], y[8], y[9]
    rv[0] = fst[F_TFRAME]
    rv[1], rv[2], rv[3] = y[10], y[11], y[12]
    rv[4], rv[5], rv[6] = tv[NX], tv[NX + 1], tv[NX + 2]
    rv[7], rv[8], rv[9] = y[0], y[1], y[2]
    rv[10] = r[0] * u + r[1] * v + r[2] * w
    rv[11] = r[3] * u + r[4] * v + r[5] * w
    rv[12] = r[6] * u + r[7] * v + r[8] * w
    rv[13], rv[14], rv[15], rv[16] = y[3], y[4], y[5], y[6]
    rv[17], rv[18], rv[19] = quat_euler3(qw, qx, qy, qz)
    for j in range(RV_LEN):
        if not math.isfinite(rv[j]):
            return DIVERGED
    for j in range(NX):
        if not math.isfinite(y[j]):
            return DIVERGED
    return STEPPED


class FastJsonServer(JsonServer):
    """The JsonServer json_physics runs: _frame as its datagram handler, for a PlantPhysics with or without
    an ESC bank (``physics.esc``, hosting ``physics.can_thrusters``).

    With a bank, each new frame is two _frame calls: the first classifies it and returns POLL_BANK, then
    the bank is polled at the plant's time (``EscBank.poll``: its RawCommands read, its due esc.Status and
    NodeStatus sent), its RawCommand count and commands are handed to the kernel, and the second call steps;
    the step's telemetry (``PlantPhysics.telemetry``) reaches the bank before the next poll that sends a
    Status, and at ``sync()``. A repeat or a bad packet
    polls nothing, as in the general path.

    The counters, lost_frames and the physics' t_frame / plant time / no_pulse / can_frames are written back
    by ``sync()``, which poll() and serve() call before returning (the status line reads them)."""

    def __init__(self, physics, host: str = "127.0.0.1", port: int = 0, max_dt_s: float = 0.1) -> None:
        super().__init__(physics, host, port, max_dt_s=max_dt_s)
        mp = physics.mapping
        self.esc = physics.esc
        can = [int(i) for i in physics.can_thrusters] if self.esc is not None else []
        self._ncan = len(can)
        self._u16 = np.frombuffer(self._buf, dtype="<u2")
        self._mot = np.array([mp.channels, mp.thrusters, mp.directions], dtype=np.int64).reshape(3, -1)
        self._ist = np.zeros(I_LEN + self._ncan, dtype=np.int64)
        self._ist[I_NMOT] = self._mot.shape[1]
        self._ist[I_BANK] = 1 if self.esc is not None else 0
        self._ist[I_NCAN] = self._ncan
        self._ist[I_LEN:] = can
        self._fst = np.zeros(F_LEN + self._ncan)
        self._fst[F_MAXDT] = self.max_dt_s
        self._fst[F_NEUTRAL], self._fst[F_RANGE] = mp.neutral_us, mp.range_us
        self._fst[F_TCAN] = -math.inf
        self._fst[F_CAN_TIMEOUT] = physics.can_timeout_s
        self._cmds = self._fst[F_LEN:]  # the bank's commands, in can_thrusters' order
        self._rv = np.zeros(RV_LEN)
        self._bad = {k: f"bad_{r}" for k, r in BAD_CODES.items()}
        self._no_pulse0 = mp.no_pulse
        self._can_frames0 = physics.can_frames
        # the last stepped frame's telemetry is not yet the bank's: it is handed over (_flush_telemetry)
        # before a poll that sends a Status (EscBank.publishes) and before the plant's arrays change
        self._telemetry_due = False
        self._bind_plant()

    def _bind_plant(self) -> None:
        """Point the kernel at the plant's current arrays (Plant.reset and a new physics rate replace them).

        The plant's arrays are its packed state, parameters and scratch (Plant.truth_arrays, run_truth's),
        used in place without a copy; its clock (Plant.clock) kept as a step count, as the plant keeps it."""
        ph = self.physics
        p = ph.plant
        self._plant = p
        self._y, self._c, _dt, self._prm, self._out, _tv = p.truth_arrays()
        t0, steps = p.clock()
        n = p.n_thrusters
        self._forces, self._states = self._out[0:n], self._y[NX:]  # _frame's forces after its step
        f = self._fst
        f[F_TFRAME], f[F_T0], f[F_DT], f[F_RATE] = ph.t_frame, t0, p.dt, p.physics_rate_hz
        f[F_RATE_OK] = 0.0 if ph._rate_pending else 1.0
        self._ist[I_STEPS] = steps

    def warm_up(self) -> None:
        """Compile (or load) _frame now: one bad packet, not counted."""
        args = (self._ist, self._fst, self._mot, self._y, self._c, self._prm, self._out, self._rv)
        _frame(self._u16, 0, *args)

    def poll(self, timeout_s: float = 0.0) -> int:
        stepped = super().poll(timeout_s)
        self.sync()
        return stepped

    def _flush_telemetry(self) -> None:
        """Hand the bank the telemetry of the last stepped frame (PlantPhysics.telemetry), if not yet done."""
        if self._telemetry_due:
            self._telemetry_due = False
            self.physics.telemetry(self._forces, self._states, self._c)

    def sync(self) -> None:
        """Write the kernel's state back to the Python objects (physics, plant, server, mapping), the bank's
        telemetry included (so between calls of poll()/serve() the bank holds the last frame's)."""
        self._flush_telemetry()
        ph, ist = self.physics, self._ist
        ph.t_frame = float(self._fst[F_TFRAME])
        self._plant.count_steps(int(ist[I_STEPS]) - self._plant.clock()[1])
        self.lost_frames = int(ist[I_LOST])
        self.last_count = int(ist[I_LAST]) if ist[I_HAVE_LAST] else None
        ph.mapping.no_pulse = self._no_pulse0 + int(ist[I_NO_PULSE])
        ph.can_frames = self._can_frames0 + int(ist[I_CAN_FRAMES])
        if ist[I_RATE]:
            self.frame_rate = int(ist[I_RATE])

    def serve(self, max_datagrams: int = 1000) -> int:
        """Handle datagrams as they come (one blocking receive each) until max_datagrams were handled or
        none came for RECV_TIMEOUT_S; returns how many frames it stepped. The lockstep case is inline: a new
        frame (no truth-log row due, no ESC bank) is one receive, one _frame call, the reply's bytes and one
        send, counted in locals; every other datagram (with a bank: every frame, POLL_BANK) goes through
        _handle_code."""
        # the hot loop keeps its arrays, functions and counts in locals: an attribute or dict access per
        # frame costs about as much as the arithmetic it guards
        stepped = 0
        left = max_datagrams
        recv, send, buf, tmpl, counters = (
            self.sock.recvfrom_into,
            self.sock.sendto,
            self._buf,
            REPLY_BYTES,
            self.counters,
        )
        while left > 0:
            # the plant's arrays change on a restart or a new physics rate: bound again after each rare case
            u16, ist, fst, mot, rv = self._u16, self._ist, self._fst, self._mot, self._rv
            y, c, prm, out = self._y, self._c, self._prm, self._out
            truth = self.physics.truth is not None
            frames = replies = errors = 0
            reply = addr = rare = None
            while left > 0:
                left -= 1
                try:
                    n, a = recv(buf)
                except (
                    BlockingIOError,
                    InterruptedError,
                ):  # SO_RCVTIMEO passed (or a signal: the loop checks)
                    left = -1
                    break
                except OSError:  # e.g. ICMP port unreachable reported on a UDP socket: keep serving
                    continue
                code = _frame(u16, n, ist, fst, mot, y, c, prm, out, rv)
                if code != STEPPED or truth:
                    rare = (code, n, a)
                    break
                reply = tmpl % tuple(rv.tolist())
                try:
                    send(reply, a)
                    replies += 1
                except OSError:
                    errors += 1
                frames += 1
                addr = a
            if frames:
                counters["frames"] += frames
                counters["replies"] += replies
                counters["send_errors"] += errors
                self._last_reply, self.peer = reply, addr
                stepped += frames
            if rare is not None:
                stepped += self._handle_code(*rare)
        self.sync()
        return stepped

    def _handle_into(self, nbytes: int, addr) -> int:
        """One datagram in the receive buffer; returns 1 if it stepped the physics."""
        return self._handle_code(self._call(nbytes), nbytes, addr)

    def _call(self, nbytes: int) -> int:
        return _frame(
            self._u16,
            nbytes,
            self._ist,
            self._fst,
            self._mot,
            self._y,
            self._c,
            self._prm,
            self._out,
            self._rv,
        )

    def _handle_code(self, code: int, nbytes: int, addr) -> int:
        """_frame's answer ``code`` for the datagram in the receive buffer; returns 1 if it stepped."""
        # long: the rare branches (restart, first rate, divergence, a repeat before any answer) beside the
        # stepped one, each re-running _frame where the general path would go on with the same datagram
        ist = self._ist
        while True:
            if code == STEPPED:
                self.peer = addr
                reply = REPLY_BYTES % tuple(self._rv.tolist())
                self.counters["frames"] += 1
                self._last_reply = reply
                self._send(reply, addr)
                ph = self.physics
                self._telemetry_due = self.esc is not None  # set before the next poll that sends a Status
                if ph.truth is not None and self._rv[0] >= ph._next_truth - 1e-9:
                    self._truth_row()
                return 1
            if code == POLL_BANK:
                esc = self.esc
                t_poll = float(self._fst[F_TPLANT])
                if self._telemetry_due and esc.publishes(t_poll):
                    self._flush_telemetry()
                esc.poll(t_poll)
                ist[I_CAN_SEEN] = esc.raw_command_count
                self._cmds[:] = esc.commands_view()
                ist[I_POLLED] = ist[I_SKIP_CLASSIFY] = 1
            elif code < 0:
                self.counters[self._bad[code]] += 1
                return 0
            elif code == REPEAT:
                self.peer = addr
                if self._last_reply is not None:
                    self.counters["repeats"] += 1
                    self._send(self._last_reply, addr)
                    return 0
                ist[I_SKIP_CLASSIFY] = 1
            elif code == NEED_RATE:
                self.sync()  # (sets a pending telemetry: the plant's arrays are replaced below)
                self.physics.prepare_rate(min(1.0 / float(self._u16[1]), self.max_dt_s))
                self._bind_plant()
            elif code == RESTART:
                self.counters["restarts"] += 1
                self._reset_physics()
                ist[I_SKIP_CLASSIFY] = 1
            else:  # DIVERGED: reset rather than send garbage (JsonServer.handle)
                self.peer = addr
                self.counters["physics_errors"] += 1
                ph = self.physics
                self._telemetry_due = False
                if self.esc is not None:  # the general path sets the telemetry before it finds the state bad
                    ph.telemetry(self._forces, self._states, self._c)
                if ph.truth is not None and self._rv[0] >= ph._next_truth - 1e-9:
                    self._truth_row()  # PlantPhysics.step logs the frame before state() finds it diverged
                self._reset_physics()
                reply = encode_state(self.physics.state())
                self.counters["frames"] += 1
                self._last_reply = reply
                self._send(reply, addr)
                return 1
            code = self._call(nbytes)

    def _reset_physics(self) -> None:
        self.sync()
        self.physics.reset()
        self._fst[F_TCAN] = -math.inf  # CAN is stale after a reset until the next RawCommand
        self._bind_plant()

    def _truth_row(self) -> None:
        ph, p = self.physics, self._plant
        t = float(self._rv[0])
        ph._next_truth = t + ph.truth_every_s
        ph.truth.append(t, p.eta(), p.nu(), p.thruster_forces())


def make_server(physics, host: str, port: int) -> FastJsonServer:
    """The server json_physics runs (with or without an ESC bank), warmed up."""
    srv = FastJsonServer(physics, host, port)
    srv.warm_up()
    return srv
