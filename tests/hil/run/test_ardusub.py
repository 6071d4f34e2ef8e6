"""hil.run.ardusub / hil.run.ardusub_fly / hil.papers.ardusub_compare pure parts, and
json_physics's frame-time accounting
(what a real ArduSub SITL revealed: its frame rate follows 1 / our timestamp step)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.papers.ardusub_compare import finish_time, mission_figures
from hil.run.ardusub import (
    ArduSubConfig,
    ArduSubError,
    ardupilot_defaults,
    endpoints_text,
    find_binary,
    netns_argv,
    param_lines,
)
from hil.run.ardusub_fly import M_PER_1E7_DEG, ned_to_global
from tests.vehicle_sim.json_physics.general_path import GeneralPhysics
from vehicle_sim.faces.ardupilot_json import PwmMapping
from vehicles.model import load_vehicle


def _params(text: str) -> dict[str, float]:
    return {k: float(v) for k, v in (ln.split() for ln in text.splitlines())}


def test_param_lines_frame_motors_and_can():
    p = _params(param_lines())
    assert p["FRAME_CONFIG"] == 2 and p["MOT_PWM_MIN"] == 1100 and p["MOT_PWM_MAX"] == 1900
    assert [p[f"SERVO{n}_FUNCTION"] for n in range(1, 9)] == list(range(33, 41))
    assert "CAN_P1_DRIVER" not in p and "SIM_BARO_RND" not in p
    c = _params(param_lines(can=True, quiet_sensors=True, extra={"WPNAV_SPEED": 30}))
    assert c["CAN_P1_DRIVER"] == 1 and c["CAN_D1_PROTOCOL"] == 1 and c["SIM_CAN_TYPE1"] == 1
    assert c["CAN_D1_UC_ESC_BM"] == 255 and c["CAN_D1_UC_ESC_RV"] == 255
    assert c["SIM_BARO_RND"] == 0 and c["WPNAV_SPEED"] == 30


def test_find_binary_explains_what_to_do(tmp_path, monkeypatch):
    monkeypatch.delenv("ARDUSUB_BIN", raising=False)
    with pytest.raises(ArduSubError, match="ARDUSUB_BIN"):
        find_binary(None)
    f = tmp_path / "ardusub"
    f.write_text("")
    with pytest.raises(ArduSubError, match="not an executable"):
        find_binary(str(f))
    f.chmod(0o755)
    monkeypatch.setenv("ARDUSUB_BIN", str(f))
    assert find_binary(None) == f.resolve()


def test_defaults_found_in_an_ardupilot_tree(tmp_path):
    b = tmp_path / "ardupilot" / "build" / "sitl" / "bin" / "ardusub"
    b.parent.mkdir(parents=True)
    b.write_text("")
    assert ardupilot_defaults(b) is None
    parm = tmp_path / "ardupilot" / "Tools" / "autotest" / "default_params" / "sub-6dof.parm"
    parm.parent.mkdir(parents=True)
    parm.write_text("FRAME_CONFIG 2\n")
    assert ardupilot_defaults(b) == parm


def test_sitl_argv_home_at_sea_level_ports_and_json_model(tmp_path):
    cfg = ArduSubConfig(Path("/x/ardusub"), instance=2, json_port=9100, gcs_udp=[14551])
    argv = cfg.sitl_argv(tmp_path, [tmp_path / "a.parm", tmp_path / "b.parm"])
    a = dict(zip(argv[1::2], argv[2::2]))
    assert a["--model"] == "JSON:127.0.0.1" and a["--sim-port-out"] == "9100" and a["-I"] == "2"
    lat, lon, alt, _ = a["--home"].split(",")
    assert alt == "0"  # altitude 0: ArduSub's baro depth starts at the surface
    # home exactly where the mission's waypoints are computed from (6 digits would move it 4.7 m north)
    assert float(lat) == pytest.approx(cfg.home[0], abs=1e-8) and float(lon) == pytest.approx(
        cfg.home[1], abs=1e-8
    )
    assert a["--serial0"] == "tcp:5780" and a["--serial1"] == "udpclient:127.0.0.1:14551"
    assert a["--defaults"] == f"{tmp_path / 'a.parm'},{tmp_path / 'b.parm'}"
    sim = cfg.sim_argv()
    assert sim[sim.index("--port") + 1] == "9100" and "--bus" not in sim
    can = ArduSubConfig(Path("/x/ardusub"), can=True).sim_argv()
    assert can[can.index("--bus") + 1] == "mcast:0"


def test_endpoints_text_says_the_pace_the_frame_rate_and_the_cpu():
    fast = ArduSubConfig(Path("/x/ardusub"), speedup=10.0, frame_rate_hz=400.0, cpu=1)
    assert "lockstep, at most 10x real time (SITL --speedup), physics frames 400 Hz (SIM_RATE_HZ), both " \
        "processes on CPU 1" in endpoints_text(fast)  # fmt: skip
    assert "lockstep, real time\n" in endpoints_text(ArduSubConfig(Path("/x/ardusub"))) + "\n"


def test_netns_argv_wraps_and_routes_multicast():
    argv = netns_argv(["python", "-c", "pass"])
    assert argv[:2] == ["unshare", "-rn"] and argv[-3:] == ["python", "-c", "pass"]
    assert "ip route add 239.0.0.0/8 dev lo" in argv[4]


def test_ned_to_global_uses_ardupilot_scaling():
    lat, lon = ned_to_global(3.0, 0.0, (47.0, 8.0, 0, 0))
    assert (lat - 470000000) * M_PER_1E7_DEG == pytest.approx(3.0, abs=0.006) and lon == 80000000
    lat, lon = ned_to_global(0.0, 3.0, (47.0, 8.0, 0, 0))
    assert (lon - 80000000) * M_PER_1E7_DEG * math.cos(math.radians(47.0)) == pytest.approx(3.0, abs=0.006)


def test_finish_time_needs_every_waypoint_in_order():
    t = np.arange(5.0)
    wps = np.array([[0, 0, 0], [1, 0, 0]], dtype=float)
    pos = np.array([[1, 0, 0], [0.5, 0, 0], [0, 0, 0], [0.5, 0, 0], [1, 0, 0]], dtype=float)
    assert finish_time(t, pos, wps, 0.1, 0.0) == 4.0  # wp 2 at t=0 does not count before wp 1
    assert finish_time(t, pos[:3], wps, 0.1, 0.0) is None
    f = mission_figures(t, pos, np.ones((5, 8)), wps, 0.0, 0.1)
    assert f["time_to_finish_s"] == 4.0 and f["thrust_n_s"] == pytest.approx(8 * 4.0)
    assert f["rmse_m"] == pytest.approx(0.0) and f["waypoints_reached"] == 2


def test_timestamp_follows_the_asked_frame_time_not_the_substep_grid():
    """SITL's first frame rate is 1200 Hz, then it moves by 1 Hz per frame towards 400 Hz, and with time
    sync it takes 1 / (our timestamp step) as its next rate. If we reported the plant's whole-substep time
    (1 / 1200 s for a 1 / 1199 s frame) SITL's rate would stay at 1200 Hz forever."""
    heavy = load_vehicle("bluerov2-heavy")
    ph = GeneralPhysics(heavy, PwmMapping.from_vehicle(heavy))
    t_prev, rate, rates = 0.0, 1200.0, []
    for _ in range(900):
        ph.step([1500] * 16, 1.0 / int(rate))
        t = ph.state().timestamp
        new_rate = 1.0 / (t - t_prev)  # what SITL's adjust_frame_time takes
        rate = min(max(400.0, new_rate - 1), new_rate + 1)  # then towards loop_rate_hz 400
        rates.append(rate)
        t_prev = t
    assert rates[-1] == pytest.approx(400.0, abs=1.0)
    assert abs(ph.plant.t - ph.state().timestamp) <= 0.5 / ph.plant.physics_rate_hz + 1e-12


def test_compare_table_has_a_column_per_figure():
    from hil.papers.ardusub_compare import table

    row = {"who": "x", "waypoints_reached": 5, "rmse_m": 0.1, "worst_m": 0.2, "time_to_finish_s": None}
    lines = table([{**row, "thrust_n_s": 10.0}, {"who": "y", "skipped": "no"}]).splitlines()
    assert all(ln.count("|") == 7 for ln in lines), lines
    assert "| x | 5/5 | 0.100 | 0.200 | - | 10 |" in lines
