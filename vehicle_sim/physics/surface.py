"""Free-surface model of the underwater simulator: how much of the hull is in the water.

The water surface is the plane z = 0 (NED, z down; the pressure sensor reads atmosphere above it). A vehicle
that opts in with ``[surface] hull_height_m = h`` in its vehicle file is a vertical-sided hull of height h
(m) centred on the body origin CO, so at CO depth z (m) its submerged fraction is

    f(z) = clip((z + h/2) / h, 0, 1)          (f = 1 fully under water, 0.5 with CO on the surface, 0 in air)

and the simulator (vehicle_sim.physics.dynamics) scales by f the hydrostatic buoyancy (B f, acting at CB), the
hydrodynamic damping D(nu_r) and the added mass M_A (inertia and Coriolis terms, so M = M_RB + f M_A). A
positively buoyant vehicle then floats with f = W / B (CO at depth h (W / B - 1/2)) instead of rising out of
the water, and a heavy one dropped at the surface sinks under its full weight until it is submerged.

Simplifications (documented in docs/architecture.md, "Simulator physics"): the waterline is taken level in
the body (roll and pitch do not move it; fine for the few degrees our vehicles tilt), CB does not move as
the hull emerges, there are no waves and no wave-radiation damping, and thrusters keep their thrust when
they break the surface. For f = 1 every term is exactly the fully submerged model (multiplied by 1.0), so
runs that stay under water, z >= h/2, are bit-for-bit unchanged.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, fastmath=False)
def submerged_fraction(z_m: float, hull_height_m: float) -> float:
    """Submerged fraction f in [0, 1] of a level hull of height hull_height_m (m) centred on CO at depth z_m
    (NED m, down). hull_height_m <= 0 means no surface model: always 1."""
    if hull_height_m <= 0.0:
        return 1.0
    f = (z_m + 0.5 * hull_height_m) / hull_height_m
    if f >= 1.0:
        return 1.0
    if f <= 0.0:
        return 0.0
    return f


def floating_depth(weight_n: float, buoyancy_n: float, hull_height_m: float) -> float:
    """Depth (NED m) of CO where B f = W for a positively buoyant vehicle (W < B); ValueError otherwise."""
    if not (0.0 < weight_n < buoyancy_n and hull_height_m > 0.0 and math.isfinite(buoyancy_n)):
        raise ValueError(
            f"floating_depth needs 0 < W < B and a hull height > 0, got W={weight_n!r} N, "
            f"B={buoyancy_n!r} N, h={hull_height_m!r} m"
        )
    return hull_height_m * (weight_n / buoyancy_n - 0.5)


@njit(cache=True, fastmath=False)
def solve6(a, b, x):
    """x = a^-1 b for a 6x6 positive definite a (Gaussian elimination with partial pivoting). a and b are
    overwritten (scratch); x gets the result."""
    n = 6
    for k in range(n):
        piv = k
        best = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > best:
                best = abs(a[i, k])
                piv = i
        if piv != k:
            for j in range(n):
                t = a[k, j]
                a[k, j] = a[piv, j]
                a[piv, j] = t
            t = b[k]
            b[k] = b[piv]
            b[piv] = t
        d = a[k, k]
        for i in range(k + 1, n):
            m = a[i, k] / d
            if m != 0.0:
                for j in range(k, n):
                    a[i, j] -= m * a[k, j]
                b[i] -= m * b[k]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= a[i, j] * x[j]
        x[i] = s / a[i, i]
