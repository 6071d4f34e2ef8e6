"""Multicopter mixer: tau (body FRD) -> rotor thrusts -> normalised rotor commands (RawCommand / 8191).

[T, K, M, N] = A F (A = MulticopterModel.mixer_matrix(): T = sum F_i along body -z, so T = -tau_Z), F the
  rotor
thrusts (N), solved with the pseudo-inverse. Saturation keeps the thrust, then scales the roll-pitch
  moment by the largest
s_rp in [0, 1] with 0 <= F_i <= F_max (its direction kept), then the yaw moment by s_y in what is left (yaw is
given up first, as in PX4's mixer); the thrust itself is clipped to [0, n F_max].
Commands: c_i = sqrt(F_i / kT) / w_max (the simulated ESCs map c to the rotor speed set-point w_max c).
Pure: no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from common.checks import clip_unit
from common.checks import warm_up as _warm_checks


class QuadMixer:
    """Mixer of a vehicles.multicopter.MulticopterModel (any number of rotors >= 4)."""

    def __init__(self, model) -> None:
        self.a = np.asarray(model.mixer_matrix(), dtype=float)
        self.a_pinv = np.linalg.pinv(self.a)
        self.kt = float(model.thrust_coeff)
        self.w_max = float(model.omega_max)
        self.f_max = float(model.max_rotor_thrust_n)
        self.spins = np.array([r.spin for r in model.rotors], dtype=float)
        self.n = self.a.shape[1]
        self.last_scale = 1.0
        self.last_thrusts = np.zeros(self.n)
        _warm_checks()  # clip_unit compiled / loaded now, not in the first control step

    def thrusts(self, tau: np.ndarray) -> tuple[np.ndarray, float]:
        """Rotor thrusts (N) for tau (6, body FRD; X and Y are ignored: a flat multicopter cannot make them)
        and the moment scale s (1 = unsaturated)."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (6,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"mixer: tau must be 6 finite values, got {tau}")
        t_total = min(max(-tau[2], 0.0), self.n * self.f_max)
        f_t = self.a_pinv @ np.array([t_total, 0.0, 0.0, 0.0])
        f_rp = self.a_pinv @ np.array([0.0, tau[3], tau[4], 0.0])
        f_y = self.a_pinv @ np.array([0.0, 0.0, 0.0, tau[5]])
        s_rp = self._scale(f_t, f_rp)
        base = f_t + s_rp * f_rp
        s_y = self._scale(base, f_y)
        f = np.clip(base + s_y * f_y, 0.0, self.f_max)
        s = min(s_rp, s_y)
        self.last_scale = s
        self.last_thrusts = f
        return f, s

    def _scale(self, f0: np.ndarray, df: np.ndarray) -> float:
        """Largest s in [0, 1] with 0 <= f0 + s df <= f_max (0 if f0 itself is out of bounds there)."""
        s = 1.0
        for a, d in zip(f0, df):
            if d > 1e-12:
                s = min(s, (self.f_max - a) / d)
            elif d < -1e-12:
                s = min(s, a / -d)
        return max(s, 0.0)

    def commands(self, tau: np.ndarray) -> np.ndarray:
        """Normalised rotor commands in [0, 1] for tau."""
        f, _ = self.thrusts(tau)
        return np.sqrt(f / self.kt) / self.w_max

    def rotor_momentum(self) -> float:
        """sum spin_i w_i (rad/s) of the last commanded speeds (the gyroscopic input of the stsmc law)."""
        return float(self.spins @ np.sqrt(self.last_thrusts / self.kt))

    @staticmethod
    def hover_command(model, mass_kg: float) -> float:
        return math.sqrt(mass_kg * model.g / model.n_rotors / model.thrust_coeff) / model.omega_max


class MixerAllocator:
    """A multicopter's allocator (autopilot.allocation.base.Allocator) over QuadMixer: tau (6, body FRD) ->
    rotor thrusts (N) with the moment scale, thrusts -> normalised rotor commands [0, 1] (RawCommand / 8191).
    Every rotor is always needed: a flat multicopter cannot fly on fewer."""

    def __init__(self, model) -> None:
        self.mixer = QuadMixer(model)
        self.n = self.mixer.n
        self.enabled = np.ones(self.n, dtype=bool)

    def set_enabled(self, mask) -> None:
        if not np.all(np.asarray(mask, dtype=bool)):
            raise ValueError("a multicopter's mixer cannot allocate without one of its rotors")

    def tau_to_commands(self, tau: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, float]:
        f, scale = self.allocate_with_scale(tau * axes)
        commands = np.array(self.commands(f), dtype=float)  # a fresh copy, clipped in place
        clip_unit(commands)
        return commands, scale

    def allocate_with_scale(self, tau) -> tuple[np.ndarray, float]:
        return self.mixer.thrusts(tau)

    def commands(self, thrusts: np.ndarray) -> np.ndarray:
        f = np.clip(np.asarray(thrusts, dtype=float), 0.0, self.mixer.f_max)
        return np.sqrt(f / self.mixer.kt) / self.mixer.w_max

    def rotor_momentum(self) -> float:
        return self.mixer.rotor_momentum()

    def thrusts_of(self, commands: np.ndarray) -> np.ndarray:
        """Rotor thrust set-points (N) of normalised commands: kT (w_max c)^2 (what the ESCs are told)."""
        c = np.clip(np.asarray(commands, dtype=float), 0.0, 1.0)
        return self.mixer.kt * (self.mixer.w_max * c) ** 2
