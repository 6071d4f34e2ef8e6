"""The simulator side of a scenario, shared by the in-process runner and the HIL scenario simulator process.

``ScenarioSimCore`` is a vehicle_sim.simulator.SimulatorCore with the scenario's additions:
- a warm-up: before ``start_us`` the vehicle is held at the initial state (eta0 NED m / ZYX rad, nu0 body
  FRD) like a vehicle on its launch crane, so the estimator converges and arming happens at a known time;
- events (vehicle_sim.physics.events.EventRunner), checked before every physics step, with their firing times
  recorded in scenario time (s after the start);
- an optional ``gate`` called once when the start tick is sensed (the HIL path blocks there until the runner
  has armed the autopilot and started the mission over MAVLink, so the start happens at the same sim time as
  in-process).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hil.scenarios.model import Scenario
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.physics.events import EventRunner, events_from_list
from vehicle_sim.sensors.suite import SensorConfig, SensorSuite
from vehicle_sim.simulator import SimulatorCore
from vehicles.model import load_vehicle

PHYSICS_RATE_HZ = 1000.0  # vehicle_sim's default RK4 rate


class ScenarioSimCore(SimulatorCore):
    """SimulatorCore + warm-up hold + events. Times: t_us since power-on (us); start_us = warm-up end."""

    def __init__(self, plant, sensors, n_thrusters: int, events, eta0, nu0, start_us: int) -> None:
        super().__init__(plant, sensors, n_thrusters)
        self.events = events
        if getattr(events, "faults", False) is None:  # fault events act on this core's FaultBoard
            events.faults = self.faults
        self.eta0 = np.asarray(eta0, dtype=float)
        self.nu0 = np.asarray(nu0, dtype=float)
        self.start_us = int(start_us)
        self.fired: list[tuple[float, str]] = []  # (scenario time s, event name)
        self.gate: Callable[[], None] | None = None
        self._gated = False
        plant.reset(self.eta0, self.nu0, t0=0.0)

    @property
    def t_rel_s(self) -> float:
        """Scenario time: s since the start (negative during the warm-up)."""
        return (self.t_us - self.start_us) * 1e-6

    def sense(self):
        """SimulatorCore.sense, the gate called first when the start tick is sensed. From then on the
        instance's ``sense`` is SimulatorCore.sense itself (no check per tick)."""
        if not self._gated and self.t_us >= self.start_us:
            self._gated = True
            self.sense = super().sense  # type: ignore[method-assign]
            if self.gate is not None:
                self.gate()
        return super().sense()

    def advance(self) -> None:
        if self.t_us < self.start_us:  # held: time runs, the state does not
            self.t_us += self.period_us
            self.plant.reset(self.eta0, self.nu0, t0=self.t_s)
            return
        now = self.events.update(self.plant)
        if now:
            t_rel = self.t_rel_s
            self.fired.extend([(t_rel, name) for name in now])
        SimulatorCore.advance(self)


def build_sim_core(sc: Scenario, control_period_s: float) -> ScenarioSimCore:
    """Plant, sensors (seeded), events and warm-up of a scenario. The warm-up is rounded up to a whole
    number of control periods so the start falls on the autopilot's control grid (and moved one control
    period further when it would fall on a navigation-fix tick)."""

    vehicle = load_vehicle(sc.vehicle)
    cfg, _ignored = SensorConfig.from_dict(vehicle.sensors, rho_kg_m3=vehicle.rho_kg_m3, g=vehicle.g)
    sensors = SensorSuite(cfg, seed=sc.seed)
    plant = Plant(vehicle, physics_rate_hz=PHYSICS_RATE_HZ)
    period_us = sensors.base_period_us
    ctrl_us = round(control_period_s * 1e6)
    start_us = int(np.ceil(round(sc.warmup_s * 1e6) / ctrl_us) * ctrl_us)
    start_us = int(np.ceil(start_us / period_us) * period_us)
    nav_us = round(1e6 / cfg.navfix.rate_hz)
    if nav_us > 0 and start_us % nav_us == 0:
        # not on a navigation-fix tick: the estimate the autopilot reports while the HIL simulator holds at
        # the start is then the one its first armed step uses (up to one IMU/pressure update), so the HIL
        # path knows where the first mission leg starts (hil.run.gcs_side.replay_mission_reference)
        start_us += ctrl_us
    events = EventRunner(events_from_list(sc.events_shifted(start_us * 1e-6)))
    return ScenarioSimCore(plant, sensors, len(vehicle.thrusters), events, sc.eta0, sc.nu0, start_us)
