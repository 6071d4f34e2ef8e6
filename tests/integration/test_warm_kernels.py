"""Every compiled kernel the loops call is warm before READY (common.kernel_census).

A kernel that meets a new argument type inside a real-time loop compiles there: the simulator's read of
HIL_ACTUATOR_CONTROLS from the socket's bytes (a read-only array where start-up warmed a writable one) took
~1 s to compile on a fresh clone, 2-4 s on a loaded machine, and the autopilot's IMU-lost failsafe (1 s)
surfaced the vehicle it had just armed. Real processes over real sockets: vehicle-sim and the autopilot, a
pymavlink GCS arms the vehicle and puts it in DEPTH_HOLD or, a quad, sends it up (NAV_TAKEOFF), so thrust
flows and the control and command paths run; both are stopped, and both stats files must name no kernel
signature taken on after READY (compiled or loaded from numba's cache: the census counts both, so the test
holds on a warm cache too). Three wirings: thrust over MAVLink in real time, over DroneCAN (mcast bus) in
lockstep, a quad's rotors over DroneCAN in lockstep.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import get_personality
from autopilot.types import Mode
from hil.run.stack import Stack, StackConfig
from tests.integration._probes import ProbeGcs

pytestmark = [pytest.mark.integration]

PX4 = get_personality("px4")
FLY_S = 3.0  # wall s in the mode flown: ~150 control steps at 50 Hz, every path of a holding vehicle run

WIRINGS = {  # the mode flown, and the modes it may be in at the end (a take-off ends in HOLD, still armed)
    "mavlink-realtime": dict(
        lockstep=False, sim=["--actuators", "mavlink"], ap=["--output", "mavlink"], fly=Mode.DEPTH_HOLD
    ),
    "can-lockstep": dict(lockstep=True, sim=["--actuators", "can"], ap=[], fly=Mode.DEPTH_HOLD),
    "quad-can-lockstep": dict(
        lockstep=True,
        sim=["--actuators", "can"],
        ap=[],
        fly=Mode.TAKEOFF,
        vehicle="quad-x",
        controller="quad_pid",
        rate_hz=250.0,
        end=(Mode.TAKEOFF, Mode.HOLD),
    ),
}


@pytest.mark.parametrize("wiring", sorted(WIRINGS))
def test_no_kernel_is_compiled_or_loaded_after_ready(
    wiring, tmp_path, free_tcp_port, free_udp_ports, mcast_bus
):
    w = WIRINGS[wiring]
    out_port, gcs_port = free_udp_ports(2)
    sim_stats, ap_stats = tmp_path / "sim.json", tmp_path / "ap.json"
    extra = {k: w[k] for k in ("vehicle", "controller", "rate_hz") if k in w}
    cfg = StackConfig(
        **extra,
        hil_port=free_tcp_port,
        gcs_ports=[out_port],
        bus=mcast_bus if w["sim"][-1] == "can" else "none",
        lockstep=w["lockstep"],
        param_file=str(tmp_path / "params.json"),
        sim_args=[*w["sim"], "--stats-file", str(sim_stats)],
        autopilot_args=[*w["ap"], "--gcs", f"udpin:127.0.0.1:{gcs_port}", "--stats-file", str(ap_stats)],
    )
    stack = Stack(cfg)
    gcs = ProbeGcs(gcs_port)
    gcs.timeout_s = 30.0
    try:
        stack.start()
        gcs.heartbeat()
        deadline = time.monotonic() + 30
        while gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:  # until a nav fix
            assert time.monotonic() < deadline, "arming refused for 30 s"
            time.sleep(0.5)
        if w["fly"] is Mode.TAKEOFF:  # a climb to MIS_TAKEOFF_ALT (NaN altitude), then HOLD in the air
            res = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        else:
            cm = PX4.encode(w["fly"])
            res = gcs.command(
                M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (cm >> 16) & 0xFF, cm >> 24
            )
        assert res == M.MAV_RESULT_ACCEPTED
        end = time.monotonic() + FLY_S
        while time.monotonic() < end:
            gcs.heartbeat()  # our heartbeats keep the GCS-loss failsafe quiet
    finally:
        gcs.close()
        stack.stop()
    sim, ap = json.loads(sim_stats.read_text()), json.loads(ap_stats.read_text())
    end = [m.value for m in w.get("end", (w["fly"],))]
    assert ap["armed"] and ap["mode"] in end, (ap["armed"], ap["mode"])  # it flew what it was told
    late = {"vehicle-sim": sim["late_kernels"], "autopilot": ap["late_kernels"]}
    assert late == {"vehicle-sim": [], "autopilot": []}, late
