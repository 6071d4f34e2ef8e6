"""The allocator interface the core flies through: generalised force tau -> normalised actuator commands.

Two strategies implement it: autopilot.allocation.thrusters.ThrustAllocator (an underwater vehicle's
thrusters, pseudo-inverse with direction-preserving saturation, commands in [-1, 1]) and
autopilot.allocation.quad_mixer.MixerAllocator (a multicopter's rotors, thrust first then moments, commands in
[0, 1]). The core (autopilot.core) knows only this Protocol.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Allocator(Protocol):
    """tau (6, body FRD, N / N m) -> commands for the n actuators, with the saturation scale."""

    n: int  # number of actuators (thrusters, rotors)
    enabled: np.ndarray  # (n,) bool: the actuators allocated over (a lost ESC's is false)

    def set_enabled(self, mask: np.ndarray) -> None:
        """Allocate over the actuators where mask is true; ValueError (one line) if this vehicle cannot."""
        ...

    def tau_to_commands(self, tau: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, float]:
        """(commands (n,), a fresh array, and the saturation scale in [0, 1], 1 = none) for tau * axes.
        tau and axes are flat float64 arrays of 6 (axes: 1 = keep the component, 0 = drop it); ValueError
        (one line) when tau is not finite."""
        ...
