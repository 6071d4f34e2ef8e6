import json
import math

import pytest

from autopilot.gcs.params import ParamRegistry
from autopilot.types import ParamError, ParamSpec


class FakeController:
    def __init__(self):
        self.gains = {"KP": 5.0, "KV": 300.0}

    def params(self):
        return [ParamSpec("KP", 5.0, 0.0, 100.0, "1/s"), ParamSpec("KV", 300.0, 0.0, 5000.0, "N s/m")]

    def get_param(self, name):
        return self.gains[name]

    def set_param(self, name, value):
        if name == "KV" and value == 13.0:
            raise ValueError("unlucky gain")
        self.gains[name] = value


def test_set_validates_and_routes_to_controller(tmp_path):
    reg = ParamRegistry(tmp_path / "p.json")
    ctrl = FakeController()
    reg.add_controller(ctrl)
    reg.add(ParamSpec("CTRL_TYPE", 1, 0, 3))
    assert reg.names() == ["KP", "KV", "CTRL_TYPE"]
    assert reg.set("KP", 7.0) == 7.0 and ctrl.gains["KP"] == 7.0
    for name, value, why in [
        ("KP", 101.0, "out of range"),
        ("KP", math.nan, "finite"),
        ("KV", 13.0, "unlucky"),
        ("NOPE", 1.0, "unknown"),
        ("KP", "abc", "not a number"),
    ]:
        with pytest.raises(ParamError, match=why):
            reg.set(name, value)
    assert ctrl.gains == {"KP": 7.0, "KV": 300.0}  # refused sets changed nothing
    assert reg.get("CTRL_TYPE") == 1.0


def test_persistence_round_trip_and_bad_file(tmp_path):
    path = tmp_path / "p.json"
    reg = ParamRegistry(path)
    reg.add_controller(FakeController())
    reg.set("KV", 250.0)
    assert json.loads(path.read_text())["KV"] == 250.0
    assert not list(tmp_path.glob("*.tmp"))  # temp file renamed away
    ctrl2 = FakeController()
    reg2 = ParamRegistry(path)
    reg2.add_controller(ctrl2)
    assert reg2.get("KV") == 250.0 and ctrl2.gains["KV"] == 250.0
    # a stored value that is out of range now is ignored; a corrupt file falls back to defaults
    path.write_text(json.dumps({"KP": 1e9}))
    reg3 = ParamRegistry(path)
    reg3.add_controller(FakeController())
    assert reg3.get("KP") == 5.0
    path.write_text("{not json")
    reg4 = ParamRegistry(path)
    reg4.add(ParamSpec("A", 1.0, 0, 2))
    assert reg4.get("A") == 1.0


def test_names_and_indices():
    reg = ParamRegistry()
    with pytest.raises(ValueError):
        reg.add(ParamSpec("THIS_NAME_IS_TOO_LONG", 0.0))
    reg.add(ParamSpec("A", 0.0))
    with pytest.raises(ValueError):
        reg.add(ParamSpec("A", 0.0))
    assert reg.index("A") == 0 and reg.name_at(0) == "A"
    with pytest.raises(ParamError):
        reg.name_at(5)
