"""The compiled per-thruster failsafe checks (autopilot.failsafe.kernels via thrusters.ThrusterChecks) against
the plain per-thruster Python they replace, kept here as the reference (`PlainMonitor`: the monitor's ESC,
dead and stuck rules as they were written over EscObservation objects and deques).

Both monitors are driven through the same random and scripted ESC histories (stuck, stuck the wrong way,
dead, recovering, missing ESCs, NaN / inf / None values, error counts, bad node health, stale rpm, bus
silence, CAN bus faults, clock jitter) and must give equal decisions at every step: mode, reason, mask,
axes, texts (same words, same order), active triggers (same order), SYS_STATUS bits. The histories are
checked to reach every rule's texts, so a generator gone tame fails the test instead of passing it.
"""

from __future__ import annotations

import math
import re
from collections import deque

import numpy as np
import pytest

from autopilot.failsafe import kernels as K
from autopilot.failsafe.monitor import (
    S_MOTOR_OUTPUTS,
    S_PROPULSION,
    SEV_CRITICAL,
    SEV_ERROR,
    SEV_INFO,
    CanObservation,
    Decision,
    EscObservation,
    FailsafeMonitor,
    FailsafeParams,
    Observation,
)
from autopilot.failsafe.thrusters import EscBank, ThrusterChecks
from tests.autopilot.failsafe.test_failsafe import healthy
from vehicles.model import load_vehicle

NODE_HEALTH_ERROR = 2


class PlainMonitor(FailsafeMonitor):
    """The reference: FailsafeMonitor with its per-thruster rules in plain Python over per-thruster lists
    and deques, and the active names listed afresh each step."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.esc_error_since: list[float] = [-math.inf] * self.n
        self.esc_last_errors: list[int | None] = [None] * self.n
        self.thr_dead = [False] * self.n  # masked for not turning
        self.thr_dead_at = [math.nan] * self.n
        self.thr_bad_since = [math.nan] * self.n
        self.thr_ok_since = [math.nan] * self.n
        self.thr_stuck = [False] * self.n  # masked for not following its command
        self.thr_quiet_since = [math.nan] * self.n  # stuck and masked: since when its rpm is ~0
        self.thr_stuck_bad_since = [math.nan] * self.n
        self._dead_rpm_t: list[float | None] = [None] * self.n
        self._cmd_lp = [math.nan] * self.n  # low-passed command per thruster (dead rule)
        self._cmd_lp_t = [math.nan] * self.n
        self._thr_cmd_t: list[deque[float]] = [deque() for _ in range(self.n)]
        self._thr_cmds: list[deque[float]] = [deque() for _ in range(self.n)]
        self._thr_rpm_ts: list[deque[float]] = [deque() for _ in range(self.n)]
        self._thr_rpms: list[deque[float]] = [deque() for _ in range(self.n)]  # fresh samples
        self._thr_rpm_t: list[float | None] = [None] * self.n

    def update(self, obs: Observation) -> Decision:
        d = super().update(obs)
        d.active = [n for n, trig in self.triggers.items() if trig.active]
        return d

    def _escs(self, obs: Observation, d: Decision, t: float, surface, bus_fault: bool = False) -> None:
        # runs every control step for every thruster: locals instead of attribute chains, and a trigger
        # whose state does not change is not handed to _edge (what _edge would return then is 0). While the
        # bus is at fault every ESC is masked; their own loss texts are left out (the bus text says it)
        p = self.params
        n = self.n
        escs = obs.escs or []
        if len(escs) != n:
            escs = list(escs)[:n]
            escs += [EscObservation()] * (n - len(escs))
        timeout, hold = p.esc_timeout_s, p.esc_error_hold_s
        last_errors, error_since = self.esc_last_errors, self.esc_error_since
        triggers = self.triggers
        names = self._names
        mask = [True] * n
        for i, esc in enumerate(escs):
            seen = esc.last_seen
            silent = seen is not None and t - seen > timeout
            errors = esc.error_count
            if errors is not None:
                prev = last_errors[i]
                if prev is not None and errors > prev:
                    error_since[i] = t
                last_errors[i] = errors
            health = esc.node_health
            lost = silent or t - error_since[i] < hold or (health is not None and health >= NODE_HEALTH_ERROR)
            trig = triggers.get(names[i][0])
            if trig is None or trig.active != lost:
                e = self._edge(names[i][0], lost, t)
                if e > 0 and not bus_fault:
                    why = "silent" if silent else "reporting errors"
                    d.texts.append((SEV_ERROR, f"Failsafe: ESC {i} lost ({why}), re-allocating"))
                elif e < 0:
                    d.texts.append((SEV_INFO, f"Failsafe cleared: ESC {i} back, full allocation"))
            if lost or self._thruster_dead(i, esc, t, d) or self._thruster_stuck(i, esc, t, d) or bus_fault:
                mask[i] = False
        d.thrusters = np.array(mask, dtype=bool)
        bad = not all(mask)
        if not bad:
            for _, thr, stuck in names:
                a, b = triggers.get(thr), triggers.get(stuck)
                if (a is not None and a.active) or (b is not None and b.active):
                    bad = True
                    break
        if bad:
            d.unhealthy |= S_MOTOR_OUTPUTS | S_PROPULSION
        ok = self._rank_ok(d.thrusters)
        e = self._edge("thrust_authority", not ok, t)
        if e > 0:
            n_ok = int(d.thrusters.sum())
            d.texts.append(
                (SEV_CRITICAL, f"Failsafe: {n_ok}/{self.n} thrusters cannot control every axis, surfacing")
            )
            surface("thrusters lost")
        elif e < 0:
            d.texts.append((SEV_INFO, "Failsafe cleared: thrust authority back"))

    def _stuck_evidence(self, i: int, t: float) -> tuple[bool, float, float]:
        """(command moved but rpm did not, or turned the wrong way; command min, max) over the window of
        thruster i (min, max are 0 when the evidence does not hold)."""
        p = self.params
        c, r, rt = self._thr_cmds[i], self._thr_rpms[i], self._thr_rpm_ts[i]
        if len(r) < 3 or rt[-1] - rt[0] < 0.5 * p.stuck_window_s:
            return False, 0.0, 0.0
        if t - rt[-1] > 0.5 * p.stuck_window_s:  # rpm not current
            return False, 0.0, 0.0
        # the rpm window (short: fresh samples only) decides which ends of the command window (up to one
        # sample per control step) are needed; they are scanned only then (the range is returned for the
        # message when the evidence holds, (0, 0) otherwise)
        if min(map(abs, r)) < p.dead_rpm:  # not turning: neither still nor the wrong way
            return False, 0.0, 0.0
        r_min, r_max = min(r), max(r)
        bad = False
        if r_max - r_min < p.stuck_rpm_tol:  # still: stuck if the command moved
            bad = max(c) - min(c) >= p.stuck_cmd_span
        # every command of the window one way (and real), every rpm the other: held from before a reversal
        if not bad and r_max < 0:
            bad = min(c) >= p.dead_command
        if not bad and r_min > 0:
            bad = max(c) <= -p.dead_command
        return (True, min(c), max(c)) if bad else (False, 0.0, 0.0)

    def _thruster_stuck(self, i: int, esc: EscObservation, t: float, d: Decision) -> bool:
        """True while thruster i is masked for not following its command (module docstring: stuck)."""
        p = self.params
        cmd, rpm = esc.command, esc.rpm
        if cmd is None or rpm is None or not (math.isfinite(cmd) and math.isfinite(rpm)):
            return self.thr_stuck[i]
        cmd_t, cmds, rpm_ts, rpms = (
            self._thr_cmd_t[i],
            self._thr_cmds[i],
            self._thr_rpm_ts[i],
            self._thr_rpms[i],
        )
        cmd_t.append(t)
        cmds.append(cmd)
        if esc.rpm_t is not None and esc.rpm_t != self._thr_rpm_t[i]:
            self._thr_rpm_t[i] = esc.rpm_t
            rpm_ts.append(t)
            rpms.append(rpm)
        window = p.stuck_window_s
        while cmd_t and t - cmd_t[0] > window:
            cmd_t.popleft()
            cmds.popleft()
        while rpm_ts and t - rpm_ts[0] > window:
            rpm_ts.popleft()
            rpms.popleft()
        if not self.thr_stuck[i]:
            bad, lo, hi = self._stuck_evidence(i, t)
            if not bad:
                self.thr_stuck_bad_since[i] = math.nan
            elif math.isnan(self.thr_stuck_bad_since[i]):
                self.thr_stuck_bad_since[i] = t
            elif t - self.thr_stuck_bad_since[i] >= p.stuck_confirm_s:
                self.thr_stuck[i], self.thr_quiet_since[i] = True, math.nan
                d.texts.append(
                    (
                        SEV_ERROR,
                        f"Failsafe: thruster {i} stuck (rpm {rpm:.0f} while commanded "
                        f"{lo:+.2f}..{hi:+.2f}), re-allocating",
                    )
                )
        elif abs(rpm) < p.dead_rpm:  # masked: commanded 0, and now it follows
            if math.isnan(self.thr_quiet_since[i]):
                self.thr_quiet_since[i] = t
            if t - self.thr_quiet_since[i] >= p.alive_after_s:
                self.thr_stuck[i] = False
                self.thr_stuck_bad_since[i] = math.nan
                for q in (cmd_t, cmds, rpm_ts, rpms):
                    q.clear()
                d.texts.append((SEV_INFO, f"Failsafe cleared: thruster {i} follows its command again"))
        else:
            self.thr_quiet_since[i] = math.nan
        stuck = self.thr_stuck[i]
        trig = self.triggers.get(self._names[i][2])
        if trig is None or trig.active != stuck:
            self._edge(self._names[i][2], stuck, t)
        return stuck

    def _thruster_dead(self, i: int, esc: EscObservation, t: float, d: Decision) -> bool:
        """True while thruster i is masked for not turning (its ESC alive and commanded, rpm ~ 0)."""
        p = self.params
        cmd, rpm = esc.command, esc.rpm
        if cmd is not None and math.isfinite(cmd):
            # the command low-passed over the motor's lag (dead_cmd_tau_s): a command chattering about zero
            # (an adaptive law at its gains' edge) leaves the rotor still although |c| is large each step
            dt = t - self._cmd_lp_t[i] if math.isfinite(self._cmd_lp_t[i]) else 0.0
            a = 1.0 if dt <= 0 else 1.0 - math.exp(-dt / p.dead_cmd_tau_s)
            self._cmd_lp[i] = (
                cmd if not math.isfinite(self._cmd_lp[i]) else self._cmd_lp[i] + a * (cmd - self._cmd_lp[i])
            )
            self._cmd_lp_t[i] = t
            cmd = self._cmd_lp[i]
        commanded = cmd is not None and rpm is not None and math.isfinite(cmd) and abs(cmd) >= p.dead_command
        # judge on fresh rpm samples only: a Status decoded long ago (its rpm_t unchanged) says nothing about
        # the command given since (in a fast lockstep run a decoded Status can be a sim second old)
        fresh = esc.rpm_t is None or esc.rpm_t != self._dead_rpm_t[i]
        self._dead_rpm_t[i] = esc.rpm_t
        if not fresh:
            pass
        elif commanded and abs(rpm) < p.dead_rpm:
            if math.isnan(self.thr_bad_since[i]):
                self.thr_bad_since[i] = t
            self.thr_ok_since[i] = math.nan
            if not self.thr_dead[i] and t - self.thr_bad_since[i] >= p.dead_after_s:
                self.thr_dead[i], self.thr_dead_at[i] = True, t
        elif commanded:
            self.thr_bad_since[i] = math.nan
            if math.isnan(self.thr_ok_since[i]):
                self.thr_ok_since[i] = t
        else:
            self.thr_bad_since[i] = math.nan
        if self.thr_dead[i] and t - self.thr_dead_at[i] >= p.dead_retry_s:
            self.thr_dead[i] = False  # on trial: the allocator may use it again; re-detected if still dead
            self.thr_bad_since[i] = self.thr_ok_since[i] = math.nan
        turning = not math.isnan(self.thr_ok_since[i]) and t - self.thr_ok_since[i] >= p.alive_after_s
        name = self._names[i][1]
        trig = self.triggers.get(name)
        was = trig is not None and trig.active
        cond = self.thr_dead[i] or (was and not turning)
        if trig is not None and was == cond:
            return self.thr_dead[i]  # no edge (what _edge would find)
        e = self._edge(name, cond, t)
        if e > 0:
            d.texts.append(
                (
                    SEV_ERROR,
                    f"Failsafe: thruster {i} not turning (rpm {rpm:.0f} at {cmd:+.2f}), re-allocating",
                )
            )
        elif e < 0:
            d.texts.append((SEV_INFO, f"Failsafe cleared: thruster {i} turning again"))
        return self.thr_dead[i]


# -- histories ---------------------------------------------------------------------------------------------
MODES = ("ok", "ok", "stuck", "wrong", "dead", "zero", "garbage", "silent", "errors", "sick", "missing")
GARBAGE = (math.nan, math.inf, -math.inf, None, 0.0, -0.0, 1e12, -5.0)


class EscSim:
    """One ESC's observations: modes switched at random (MODES), a Status every few steps."""

    def __init__(self, rng: np.random.Generator, i: int) -> None:
        self.rng, self.i = rng, i
        self.mode, self.until = "ok", 0.0
        self.rate_k = int(rng.integers(2, 11))  # control steps per Status
        self.phase = rng.uniform(0, 2 * math.pi)
        self.w = rng.uniform(0.2, 3.0)
        self.k = 0
        self.seen = self.rpm_t = self.errors = self.rpm = None
        self.frozen = 800.0
        self.health: int | None = None
        self.cmd_hold: float | None = None

    def command(self, t: float):
        r = self.rng
        if self.cmd_hold is not None:
            if r.random() < 0.02:
                self.cmd_hold = None
            return self.cmd_hold
        if r.random() < 0.01:
            self.cmd_hold = float(r.choice([0.0, -0.0, 0.3, -0.3, 0.05]))
        if r.random() < 0.005:
            return float(r.choice([math.nan, math.inf]))
        return 0.6 * math.sin(self.w * t + self.phase) + 0.2 * math.sin(7.3 * t)

    def step(self, t: float, cmd) -> EscObservation:
        r = self.rng
        if t >= self.until:
            self.mode = str(r.choice(MODES))
            self.until = t + r.uniform(0.3, 4.0)
            if self.rpm is not None and math.isfinite(self.rpm) and abs(self.rpm) > 40:
                self.frozen = self.rpm
            self.health = int(r.choice([0, 0, 1])) if r.random() < 0.7 else None
        self.k += 1
        status = self.k % self.rate_k == 0
        c = cmd if cmd is not None and math.isfinite(cmd) else 0.0
        m = self.mode
        if m == "missing":
            return EscObservation()
        if status and m != "silent":
            self.seen = self.rpm_t = t
            self.errors = 0 if self.errors is None else self.errors
            if m == "errors" and r.random() < 0.3:
                self.errors += int(r.integers(1, 3))
            if m in ("ok", "errors", "sick"):
                self.rpm = float(round(3800 * c + r.normal(0, 3)))
            elif m == "stuck":
                self.rpm = float(self.frozen + r.normal(0, 2))
            elif m == "wrong":
                self.rpm = float(-math.copysign(max(abs(3800 * c), 300.0), c if c else 1.0))
            elif m in ("dead", "zero"):
                self.rpm = 0.0 if m == "zero" else float(r.uniform(-30, 30))
            elif m == "garbage":
                self.rpm = GARBAGE[int(r.integers(len(GARBAGE)))]
                if r.random() < 0.3:
                    self.rpm_t = GARBAGE[int(r.integers(len(GARBAGE)))]
                if r.random() < 0.3:
                    self.errors = GARBAGE[int(r.integers(len(GARBAGE)))]
        health = self.health
        if m == "sick":
            health = int(r.choice([2, 3]))
        errors = self.errors
        if m == "garbage" and r.random() < 0.2:
            errors = None
        return EscObservation(self.seen, errors, health, cmd, self.rpm, self.rpm_t)


def history(seed: int, n: int = 8, steps: int = 1200, dt: float = 0.02):
    """(t, ESC observation list, CAN observation) per control step, reproducible from the seed."""
    rng = np.random.default_rng(seed)
    escs = [EscSim(rng, i) for i in range(n)]
    t = 0.0
    sent = refused = error_frames = 0
    burst_until = -1.0
    for k in range(steps):
        if k and rng.random() < 0.003:
            t += rng.uniform(0.3, 2.5)  # a stalled loop (bus silence seen as a jump)
        t += dt * rng.uniform(0.5, 1.5)
        if rng.random() < 0.004:
            burst_until = t + rng.uniform(0.2, 1.5)
        refuse = int(rng.integers(1, 4)) if t < burst_until else 0
        refused += refuse
        sent += 3 - refuse
        if rng.random() < 0.01:
            error_frames += 1
        state = "bus-off" if t < burst_until and rng.random() < 0.1 else "ok"
        can = CanObservation(sent, refused, error_frames, state, "send: ENOBUFS" if refused else "")
        cmds = [e.command(t) for e in escs] if k else [None] * n
        obs = [e.step(t, c) for e, c in zip(escs, cmds, strict=True)]
        if rng.random() < 0.02:
            obs = obs[: int(rng.integers(0, n))]  # ESCs missing from the list
        elif rng.random() < 0.01:
            obs = [*obs, EscObservation(t, 0, 0, 0.1, 400.0, t)]  # one too many
        yield t, obs, can


def decision_key(d: Decision) -> tuple:
    return (
        d.mode,
        d.reason,
        d.thrusters.tolist(),
        tuple(d.axes),
        list(d.texts),
        list(d.active),
        d.unhealthy,
        d.disabled,
        d.unhealthy_ext,
        d.position_lost,
    )


def _floats(values) -> np.ndarray:
    return np.array([math.nan if v is None else float(v) for v in values])


def _window(checks: ThrusterChecks, i: int, head_row: int, plane: int) -> list[float]:
    cap = checks.win.shape[2]
    head, count = checks.st[head_row, i], checks.st[head_row + 1, i]
    return [float(checks.win[plane, i, (head + j) % cap]) for j in range(count)]


def state_diff(plain: PlainMonitor, fast: FailsafeMonitor) -> list[str]:
    """The per-thruster state fields that differ (bit for bit, NaN equal to NaN, None as NaN)."""
    c = fast._checks
    pairs = {
        "error_since": (plain.esc_error_since, c.fs[K.F_ERR_SINCE]),
        "last_errors": (plain.esc_last_errors, c.fs[K.F_ERR_LAST]),
        "dead_at": (plain.thr_dead_at, c.fs[K.F_DEAD_AT]),
        "bad_since": (plain.thr_bad_since, c.fs[K.F_BAD_SINCE]),
        "ok_since": (plain.thr_ok_since, c.fs[K.F_OK_SINCE]),
        "quiet_since": (plain.thr_quiet_since, c.fs[K.F_QUIET_SINCE]),
        "stuck_bad_since": (plain.thr_stuck_bad_since, c.fs[K.F_STUCK_BAD_SINCE]),
        "dead_rpm_t": (plain._dead_rpm_t, c.fs[K.F_DEAD_RPM_T]),
        "cmd_lp": (plain._cmd_lp, c.fs[K.F_CMD_LP]),
        "cmd_lp_t": (plain._cmd_lp_t, c.fs[K.F_CMD_LP_T]),
        "stuck_rpm_t": (plain._thr_rpm_t, c.fs[K.F_STUCK_RPM_T]),
        "dead": (plain.thr_dead, c.st[K.B_DEAD]),
        "stuck": (plain.thr_stuck, c.st[K.B_STUCK]),
    }
    out = [k for k, (a, b) in pairs.items() if not np.array_equal(_floats(a), _floats(b), equal_nan=True)]
    for i in range(fast.n):
        if list(plain._thr_cmd_t[i]) != _window(c, i, K.R_CMD_HEAD, K.W_CMD_T):
            out.append(f"cmd window times {i}")
        if list(plain._thr_cmds[i]) != _window(c, i, K.R_CMD_HEAD, K.W_CMD):
            out.append(f"cmd window {i}")
        if list(plain._thr_rpm_ts[i]) != _window(c, i, K.R_RPM_HEAD, K.W_RPM_T):
            out.append(f"rpm window times {i}")
        if list(plain._thr_rpms[i]) != _window(c, i, K.R_RPM_HEAD, K.W_RPM):
            out.append(f"rpm window {i}")
    return out


def check_same(plain: PlainMonitor, fast: FailsafeMonitor, steps, as_bank: bool = False) -> list[str]:
    """Drive both through the steps, asserting equal decisions and equal per-thruster state at every
    step; returns every text."""
    said = []
    bank = EscBank(fast.n)
    for k, (t, escs, can) in enumerate(steps):
        a = plain.update(healthy(t, escs=escs, can=can))
        b = fast.update(healthy(t, escs=bank.load(escs) if as_bank else escs, can=can))
        ka, kb = decision_key(a), decision_key(b)
        assert ka == kb, f"step {k} t={t:.3f}: plain {ka}\n fast {kb}"
        diff = state_diff(plain, fast)
        assert not diff, f"step {k} t={t:.3f}: state differs: {diff}"
        said += [txt for _sev, txt in a.texts]
    return said


PARAMS = [
    FailsafeParams(),
    FailsafeParams(stuck_confirm_s=0.0, dead_after_s=0.2, dead_retry_s=1.0, alive_after_s=0.0),
    FailsafeParams(stuck_window_s=0.6, stuck_rpm_tol=60.0, esc_timeout_s=0.3, esc_error_hold_s=0.5),
]

#: what the random histories must reach (a text of each rule's each edge), as patterns
EXPECTED = (
    r"ESC \d+ lost \(silent\)",
    r"ESC \d+ lost \(reporting errors\)",
    r"ESC \d+ back",
    r"thruster \d+ not turning \(rpm -?\d+ at [-+]\d\.\d\d\)",
    r"thruster \d+ turning again",
    r"thruster \d+ stuck \(rpm -?\d+ while commanded [-+]\d\.\d\d\.\.[-+]\d\.\d\d\)",
    r"thruster \d+ follows its command again",
    r"thrusters cannot control every axis",
    r"thrust authority back",
)


@pytest.fixture(scope="module")
def b_matrix():
    return load_vehicle("bluerov2-heavy").b_matrix


def test_random_histories_decide_as_the_plain_rules(b_matrix):
    said = []
    for seed in range(9):
        params = PARAMS[seed % len(PARAMS)]
        plain = PlainMonitor(params, b_matrix=b_matrix)
        fast = FailsafeMonitor(params, b_matrix=b_matrix)
        said += check_same(plain, fast, history(seed), as_bank=seed % 2 == 1)
    text = "\n".join(said)
    missing = [e for e in EXPECTED if not re.search(e, text)]
    assert not missing, f"the histories never reached: {missing}"


def test_windows_grow_past_their_capacity_keeping_every_sample(b_matrix):
    """A 200 Hz loop keeps 400 commands per 2 s window: rings of 4 grow (to 512) mid-run, oldest first."""
    plain = PlainMonitor(FailsafeParams(), b_matrix=b_matrix)
    fast = FailsafeMonitor(FailsafeParams(), b_matrix=b_matrix)
    fast._checks = ThrusterChecks(fast.n, capacity=4)
    check_same(plain, fast, history(11, steps=900, dt=0.005))
    assert fast._checks.win.shape[2] >= 256


def scripted(n: int, steps: int, esc0, dt: float = 0.02):
    """Steps where ESC 0 is esc0(k, t) and the others report healthy and fresh."""
    t = 0.0
    sent = 0
    for k in range(steps):
        t = round(t + dt, 10)
        sent += 3
        others = [EscObservation(t, 0, 0, 0.3, 1140.0, t) for _ in range(n - 1)]
        yield t, [esc0(k, t), *others], CanObservation(sent, 0, 0, "ok", "")


def run_scripted(b_matrix, esc0, steps: int) -> list[str]:
    plain = PlainMonitor(FailsafeParams(), b_matrix=b_matrix)
    fast = FailsafeMonitor(FailsafeParams(), b_matrix=b_matrix)
    return check_same(plain, fast, scripted(fast.n, steps, esc0))


def test_a_stuck_text_keeps_the_sign_of_the_first_zero_command(b_matrix):
    """rpm still at 1000 while the command moves 0..0.3: the window's minimum is the first of the equal
    zeros, +0.0 or -0.0, as Python's min keeps it."""
    for first, want in ((0.0, "+0.00..+0.30"), (-0.0, "-0.00..+0.30")):
        zeros = (first, -first)

        def esc0(k, t, zeros=zeros):
            cmd = 0.3 if k % 25 == 24 else zeros[0] if k < 40 else zeros[1]
            return EscObservation(t, 0, 0, cmd, 1000.0, t)

        said = run_scripted(b_matrix, esc0, 200)
        stuck = [s for s in said if "stuck" in s]
        assert stuck and want in stuck[0], (first, stuck)


def test_a_missing_rpm_is_not_commanded_a_nan_one_is(b_matrix):
    """Dead for 1.5 s, then 8 s of Status without an rpm (None) or with a NaN one: a NaN rpm is a
    commanded, turning sample (the thruster is declared turning again after its retry), a missing one
    says nothing."""
    results = {}
    for rpm in (None, math.nan):

        def esc0(k, t, rpm=rpm):
            return EscObservation(t, 0, 0, 0.5, 0.0 if t < 1.5 else rpm, t)

        results[rpm is None] = run_scripted(b_matrix, esc0, 500)
    assert any("thruster 0 not turning" in s for s in results[True])
    assert not any("thruster 0 turning again" in s for s in results[True])
    assert any("thruster 0 turning again" in s for s in results[False])


def test_a_missing_rpm_time_is_no_sample_a_nan_one_is_always_fresh(b_matrix):
    """rpm still while the command sweeps: with NaN rpm times every step is a fresh sample and the
    thruster is found stuck; with none there is no sample to judge."""
    results = {}
    for rpm_t in (None, math.nan):

        def esc0(k, t, rpm_t=rpm_t):
            return EscObservation(t, 0, 0, 0.4 + 0.2 * math.sin(3 * t), 1000.0, rpm_t)

        results[rpm_t is None] = run_scripted(b_matrix, esc0, 250)
    assert not any("stuck" in s for s in results[True])
    assert any("thruster 0 stuck" in s for s in results[False])


def test_a_missing_error_count_keeps_the_last_a_nan_one_replaces_it(b_matrix):
    """Error counts 5, then one step without (None) or NaN, then 6: a rise from 5 after a gap, none after
    NaN."""
    results = {}
    for gap in (None, math.nan):

        def esc0(k, t, gap=gap):
            return EscObservation(t, 5 if k < 10 else gap if k == 10 else 6, 0, 0.3, 1140.0, t)

        results[gap is None] = run_scripted(b_matrix, esc0, 30)
    assert any("ESC 0 lost (reporting errors)" in s for s in results[True])
    assert not any("ESC 0 lost" in s for s in results[False])


def test_the_rules_settings_follow_every_write_and_another_params_object():
    """ThrusterChecks reads the twelve per-thruster settings again when their FailsafeParams was written (an
    attribute, a GCS parameter's setter) or another object is handed in, and keeps them otherwise."""
    import operator

    from autopilot.failsafe.monitor import param_specs
    from autopilot.failsafe.thrusters import PARAM_FIELDS

    def settings(p: FailsafeParams) -> list[float]:
        return [float(v) for v in operator.attrgetter(*PARAM_FIELDS)(p)]

    checks = ThrusterChecks(2)
    bank = EscBank(2)
    p = FailsafeParams()
    checks.step(0.0, bank, p, False)
    assert checks.par.tolist() == settings(p)
    v = p.version
    checks.step(0.02, bank, p, False)  # nothing written: the same settings, the same version
    assert p.version == v and checks.par.tolist() == settings(p)
    p.dead_after_s = 0.25
    assert p.version > v
    checks.step(0.04, bank, p, False)
    assert checks.par[PARAM_FIELDS.index("dead_after_s")] == 0.25
    p.gcs_enable = 3  # not one of the twelve: read again, the same numbers
    checks.step(0.06, bank, p, False)
    assert checks.par.tolist() == settings(p)
    q = FailsafeParams(stuck_rpm_tol=55.0)  # another object, maybe at the same version count
    checks.step(0.08, bank, q, False)
    assert checks.par.tolist() == settings(q)
    checks.step(0.1, bank, p, False)  # and back
    assert checks.par.tolist() == settings(p)
    assert FailsafeParams() == FailsafeParams() and "version" not in repr(p)  # not a field
    for spec, _get, set_ in param_specs(p):  # the GCS parameters' setters write through setattr too
        if spec.name == "FS_GCS_TIMEOUT":
            before = p.version
            set_(7.0)
            assert p.version > before and p.gcs_timeout_s == 7.0
