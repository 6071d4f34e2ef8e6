"""The controller registry: stable CTRL_TYPE ids, a toy controller added by the recipe, format-1 files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from autopilot.allocation.thrusters import ThrustAllocator
from autopilot.control import registry
from autopilot.control.base import Controller
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.gcs.params import FORMAT_KEY, ParamRegistry
from autopilot.types import ParamSpec, Reference
from vehicle_sim.physics.dynamics import Plant
from vehicles.model import load_vehicle

# The ids of the controllers shipped today: fixed for good (parameter files hold them).
SHIPPED = {
    "ansf": 0,
    "backstepping": 1,
    "dtac": 2,
    "l1": 3,
    "pid": 4,
    "pid_dob": 5,
    "quad_pid": 6,
    "stsmc": 7,
}


class ToyPD(Controller):
    """tau = -Kp (eta - eta_r) - Kd nu on every axis, in the earth frame taken as the body frame (a toy)."""

    name = "toy_pd"
    h = 0.02

    def __init__(self, vehicle) -> None:
        super().__init__()
        self._add_params([ParamSpec("TOY_KP", 40.0, 0.0, 1e3), ParamSpec("TOY_KD", 80.0, 0.0, 1e3)])

    def update(self, t, eta, nu, ref: Reference) -> np.ndarray:
        eta, nu = self._checked_state(t, eta, nu, ref)
        return -self._values["TOY_KP"] * (eta - ref.eta_r) - self._values["TOY_KD"] * nu

    def reset(self) -> None:
        pass

    def telemetry(self) -> dict[str, float]:
        return {}


@pytest.fixture
def toy():
    before = registry.controller_ids()
    entry = registry.register_controller("toy_pd", ToyPD, ctrl_type=registry.next_free_ctrl_type())
    yield entry
    registry.unregister_controller("toy_pd")
    assert registry.controller_ids() == before


def test_shipped_ids_are_the_sorted_index_of_format_1():
    assert registry.controller_ids() == SHIPPED
    assert [registry.ctrl_type_of(n) for n in registry.FORMAT1_NAMES] == list(range(8))


def test_a_toy_controller_takes_the_next_id_and_changes_no_other(toy):
    assert toy.ctrl_type == 8
    ids = registry.controller_ids()
    assert ids.pop("toy_pd") == 8 and ids == SHIPPED
    assert registry.controller_of_ctrl_type(8) == "toy_pd"
    assert "8=toy_pd" in registry.ctrl_type_doc()


def test_a_toy_controller_holds_a_point_in_closed_loop(toy):
    veh = load_vehicle("bluerov2-heavy")
    ctl = registry.make_controller("toy_pd", veh)
    plant, alloc = Plant(veh), ThrustAllocator(veh)
    plant.reset(np.zeros(6))
    ref = Reference(np.array([1.0, 0.0, 0.5, 0.0, 0.0, 0.0]))
    for k in range(1500):  # 30 s at h
        tau = ctl.update(k * ctl.h, plant.eta(), plant.nu(), ref)
        f, _ = alloc.allocate_with_scale(tau)
        plant.set_thruster_commands(alloc.commands(f))
        plant.advance(ctl.h)
    assert np.linalg.norm(plant.eta()[:3] - ref.eta_r[:3]) < 0.1


def test_the_core_builds_and_steps_a_toy_controller(toy):
    core = AutopilotCore(load_vehicle("bluerov2-heavy"), config=CoreConfig(controller="toy_pd"))
    assert isinstance(core.controller, ToyPD)
    assert core.step(0.0).commands.shape == (core.n_thrusters,)


def test_refused_registrations():
    with pytest.raises(ValueError, match="taken by 'pid'"):
        registry.register_controller("other", ToyPD, ctrl_type=4)
    with pytest.raises(ValueError, match="registered already"):
        registry.register_controller("pid", ToyPD, ctrl_type=99)
    with pytest.raises(ValueError, match="names no controller"):
        registry.controller_of_ctrl_type(99)


def test_a_format_1_parameter_file_keeps_its_choice(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"CTRL_TYPE": 4.0}))  # format 1: index 4 of the sorted names, pid
    reg = ParamRegistry(path)
    reg.add(ParamSpec("CTRL_TYPE", 0.0, 0.0, 7.0))
    assert registry.controller_of_ctrl_type(reg.get("CTRL_TYPE")) == "pid"
    reg.save()
    saved = json.loads(path.read_text())
    assert saved[FORMAT_KEY] == 2 and saved["CTRL_TYPE"] == 4.0
    assert ParamRegistry(path)._stored == {"CTRL_TYPE": 4.0}  # the format key is no parameter
