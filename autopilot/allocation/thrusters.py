"""Thrust allocation: generalised force tau (6, body FRD, N / N m) -> per-thruster force f (N) -> command c.

tau = B f with B (6 x n) from the vehicle file, columns [d_i; r_i x d_i]. The minimum-norm solution is
f = B^T (B B^T)^-1 tau (seed 000 eq. 7); we compute it as f = pinv(B) tau, which is the same when B has full
row rank and stays the least-squares minimum-norm answer when it does not (ac-rov acts on depth and pitch
only: the unreachable part of tau is simply not produced).

Saturation keeps the direction of tau: if any f_i exceeds its limit (max_forward_n forwards, max_reverse_n
backwards), all of f is scaled by the same factor s in (0, 1], so B f = s tau. The factor is reported.
Forces become normalised commands c_i in [-1, 1] through the inverse thrust curve (seed 000 eq. 8, or the T200
polynomial) at zero advance speed, tabulated once from the curve's force().
"""

from __future__ import annotations

import numpy as np

from autopilot.allocation.kernels import (
    F_NOT_FINITE,
    TAU_NOT_FINITE,
    inverse_curves,
    masked_tau_commands,
    saturated_allocation,
    warm_up,
)
from common.checks import all_finite

_ALL_AXES = np.ones(6)  # tau_to_commands' default: every component kept


class ThrustAllocator:
    """Pseudo-inverse allocation with direction-preserving saturation over the enabled thrusters (an
    autopilot.allocation.base.Allocator)."""

    def __init__(self, vehicle) -> None:
        b = np.asarray(vehicle.b_matrix, dtype=float)
        if b.ndim != 2 or b.shape[0] != 6 or b.shape[1] < 1:
            raise ValueError(f"b_matrix must be 6 x n, got shape {b.shape}")
        self.b = b
        self.n = b.shape[1]
        thrusters = list(vehicle.thrusters)
        if len(thrusters) != self.n:
            raise ValueError(f"{len(thrusters)} thrusters but B has {self.n} columns")
        self.curves = [th.curve for th in thrusters]
        self._tables = [self._inverse_table(cv) for cv in self.curves]
        # the same tables padded into one array per axis for the compiled lookup (allocation_kernels)
        self._lengths = np.array([len(ft) for ft, _ in self._tables], dtype=np.int64)
        self._f_tab = np.zeros((self.n, int(self._lengths.max())))
        self._c_tab = np.zeros_like(self._f_tab)
        for i, (ft, ct) in enumerate(self._tables):
            self._f_tab[i, : len(ft)], self._c_tab[i, : len(ct)] = ft, ct
        self.f_max = np.array([abs(float(th.max_forward_n)) for th in thrusters])
        self.f_min = -np.array([abs(float(th.max_reverse_n)) for th in thrusters])
        self._tabs = np.array([self._f_tab, self._c_tab])  # both tables in one argument of the fused kernel
        self._lim = np.array([self.f_max, self.f_min])
        self._f_scratch = np.empty(self.n)  # the fused kernel's forces (never handed out)
        self.enabled = np.ones(self.n, dtype=bool)
        self.last_scale = 1.0
        self._update_pinv()
        warm_up()  # the compiled kernels are loaded now, not at the first armed step

    @staticmethod
    def _inverse_table(curve, n: int = 4001) -> tuple[np.ndarray, np.ndarray]:
        """(f_tab, c_tab): the curve sampled on a uniform command grid at va = 0, strictly increasing
        part only (the T200's flat top beyond V* is dropped). np.interp over it inverts the curve at a
        fraction of the cost of the curve's own bisection; force error < 0.01 N (see the tests)."""
        c = np.linspace(-1.0, 1.0, n)
        f = np.asarray(curve.force(c), dtype=float)
        keep = np.concatenate(([True], np.diff(f) > 0))
        f, c = f[keep], c[keep]
        return f, c

    def _update_pinv(self) -> None:
        self.pinv = np.zeros((self.n, 6))
        if self.enabled.any():
            self.pinv[self.enabled, :] = np.linalg.pinv(self.b[:, self.enabled], rcond=1e-9)
        self.rank = int(np.linalg.matrix_rank(self.b[:, self.enabled])) if self.enabled.any() else 0

    def set_enabled(self, mask) -> None:
        """Use only thrusters where mask[i] is true (an ESC lost); disabled ones get f_i = 0."""
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape != (self.n,):
            raise ValueError(f"mask must have {self.n} entries, got {m.shape[0]}")
        self.enabled = m.copy()
        self._update_pinv()

    def allocate_with_scale(self, tau) -> tuple[np.ndarray, float]:
        """(f (n, N), scale s in [0, 1]); B f = s * (the reachable part of tau)."""
        t = np.asarray(tau, dtype=float).reshape(-1)
        if t.shape != (6,):
            raise ValueError(f"tau must have 6 elements, got {t.shape}")
        if not all_finite(t):
            raise ValueError("tau is not finite")
        f = np.empty(self.n)
        s = saturated_allocation(self.pinv, t, self.f_max, self.f_min, f)
        self.last_scale = s
        return f, s

    def allocate(self, tau) -> np.ndarray:
        """f (n, N): minimum-norm f with B f = tau, scaled uniformly into the limits; see last_scale."""
        return self.allocate_with_scale(tau)[0]

    def achieved(self, f) -> np.ndarray:
        """tau produced by forces f: B f (6, body FRD)."""
        return self.b @ np.asarray(f, dtype=float)

    def commands(self, f) -> np.ndarray:
        """Normalised commands c (n, in [-1, 1]) for forces f (N) via each thruster's inverse curve."""
        fv = np.asarray(f, dtype=float).reshape(-1)
        if fv.shape != (self.n,):
            raise ValueError(f"f must have {self.n} entries, got {fv.shape[0]}")
        if not all_finite(fv):
            raise ValueError("f is not finite")
        c = np.empty(self.n)
        inverse_curves(fv, self.enabled, self._f_tab, self._c_tab, self._lengths, c)
        return c

    def tau_to_commands(self, tau: np.ndarray, axes: np.ndarray = _ALL_AXES) -> tuple[np.ndarray, float]:
        """Both steps in one compiled call, the control loop's path: (c, scale) for tau * axes, the numbers of
        allocate_with_scale then commands. tau, axes: flat float64 arrays of 6 (axes: 1 = keep the component,
        0 = drop it; default all kept). c is a fresh array. ValueError (one line) for a wrong shape or a tau *
        axes that is not finite."""
        if tau.shape != (6,) or axes.shape != (6,):
            raise ValueError(f"tau and axes must have 6 elements, got {tau.shape} and {axes.shape}")
        c = np.empty(self.n)
        s = masked_tau_commands(
            self.pinv, tau, axes, self._lim, self.enabled, self._tabs, self._lengths, self._f_scratch, c
        )
        if s == TAU_NOT_FINITE:
            raise ValueError("tau is not finite")
        if s == F_NOT_FINITE:
            raise ValueError("f is not finite")
        self.last_scale = s
        return c, s
