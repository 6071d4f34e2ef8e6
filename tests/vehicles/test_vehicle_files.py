"""Vehicle files: load, configuration matrices, ArduSub mapping, and one-line errors for bad files."""

from __future__ import annotations

import numpy as np
import pytest

from vehicles.files import VehicleFileError
from vehicles.files import available as available_vehicles
from vehicles.model import load_vehicle

NAMES = ["ac-rov", "auv-6dof", "bluerov2-heavy", "seed-uuv"]


def test_available_and_all_load():
    assert set(NAMES) <= set(available_vehicles())
    for n in NAMES:
        v = load_vehicle(n)
        m = v.mass_matrix
        assert np.allclose(m, m.T) and np.linalg.eigvalsh(m).min() > 0
        assert v.kind == "underwater" and v.name == n
        assert all(isinstance(x, int | float) for x in v.sensors.values())
        for t in v.thrusters:
            assert t.max_forward_n > 0 and t.max_reverse_n >= 0 and 1 <= t.node_id <= 127


@pytest.mark.parametrize(
    ("name", "rank"), [("bluerov2-heavy", 6), ("seed-uuv", 6), ("ac-rov", 2), ("auv-6dof", 6)]
)
def test_b_matrix_rank(name, rank):
    b = load_vehicle(name).b_matrix
    assert np.linalg.matrix_rank(b) == rank


def test_bluerov2_b_matrix_symmetry_and_ardusub_factors():
    """Columns mirror about the x-z plane; B rows carry the signs of ArduSub's VECTORED_6DOF factors."""
    v = load_vehicle("bluerov2-heavy")
    b = v.b_matrix
    assert b.shape == (6, 8)
    mirror = np.diag([1, -1, 1, -1, 1, -1])  # y -> -y reflection of a wrench
    for i, j in ((0, 1), (2, 3), (4, 5), (6, 7)):
        assert np.allclose(mirror @ b[:, i], b[:, j])
    assert np.allclose(b.sum(axis=1), [0, 0, 4, 0, 0, 0], atol=1e-12)
    fac = np.array(v.ardusub["factors"])  # roll pitch yaw throttle forward lateral
    # positive motor output: forward -> +X, lateral -> +Y, throttle (up) -> -Z, roll/pitch/yaw -> +K/+M/+N
    rows = {0: 3, 1: 4, 2: 5, 4: 0, 5: 1}
    # (ArduSub leaves out the small roll/pitch moments of the horizontal thrusters, which sit 8.5 cm below CO:
    # compare where a factor is non-zero.)
    for f_col, b_row in rows.items():
        nz = fac[:, f_col] != 0
        assert np.array_equal(np.sign(fac[nz, f_col]), np.sign(b[b_row, nz]))
    nz = fac[:, 3] != 0
    assert np.array_equal(np.sign(fac[nz, 3]), -np.sign(b[2, nz]))
    assert np.allclose(b[2, ~nz], 0)
    assert [m["thruster"] for m in v.ardusub["motors"]] == [f"t{i}" for i in range(1, 9)]
    assert [t.esc_index for t in v.thrusters] == list(range(8))


def test_auv_6dof_is_identity_and_saturates():
    v = load_vehicle("auv-6dof")
    assert np.allclose(v.b_matrix, np.eye(6))
    sat = [t.curve.max_forward_n for t in v.thrusters]
    assert np.allclose(sat, np.array([7.00, 9.49, 9.49, 0.95, 4.75, 4.75]) * np.tanh(3.0))
    assert all(t.time_constant_s == 0.25 for t in v.thrusters)


def test_bluerov2_numbers_from_source():
    v = load_vehicle("bluerov2-heavy")
    assert v.mass_kg == 13.5 and np.allclose(np.diag(v.inertia), [0.26, 0.23, 0.37])
    assert np.allclose(np.diag(v.added_mass), [6.36, 7.12, 18.68, 0.189, 0.135, 0.222])
    assert np.allclose(np.diag(v.damping_quadratic), [141, 217, 190, 1.19, 0.47, 1.5])
    assert v.damping_linear[0, 0] == 13.7 and v.damping_linear[2, 2] == 33.0 and v.damping_linear[4, 4] == 0.8


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return str(p)


GOOD = """
name = "x"
[rigid_body]
mass_kg = 1.0
inertia_kg_m2 = [0.1, 0.1, 0.1]
volume_m3 = 0.001
[hydrodynamics]
added_mass = [0, 0, 0, 0, 0, 0]
damping_linear = [1, 1, 1, 1, 1, 1]
[[thrusters]]
direction = [1, 0, 0]
curve = { type = "t200" }
"""


def test_minimal_file_loads(tmp_path):
    v = load_vehicle(_write(tmp_path, GOOD))
    assert v.thrusters[0].node_id == 20 and v.thrusters[0].max_forward_n == pytest.approx(30.62, abs=0.01)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("this is = = not toml", "not valid TOML"),
        (GOOD.replace("mass_kg = 1.0", "mass_kg = -1.0"), "mass_kg"),
        (GOOD.replace("mass_kg = 1.0\n", ""), "mass_kg"),
        (GOOD.replace('type = "t200"', 'type = "warp"'), "unknown curve type"),
        (GOOD.replace("direction = [1, 0, 0]", "direction = [0, 0, 0]"), "direction"),
        (
            GOOD.replace("damping_linear = [1, 1, 1, 1, 1, 1]", "damping_linear = [1, -5, 1, 1, 1, 1]"),
            "positive semi-definite",
        ),
        ("bogus = 3\n" + GOOD, "unknown top-level keys"),
        (GOOD + '[[thrusters]]\ndirection = [0, 1, 0]\ncurve = { type = "t200" }\nesc_index = 0\n', "unique"),
    ],
)
def test_bad_files_give_one_line_errors(tmp_path, text, needle):
    with pytest.raises(VehicleFileError) as e:
        load_vehicle(_write(tmp_path, text))
    msg = str(e.value)
    assert "\n" not in msg and needle in msg


def test_unknown_name_lists_known_vehicles():
    with pytest.raises(VehicleFileError) as e:
        load_vehicle("bluerov3")
    assert "bluerov2-heavy" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(VehicleFileError):
        load_vehicle("/nonexistent/dir/x.toml")


def test_load_tells_the_kind_of_any_file_anywhere(tmp_path):
    import shutil

    import vehicles
    from vehicles.files import VEHICLE_DIR

    assert vehicles.load("bluerov2-heavy").kind == "underwater" == vehicles.kind("bluerov2-heavy")
    assert vehicles.load("quad-x").kind == "multicopter" == vehicles.kind("quad-x")
    copy = tmp_path / "elsewhere" / "my-quad.toml"
    copy.parent.mkdir()
    shutil.copy(VEHICLE_DIR / "quad-x.toml", copy)
    assert vehicles.load(str(copy)).kind == "multicopter"
    for bad, needle in [("no-such-vehicle", "unknown vehicle"), (str(tmp_path / "none.toml"), "not found")]:
        with pytest.raises(VehicleFileError, match=needle) as e:
            vehicles.kind(bad)
        assert "\n" not in str(e.value)
    odd = tmp_path / "odd.toml"
    odd.write_text('kind = "boat"\n')
    with pytest.raises(VehicleFileError, match="kind 'boat'"):
        vehicles.load(odd)
