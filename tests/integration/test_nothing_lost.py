"""Nothing lost (issue 9): parameters and missions survive kill -9 in the middle of a write, live logs lose at
most the last second, and an autopilot killed mid-mission comes back disarmed and never re-arms by itself.

The write tests run a helper process that rewrites the file as fast as it can and kill -9 it at random
instants, many times: after each kill the file must hold the last or the next complete content (all values of
one generation), never a torn or empty one. Seed: HIL_FUZZ_SEED (printed).
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from common.geo import DEFAULT_ORIGIN
from hil.run.stack import Stack
from tests.integration._probes import ProbeGcs, read_stats
from tests.integration.clients import gcs_stats_config
from tests.integration.test_fuzz import fuzz_seed

pytestmark = [pytest.mark.integration, pytest.mark.reliability]

KILLS = int(os.environ.get("HIL_KILL_ITERATIONS", "20"))
N_PARAMS = 200

PARAM_WRITER = f"""
import sys
from autopilot.gcs.params import ParamRegistry
from autopilot.types import ParamSpec
reg = ParamRegistry(sys.argv[1])
for i in range({N_PARAMS}):
    reg.add(ParamSpec(f"P{{i:03d}}", 0.0, -1e9, 1e9))
g = int(reg.get("P000"))
print("READY", g, flush=True)
while True:
    g += 1
    for i in range({N_PARAMS} - 1):
        reg.set(f"P{{i:03d}}", g, persist=False)
    reg.set("P{N_PARAMS - 1:03d}", g)  # the PARAM_SET path: validate, apply, save atomically
    print("SAVED", g, flush=True)
"""

MISSION_WRITER = """
import sys
from autopilot.gcs.mission_store import MissionStore
from autopilot.guidance.mission_items import MissionItem
store = MissionStore(sys.argv[1])
items = store.load()
g = int(-items[0].z) if items else 0
print("READY", g, flush=True)
while True:
    g += 1
    n = 1 + g % 300
    store.save([MissionItem(k, 6, 16, param2=1.0, x=634389000 + k, y=1039900, z=-float(g)) for k in range(n)])
    print("SAVED", g, flush=True)
"""


def read_generation(kind: str, path: Path) -> int:
    """The one generation the whole file holds; AssertionError when it is torn or mixed."""
    if kind == "params":
        import json

        data = json.loads(path.read_text())  # raises on a torn file
        gens = {v for k, v in data.items() if k.startswith("P")}
        n = sum(k.startswith("P") for k in data)
        assert n == N_PARAMS and len(gens) == 1, f"mixed or short parameter file: {n}, {gens}"
        return int(gens.pop())
    from autopilot.gcs.mission_store import MissionStore

    items = MissionStore(path).load()  # raises MissionStoreError on a torn or invalid file
    gens = {-it.z for it in items}
    assert len(gens) == 1, f"mixed mission: {gens}"
    g = int(gens.pop())
    assert len(items) == 1 + g % 300, f"mission of generation {g} has {len(items)} items"
    return g


@pytest.mark.parametrize("kind", ["params", "mission"])
def test_kill9_mid_write_leaves_old_or_new_file(kind, tmp_path, reliability):
    """kill -9 a process rewriting the parameter (mission) file at random instants, KILLS times."""
    seed = fuzz_seed()
    rng = random.Random(seed)
    path = tmp_path / ("params.json" if kind == "params" else "params.json.mission.json")
    script = PARAM_WRITER if kind == "params" else MISSION_WRITER
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    last_file = 0
    mid_write = 0
    saves = 0
    for _ in range(KILLS):
        p = subprocess.Popen(
            [sys.executable, "-c", script, str(path)],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=os.getcwd(),
        )
        assert p.stdout is not None
        first = p.stdout.readline().split()
        assert first[:1] == ["READY"], f"writer did not start: {first}"
        assert int(first[1]) == last_file, "the writer did not start from the file's content"
        done = [last_file]

        def reader(out=p.stdout, done=done):
            for line in out:
                parts = line.split()
                if (
                    line.endswith("\n") and len(parts) == 2 and parts[0] == "SAVED"
                ):  # not a line cut by the kill
                    done[0] = int(parts[1])

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        time.sleep(rng.uniform(0.05, 0.4))
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        th.join(5)
        g = read_generation(kind, path)
        assert done[0] <= g <= done[0] + 1, f"file holds generation {g}; last completed save was {done[0]}"
        assert g >= last_file
        mid_write += g == done[0] + 1 or any(tmp_path.glob(".*.tmp"))
        saves += g - last_file
        last_file = g
        for t in tmp_path.glob(".*.tmp"):  # a temp file of the killed write: harmless, cleared for the count
            t.unlink()
    what = f"{N_PARAMS} parameters (PARAM_SET path)" if kind == "params" else "a mission of 1..300 items"
    reliability.record(
        "Nothing lost",
        f"kill -9 of a process rewriting {what} as fast as it can, {KILLS} times at random instants "
        f"(seed {seed})",
        "the file always holds the last or the next complete content, never torn, mixed or empty",
        f"{KILLS} kills, {saves} saves in all; every time one whole generation; {mid_write} kills landed "
        "inside a write (a temp file left, or the save completed after its last report)",
    )


def test_tlog_writer_loses_at_most_a_second(tmp_path, reliability):
    """kill -9 a process logging MAVLink with TlogWriter: the file reads back to within 1 s of the kill."""
    path = tmp_path / "live.tlog"
    script = """
import sys, time
from pymavlink.dialects.v20 import ardupilotmega as M
from hil.analysis.tlog import TlogWriter
w = TlogWriter(sys.argv[1])
print("READY", flush=True)
k = 0
while True:
    w.write(M.MAVLink_heartbeat_message(12, 12, 0, k, 4, 3), int(time.time() * 1e6))
    k += 1
    time.sleep(0.005)
"""
    p = subprocess.Popen([sys.executable, "-c", script, str(path)], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().startswith("READY")
    time.sleep(2.5)
    t_kill = time.time()
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n, last_t, seq = 0, 0.0, []
    while True:
        m = log.recv_match(type="HEARTBEAT")
        if m is None:
            break
        n += 1
        last_t = m._timestamp
        seq.append(m.custom_mode)
    lost_s = t_kill - last_t
    print(f"tlog: {n} records, last {lost_s:.3f} s before the kill")
    assert n > 100 and seq == list(range(n)), "records missing or out of order"
    assert lost_s <= 1.0, f"the tlog lost {lost_s:.2f} s"
    reliability.record(
        "Nothing lost",
        "kill -9 of a process writing a .tlog (hil.analysis.tlog.TlogWriter, a record every ~5 ms)",
        "the file reads back with pymavlink up to at most 1 s before the kill",
        f"{n} records in order, the last one {lost_s * 1e3:.0f} ms before the kill",
    )


def test_truth_log_survives_kill9(spawn, free_tcp_port, tmp_path, reliability):
    """kill -9 vehicle_sim while it writes a .npz truth log: its journal reads back to within 1 s."""
    from vehicle_sim.records.truth_log import journal_path, load_truth_log

    log = tmp_path / "truth.npz"
    sim = spawn(
        "-m", "vehicle_sim", "--hil", f"tcp:{free_tcp_port}", "--bus", "none", "--truth-log", str(log),
        "--status-every", "0.25", name="vehicle-sim",
    )  # fmt: skip
    sim.wait_for("READY", timeout=60)
    time.sleep(3.0)
    sim_t = None
    for line in reversed(list(sim.lines)):
        if line.startswith("status t="):
            sim_t = float(line.split()[1][2:-1])
            break
    os.killpg(sim.pid, signal.SIGKILL)
    sim.proc.wait(10)
    assert sim_t is not None and not log.exists() and journal_path(log).exists()
    data = load_truth_log(log)
    t = data["t"]
    lost = sim_t - float(t[-1])
    print(f"truth journal: {len(t)} rows to t={t[-1]:.3f} s; last status t={sim_t:.3f} s")
    assert len(t) > 100 and bool(np.all(np.diff(t) > 0)) and np.all(np.isfinite(data["eta"]))
    assert lost <= 1.0, f"the truth log lost {lost:.2f} s before the last status line"
    reliability.record(
        "Nothing lost",
        "kill -9 of vehicle_sim writing a .npz truth log (250 rows/s)",
        "the rows up to at most 1 s before the kill are on disk and readable (journal <log>.part)",
        f"{len(t)} rows read back, the last at t={t[-1]:.2f} s, {max(lost, 0.0) * 1e3:.0f} ms before the "
        "last status line printed before the kill",
    )


class RawCommandWatch(threading.Thread):
    """Every esc.RawCommand on a CAN bus with its arrival time, source node and normalised commands."""

    def __init__(self, bus: str) -> None:
        super().__init__(daemon=True)
        from bridge.dronecan.port import RAW_COMMAND, DroneCanPort

        self.port = DroneCanPort(bus, node_id=None, name="test.watch")
        self.seen: list[tuple[float, int, list[float]]] = []
        self.port.subscribe(RAW_COMMAND, self._on)
        self.stop = threading.Event()

    def _on(self, tr, now: float) -> None:
        self.seen.append((time.monotonic(), int(tr.source_node_id), [c / 8191 for c in tr.payload.cmd]))

    def run(self) -> None:
        while not self.stop.is_set():
            self.port.bus.wait(0.02)
            self.port.poll(time.monotonic())
        self.port.close()

    def since(self, t0: float) -> list[list[float]]:
        return [c for t, _src, c in list(self.seen) if t >= t0]


def test_autopilot_restart_mid_mission_comes_back_disarmed(
    tmp_path, free_tcp_port, free_udp_ports, mcast_bus, reliability
):
    """Real sim + autopilot + pymavlink GCS: arm, start a mission, kill -9 the autopilot while the thrusters
    run, restart it: it comes back disarmed (no SAFETY_ARMED), commands zero thrust, keeps the mission, and
    its stats file (rewritten every second) survived the kill."""
    cfg, gcs_port, stats = gcs_stats_config(
        tmp_path, free_tcp_port, free_udp_ports(2), mcast_bus, status_every=0.5
    )
    watch = RawCommandWatch(mcast_bus)
    watch.start()
    stack = Stack(cfg)
    gcs = None
    try:
        stack.start()
        gcs = ProbeGcs(gcs_port)
        gcs.heartbeat(15)
        bit = M.MAV_SYS_STATUS_PREARM_CHECK
        gcs.wait("SYS_STATUS", 20, cond=lambda m: m.onboard_control_sensors_health & bit)
        wps = [(6.0, 0.0, 1.0), (6.0, 6.0, 1.5), (0.0, 6.0, 1.0)]

        def send(seq: int) -> None:
            n, e, d = wps[seq]
            lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)
            gcs.mav.mission_item_int_send(
                1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                0.0, 0.5, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7), -d, M.MAV_MISSION_TYPE_MISSION,
            )  # fmt: skip

        assert gcs.upload_with(len(wps), send) == M.MAV_MISSION_ACCEPTED
        uploaded = [(m.x, m.y, m.z) for m in gcs.download_items()]
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_MISSION_START, 0.0, 0.0) == M.MAV_RESULT_ACCEPTED
        gcs.heartbeat(5)
        t_go = time.monotonic()
        deadline = t_go + 20
        while time.monotonic() < deadline and not any(
            max(abs(x) for x in c) > 0.05 for c in watch.since(t_go)
        ):
            time.sleep(0.1)
        moving = [c for c in watch.since(t_go) if max(abs(x) for x in c) > 0.05]
        assert moving, "the thrusters never got a non-zero command during the mission"
        time.sleep(1.5)
        armed_hb = gcs.latest("HEARTBEAT", 0.5)
        assert armed_hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "not armed mid-mission"
        alive_s = read_stats(stats)["wall_s"]
        os.killpg(stack.autopilot.pid, signal.SIGKILL)
        stack.autopilot.proc.wait(10)
        kept = read_stats(stats)  # what the killed autopilot left: whole JSON, at most ~1 s old
        t_restart = time.monotonic()
        stack.start_autopilot()
        t_up = time.monotonic()
        gcs.close()
        gcs = ProbeGcs(gcs_port)
        hbs = []
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            hbs.append(gcs.heartbeat(5))
        after = watch.since(t_up)
        downloaded = [(m.x, m.y, m.z) for m in gcs.download_items()]
        cur = gcs.latest("MISSION_CURRENT", 1.0)
    finally:
        if gcs is not None:
            gcs.close()
        stack.stop()
        watch.stop.set()
        watch.join(5)
    armed_after = [h for h in hbs if h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED]
    nonzero = [c for c in after if any(abs(x) > 1e-9 for x in c)]
    print(
        f"moving commands {len(moving)}, after restart {len(after)} commands ({len(nonzero)} non-zero), "
        f"{len(hbs)} heartbeats ({len(armed_after)} armed); stats kept {kept['wall_s']:.2f} s of "
        f"{alive_s:.2f}+"
    )
    assert not armed_after, "the restarted autopilot reported SAFETY_ARMED"
    assert len(after) > 50, "the restarted autopilot sent no RawCommands"
    assert not nonzero, f"the restarted autopilot commanded thrust: {nonzero[:3]}"
    assert downloaded == uploaded, "the mission did not survive the restart"
    assert cur.mission_state != 3, "the mission resumed by itself (MISSION_STATE_ACTIVE)"
    assert kept["wall_s"] >= alive_s - 1.5 and kept["armed"] is True
    reliability.record(
        "Nothing lost",
        "kill -9 of the autopilot mid-mission (armed, thrusters running), then a restart",
        "comes back disarmed (no SAFETY_ARMED), zero thrust, mission kept but not resumed; stats file whole",
        f"{len(hbs)} heartbeats in 4 s after the restart, none armed; {len(after)} RawCommands all zero "
        f"(before the kill {len(moving)} non-zero); mission of {len(downloaded)} items downloaded intact, "
        f"state {cur.mission_state} (not active); stats file whole, {alive_s - kept['wall_s']:.2f} s behind; "
        f"restart took {t_up - t_restart:.1f} s",
    )
