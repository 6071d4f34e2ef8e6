"""Real PX4 SITL (airframe 1022, BlueROV2 Heavy) on vehicle_sim with no shim (issue 16), judged on
vehicle_sim's truth log.

Needs a PX4 SITL binary in $PX4_BIN (build: docs/px4.md); skipped with the reason otherwise. One PX4 +
vehicle_sim pair (hil.run.px4.Px4Stack, a free instance, its own working directory) serves the module; a
pymavlink ground station (hil.run.px4_fly.Px4Link) on PX4's API port flies it. PX4's clock is the simulator's
(lockstep), so the windows it reports index the truth log. Lockstep is capped at 4x real time: our sticks are
sent on the wall clock and PX4's manual-control loss timeout (COM_RC_LOSS_T, scaled by PX4_SIM_SPEED_FACTOR)
is in sim time.
"""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

from hil.run.px4 import Px4Config, Px4Stack, choose_instance, find_binary
from hil.run.px4_fly import Px4Link
from vehicle_sim.records.truth_log import load_truth_log

BIN = os.environ.get("PX4_BIN", "")
pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.skipif(
        not (BIN and os.access(BIN, os.X_OK)),
        reason="PX4_BIN is not set to a PX4 SITL binary (build it as docs/px4.md says)",
    ),
]
SPEED = 4.0


class Run:
    """The module's PX4 + vehicle_sim pair, its ground station and sticks (sent with every pump)."""

    def __init__(self, tmp) -> None:
        self.truth = tmp / "truth.csv"
        cfg = Px4Config(find_binary(BIN), instance=choose_instance(), workdir=tmp / "px4", status_every=1.0)
        cfg.speed_factor, cfg.truth_log = SPEED, str(self.truth)
        self.cfg = cfg
        self.stack = Px4Stack(cfg).start()
        self.link = Px4Link(cfg.api)
        self.stick = (0, 0, 500, 0)

    def tick(self) -> None:
        self.link.heartbeat()
        self.link.sticks(*self.stick)

    def hold(self, sim_s: float) -> tuple[float, float]:
        t0 = self.link.t_px4
        return t0, self.link.sim_time_after(sim_s, self.tick)

    def eta_change(self, t0: float, t1: float) -> np.ndarray:
        tr = load_truth_log(self.truth)
        t, eta = tr["t"], tr["eta"]
        i, j = np.searchsorted(t, t0), min(np.searchsorted(t, t1), len(t) - 1)
        d = eta[j] - eta[i]
        d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi
        return d

    def nu_change(self, t0: float, t1: float) -> np.ndarray:
        """Body velocity change (u v w m/s, p q r rad/s) from t0 to t1."""
        tr = load_truth_log(self.truth)
        t, nu = tr["t"], tr["nu"]
        return nu[min(np.searchsorted(t, t1), len(t) - 1)] - nu[np.searchsorted(t, t0)]

    def sim_status(self) -> dict[str, int]:
        line = [ln for ln in self.stack.sim.output().splitlines() if ln.startswith("status ")][-1]
        return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)\b(?![.\d])", line)}

    def close(self) -> None:
        self.link.close()
        self.stack.stop()


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    run = Run(tmp_path_factory.mktemp("px4-sitl"))
    try:
        yield run
    finally:
        run.close()


@pytest.mark.timeout(600)
def test_px4_arms_and_holds_lockstep_without_misses_for_60_sim_s(px4):
    px4.hold(2.0)
    px4.link.set_mode("MANUAL", tick=px4.tick)
    px4.stick = (0, 0, 0, 0)  # PX4 arms only with the throttle stick low ("throttle not in safe position")
    px4.link.arm(tick=px4.tick)
    px4.stick = (0, 0, 500, 0)
    before = px4.sim_status()
    t0, t1 = px4.hold(60.0)
    after = px4.sim_status()
    assert px4.link.armed() and t1 - t0 >= 60.0
    assert after["free_run_steps"] == before["free_run_steps"] > 1000  # PX4 answered ~7 s in
    assert after["lockstep_misses"] == 0
    assert after["lockstep_answers"] - before["lockstep_answers"] >= 60.0 / 0.004 - 250  # every step


@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    "axis, stick, sign",
    [(0, (600, 0, 500, 0), 1), (1, (0, 600, 500, 0), 1), (2, (0, 0, 800, 0), -1), (5, (0, 0, 500, 600), 1)],
    ids=["surge-forward", "sway-right", "heave-up", "yaw-right"],
)
def test_manual_thrust_moves_the_vehicle_the_right_way_on_each_axis(px4, axis, stick, sign):
    if not px4.link.armed():
        pytest.skip("needs the armed vehicle of the first test")
    px4.stick = (0, 0, 500, 0)
    px4.hold(5.0)  # sticks centred: the last axis's motion dies down (damping time ~1.5 s)
    px4.stick = stick
    t0, t1 = px4.hold(3.0)
    px4.stick = (0, 0, 500, 0)
    d = px4.nu_change(t0, t1)  # body velocities: the thrust's own axes, whatever the heading
    print(f"{axis=} {stick=} body velocity change {np.round(d, 3)}")
    # m/s or rad/s in 3 s: the direction is what is judged; the size is PX4's manual gains' (UUV_MGM_*),
    # measured 0.086 m/s surge, 0.074 m/s sway, 0.057 m/s heave, 0.077 rad/s yaw (stick 0.6, throttle 0.6)
    assert sign * d[axis] > 0.01, d
    same_kind = d[:3] if axis < 3 else d[3:]
    others = np.delete(np.abs(same_kind), axis % 3)
    assert np.all(others < abs(d[axis]) / 3), d  # the commanded axis leads


@pytest.mark.timeout(600)
@pytest.mark.xfail(
    strict=True,
    reason="PX4's UUV holds position in MISSION: uuv_pos_control follows trajectory_setpoint6dof, which "
    "nothing publishes in AUTO (rc.uuv_apps starts no FlightModeManager), docs/px4.md",
)
def test_px4_mission_mode_reaches_its_waypoints(px4):
    link = px4.link
    link.set_origin()
    px4.hold(2.0)
    wps = [(2.0, 0.0, 1.5), (2.0, 2.0, 1.5)]
    link.upload_mission(wps)
    link.set_mode("MISSION", tick=px4.tick)
    if not link.armed():
        link.arm(tick=px4.tick)
    t0, t1 = px4.hold(60.0)
    tr = load_truth_log(px4.truth)
    w = (tr["t"] >= t0) & (tr["t"] <= t1)
    pos = tr["eta"][w, :3]
    for wp in wps:
        assert np.min(np.linalg.norm(pos - np.array(wp), axis=1)) < 0.5, wp
