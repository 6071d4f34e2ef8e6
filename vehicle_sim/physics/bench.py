"""Physics benchmark: us per RK4 substep and real-time factor of Plant.advance (compiled kernel).

python -m vehicle_sim.physics.bench [vehicle] [sim_seconds]
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from vehicle_sim.physics.dynamics import Plant
from vehicles.model import load_vehicle


def bench_physics(
    vehicle: str = "bluerov2-heavy",
    sim_seconds: float = 10.0,
    physics_rate_hz: float = 1000.0,
    call_period_s: float = 0.004,
    repeats: int = 5,
) -> dict:
    """Time sim_seconds of physics advanced in calls of call_period_s (the IMU period); median of repeats.

    Returns dict: vehicle, n_thrusters, physics_rate_hz, call_period_s, compile_s (first call, includes
    loading the numba cache), us_per_step, real_time_factor, repeats.
    """
    veh = load_vehicle(vehicle)
    plant = Plant(veh, physics_rate_hz)
    t0 = time.perf_counter()
    plant.advance(1.0 / physics_rate_hz)
    compile_s = time.perf_counter() - t0
    n_calls = max(1, round(sim_seconds / call_period_s))
    rng = np.random.default_rng(1)
    steps = n_calls * round(call_period_s * physics_rate_hz)
    times = []
    for _ in range(repeats):
        plant.reset()
        plant.set_thruster_commands(rng.uniform(-0.5, 0.5, plant.n_thrusters))
        t0 = time.perf_counter()
        for _ in range(n_calls):
            plant.advance(call_period_s)
        times.append(time.perf_counter() - t0)
    el = statistics.median(times)
    return {
        "vehicle": vehicle,
        "n_thrusters": plant.n_thrusters,
        "physics_rate_hz": physics_rate_hz,
        "call_period_s": call_period_s,
        "compile_s": compile_s,
        "us_per_step": el / steps * 1e6,
        "real_time_factor": steps / physics_rate_hz / el,
        "repeats": repeats,
    }


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    vehicle = args[0] if args else "bluerov2-heavy"
    secs = float(args[1]) if len(args) > 1 else 10.0
    r = bench_physics(vehicle, secs)
    print(
        f"{r['vehicle']}: {r['n_thrusters']} thrusters, {r['physics_rate_hz']:.0f} Hz RK4, calls of "
        f"{r['call_period_s'] * 1e3:.1f} ms: {r['us_per_step']:.2f} us/step, real-time factor "
        f"{r['real_time_factor']:.0f}x (median of {r['repeats']}); first call {r['compile_s']:.2f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
