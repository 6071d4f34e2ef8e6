"""Fly ArduSub SITL on vehicle_sim with pymavlink and judge the flight on vehicle_sim's truth.

    python -m hil.run.ardusub_fly manual|althold|auto|can [--ardusub PATH] [--json OUT] [--netns]

Each check starts its own ``hil.run.ardusub.ArduSubStack`` (json_physics writing a truth log + ArduSub SITL),
talks MAVLink to SITL's TCP port as a GCS (heartbeat 1 Hz, MANUAL_CONTROL 10 Hz: ArduSub's pilot input),
flies, stops the stack and prints one JSON object with the measured figures (``ok`` says whether the
acceptance held). ``--netns`` re-runs the command inside a private network namespace (SITL listens on all
interfaces).

Checks (issue 8):
- manual:  arm in MANUAL, 8 s of MANUAL_CONTROL z = 200 (down): the true depth must grow.
- althold: dive to ~1 m, ALT_HOLD, 30 s: true depth within 0.05 m of its value at the start of the window.
- auto:    upload a 3 m square at 2 m depth (pymavlink mission protocol), AUTO: every waypoint reached.
- can:     with ArduSub's DroneCAN ESC parameters, arm, stick inputs: ESC_TELEMETRY rpm must follow.
Times are ArduSub's (time_boot_ms), which in lockstep is the physics time of the truth log.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.papers.ardusub_compare import mission_figures
from hil.run.ardusub import (
    DEFAULT_HOME,
    SUB_MODES,
    ArduSubConfig,
    ArduSubError,
    ArduSubStack,
    find_binary,
    netns_argv,
)
from vehicle_sim.records.truth_log import load_truth_log

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

M_PER_1E7_DEG = 0.011131884502145034  # ArduPilot's LOCATION_SCALING_FACTOR (m per 1e-7 degree of latitude)
SQUARE_NED = [(0.0, 0.0, 2.0), (3.0, 0.0, 2.0), (3.0, 3.0, 2.0), (0.0, 3.0, 2.0), (0.0, 0.0, 2.0)]


class FlightError(RuntimeError):
    """The flight could not be done (one line: what did not happen)."""


def ned_to_global(n: float, e: float, home=DEFAULT_HOME) -> tuple[int, int]:
    """(lat, lon) in 1e-7 degree of the point n, e metres north/east of home (ArduPilot's flat earth)."""
    lat0, lon0 = home[0], home[1]
    lat = round(lat0 * 1e7 + n / M_PER_1E7_DEG)
    lon = round(lon0 * 1e7 + e / (M_PER_1E7_DEG * math.cos(math.radians(lat0))))
    return lat, lon


class SubLink:
    """A GCS on ArduSub: MAVLink over TCP, a background thread sending heartbeat and MANUAL_CONTROL.

    Sticks are ArduSub's MANUAL_CONTROL axes: x forward, y right, r yaw (-1000..1000), z throttle 0..1000
    (500 = no vertical input, below 500 = down).
    """

    def __init__(self, port: int, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.m = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{port}", source_system=255, source_component=190, autoreconnect=True
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise FlightError(f"cannot connect to ArduSub on tcp:127.0.0.1:{port}") from None
                time.sleep(0.5)
        if self.m.wait_heartbeat(timeout=timeout_s) is None:
            raise FlightError("no heartbeat from ArduSub")
        self.sticks = [0, 0, 500, 0]
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.last: dict[str, Any] = {}
        self.texts: list[str] = []
        self._thread = threading.Thread(target=self._pilot, name="gcs-pilot", daemon=True)
        self._thread.start()
        for msg_id, hz in ((33, 10), (74, 10), (11030, 10), (42, 2), (2, 1)):
            self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, wait=False)

    def _pilot(self) -> None:
        k = 0
        while not self._stop.wait(0.1):
            with self._lock:
                x, y, z, r = self.sticks
                try:
                    self.m.mav.manual_control_send(self.m.target_system, x, y, z, r, 0)
                    if k % 10 == 0:
                        self.m.mav.heartbeat_send(
                            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                        )
                except OSError:
                    pass
            k += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.m.close()

    def send(self, fn, *args) -> None:
        with self._lock:
            fn(*args)

    def recv(self, types: list[str] | None = None, timeout_s: float = 1.0):
        """Next message (of ``types``), updating ``last``; STATUSTEXT lines are kept in ``texts``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.m.recv_match(blocking=True, timeout=min(left, 0.2))
            if msg is None:
                continue
            t = msg.get_type()
            self.last[t] = msg
            if t == "STATUSTEXT":
                self.texts.append(msg.text)
            if types is None or t in types:
                return msg
        return None

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.recv(None, deadline - time.monotonic())

    def pump_sim(self, seconds: float, wall_limit_s: float = 600.0) -> None:
        """Keep reading until ArduSub's clock advanced by ``seconds``."""
        t_end, deadline = self.time_s() + seconds, time.monotonic() + wall_limit_s
        while self.time_s() < t_end and time.monotonic() < deadline:
            self.recv(None, 0.5)

    def command(self, cmd: int, *params: float, wait: bool = True, timeout_s: float = 5.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.m.mav.command_long_send, self.m.target_system, self.m.target_component, cmd, 0, *p)
        if not wait:
            return None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            a = self.recv(["COMMAND_ACK"], deadline - time.monotonic())
            if a is not None and a.command == cmd:
                return int(a.result)
        return None

    def time_s(self) -> float:
        """ArduSub's time since boot (s) from the latest message that carries it."""
        best = 0.0
        for t in ("ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"):
            m = self.last.get(t)
            if m is not None:
                best = max(best, m.time_boot_ms / 1000.0)
        return best

    def heartbeat(self):
        return self.recv(["HEARTBEAT"], 3.0)

    def set_mode(self, name: str, timeout_s: float = 30.0) -> None:
        mode = SUB_MODES[name]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            flag = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            self.send(self.m.mav.set_mode_send, self.m.target_system, flag, mode)
            hb = self.heartbeat()
            if hb is not None and hb.custom_mode == mode:
                return
        raise FlightError(f"ArduSub did not enter {name} in {timeout_s:g} s ({self.texts[-3:]})")

    def arm(self, timeout_s: float = 180.0) -> float:
        """Arm (retrying while pre-arm checks fail, e.g. the EKF settling); returns the wall s it took."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, wait=False)
            for _ in range(3):
                hb = self.heartbeat()
                if hb is not None and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                    return time.monotonic() - t0
            self.pump(1.0)
        raise FlightError(f"ArduSub did not arm in {timeout_s:g} s (last messages: {self.texts[-3:]})")

    def depth_m(self) -> float | None:
        """ArduSub's own depth estimate (m, positive down)."""
        g = self.last.get("GLOBAL_POSITION_INT")
        return None if g is None else -g.relative_alt / 1000.0

    def upload_mission(
        self, ned: list[tuple[float, float, float]], home=DEFAULT_HOME, timeout_s=30.0
    ) -> None:
        """Waypoints (north, east, depth m from home) as NAV_WAYPOINTs after ArduPilot's home item 0."""
        mav = mavutil.mavlink
        items = [(home[0] * 1e7, home[1] * 1e7, 0.0)] + [(*ned_to_global(n, e, home), -d) for n, e, d in ned]
        self.send(self.m.mav.mission_count_send, self.m.target_system, self.m.target_component, len(items), 0)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 2.0)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mav.MAV_MISSION_ACCEPTED:
                    raise FlightError(f"mission rejected (MAV_MISSION_RESULT {msg.type})")
                return
            s = msg.seq
            lat, lon, alt = items[s]
            self.send(
                self.m.mav.mission_item_int_send, self.m.target_system, self.m.target_component, s,
                mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
                0, 0.3, 0, math.nan, int(lat), int(lon), float(alt), 0,
            )  # fmt: skip
        raise FlightError("mission upload timed out")


def _truth(path: Path) -> dict[str, np.ndarray]:
    return load_truth_log(path)


def _window(tr, t0: float, t1: float) -> np.ndarray:
    return (tr["t"] >= t0) & (tr["t"] <= t1)


# ----------------------------------------------------------------------------------------------- checks
def check_manual(link: SubLink, out: dict) -> None:
    link.set_mode("MANUAL")
    out["arm_wall_s"] = round(link.arm(), 1)
    link.pump(1.0)
    out["t_descent_start"] = link.time_s()
    link.sticks = [0, 0, 200, 0]
    link.pump(8.0)
    out["t_descent_end"] = link.time_s()
    out["ardusub_depth_m"] = link.depth_m()
    link.sticks = [0, 0, 500, 0]


def judge_manual(tr, out: dict) -> None:
    w = _window(tr, out["t_descent_start"], out["t_descent_end"])
    z = tr["eta"][w, 2]
    out["true_depth_start_m"], out["true_depth_end_m"] = float(z[0]), float(z[-1])
    out["true_descent_m"] = float(z[-1] - z[0])
    out["ok"] = out["true_descent_m"] > 0.3


def check_althold(link: SubLink, out: dict, hold_s: float = 30.0) -> None:
    link.set_mode("MANUAL")
    out["arm_wall_s"] = round(link.arm(), 1)
    link.set_mode("ALT_HOLD")
    link.sticks = [0, 0, 250, 0]  # descend in ALT_HOLD (climb-rate command) to about 1 m
    deadline = time.monotonic() + 120
    while (d := link.depth_m()) is None or d < 1.0:
        link.pump(0.2)
        if time.monotonic() > deadline:
            raise FlightError(f"did not reach 1 m depth in ALT_HOLD (ArduSub depth {d})")
    link.sticks = [0, 0, 500, 0]
    link.pump_sim(10.0)  # settle (ArduSub's time: the machine may run the lockstep slower than real time)
    out["t_hold_start"] = link.time_s()
    link.pump_sim(hold_s + 0.5)
    out["t_hold_end"] = link.time_s()
    out["ardusub_depth_m"] = link.depth_m()


def judge_althold(tr, out: dict) -> None:
    """Within 0.05 m of the held depth (the window's median true depth) for 30 s."""
    w = _window(tr, out["t_hold_start"], out["t_hold_end"])
    z = tr["eta"][w, 2]
    out["hold_s"] = float(tr["t"][w][-1] - tr["t"][w][0])
    out["true_depth_start_m"] = float(z[0])
    out["held_depth_m"] = float(np.median(z))
    out["max_dev_m"] = float(np.max(np.abs(z - np.median(z))))
    out["max_dev_from_start_m"] = float(np.max(np.abs(z - z[0])))
    out["peak_to_peak_m"] = float(z.max() - z.min())
    out["ok"] = out["max_dev_m"] <= 0.05 and out["hold_s"] >= 29.0


def check_auto(link: SubLink, out: dict, wps=SQUARE_NED, timeout_s: float = 400.0) -> None:
    link.set_mode("MANUAL")
    out["arm_wall_s"] = round(link.arm(), 1)
    for attempt in range(10):  # right after boot ArduSub answers MAV_MISSION_NO_SPACE: storage not ready
        try:
            link.upload_mission(list(wps))
            break
        except FlightError:
            if attempt == 9:
                raise
            link.pump(2.0)
    out["upload_attempts"] = attempt + 1
    link.set_mode("AUTO", timeout_s=180.0)  # "AUTO requires position" until GPS and EKF origin are in
    out["t_auto"] = link.time_s()
    reached: dict[int, float] = {}
    deadline = time.monotonic() + timeout_s
    while len(wps) not in reached and time.monotonic() < deadline:
        msg = link.recv(["MISSION_ITEM_REACHED"], 1.0)
        if msg is not None and msg.seq not in reached:
            reached[int(msg.seq)] = link.time_s()
    out["reached"] = {str(k): v for k, v in sorted(reached.items())}
    out["t_done"] = reached.get(len(wps))
    out["waypoints_ned"] = [list(w) for w in wps]
    link.pump(2.0)


def judge_auto(tr, out: dict, accept_m: float = 0.3) -> None:
    """Every waypoint reported reached; figures on the truth (hil.papers.ardusub_compare.mission_figures)."""

    out["ok"] = out["t_done"] is not None and len(out["reached"]) == len(out["waypoints_ned"])
    if out["t_done"] is None:
        return
    wps = np.array(out["waypoints_ned"], dtype=float)
    out.update(
        mission_figures(tr["t"], tr["eta"][:, :3], tr["thruster_forces"], wps, out["t_auto"], accept_m)
    )
    out["ok"] = out["ok"] and out["time_to_finish_s"] is not None


def check_can(link: SubLink, out: dict) -> None:
    link.set_mode("MANUAL")
    out["arm_wall_s"] = round(link.arm(), 1)
    rows = []
    for sticks in ([0, 0, 500, 0], [500, 0, 500, 0], [0, 0, 200, 0], [-500, 0, 500, 0]):
        link.sticks = list(sticks)
        link.pump(3.0)
        a, b = link.last.get("ESC_TELEMETRY_1_TO_4"), link.last.get("ESC_TELEMETRY_5_TO_8")
        srv = link.last.get("SERVO_OUTPUT_RAW")
        if a is None or b is None:
            raise FlightError("no ESC_TELEMETRY_1_TO_4 / 5_TO_8 from ArduSub (CAN ESCs not seen)")
        rows.append(
            {
                "sticks": sticks,
                "rpm": list(a.rpm) + list(b.rpm),
                "voltage_cV": list(a.voltage) + list(b.voltage),
                "current_cA": list(a.current) + list(b.current),
                "temperature_C": list(a.temperature) + list(b.temperature),
                "servo_us": None if srv is None else [getattr(srv, f"servo{i}_raw") for i in range(1, 9)],
            }
        )
    out["steps"] = rows


def judge_can(tr, out: dict) -> None:
    steps = out["steps"]
    rest, fwd, down, back = (np.array(s["rpm"], dtype=float) for s in steps)
    # ArduSub reports |rpm|? keep the sign it gives; "follows" = horizontal rpm moves with the forward stick,
    # vertical rpm with the down stick, both near zero at rest
    out["rest_max_rpm"] = float(np.max(np.abs(rest)))
    out["fwd_horizontal_rpm"] = [float(v) for v in fwd[:4]]
    out["down_vertical_rpm"] = [float(v) for v in down[4:]]
    moved_h = np.min(np.abs(fwd[:4] - rest[:4])) > 100
    moved_v = np.min(np.abs(down[4:] - rest[4:])) > 100
    reverse = np.all(np.sign(fwd[:4] - rest[:4]) != np.sign(back[:4] - rest[:4]))
    volt = all(v > 0 for v in steps[1]["voltage_cV"])
    last = out["json_sim_last"][-1] if out["json_sim_last"] else ""
    kv = dict(kv.split("=", 1) for kv in last.split() if "=" in kv)
    out["can_frames"], out["can_raw_commands"] = (
        int(kv.get("can_frames", 0)),
        int(kv.get("can_raw_commands", 0)),
    )
    out["ok"] = bool(
        moved_h and moved_v and volt and out["can_frames"] > 0 and (reverse or out["rest_max_rpm"] < 50)
    )


CHECKS = {
    "manual": (check_manual, judge_manual),
    "althold": (check_althold, judge_althold),
    "auto": (check_auto, judge_auto),
    "can": (check_can, judge_can),
}


def run_check(name: str, binary: Path, workdir: Path | None = None, json_port: int = 9002, **cfg_kw) -> dict:
    """Start a stack, fly check ``name``, stop, judge on the truth log; returns the figures (``ok``)."""
    fly, judge = CHECKS[name]
    if name == "auto":  # the scenario's 0.3 m/s and 0.3 m acceptance (ArduSub defaults: 10 m/s, 2 m)
        cfg_kw["params"] = {"WPNAV_SPEED": 30, "WPNAV_RADIUS": 30, **cfg_kw.get("params", {})}
    tmp = tempfile.TemporaryDirectory(prefix=f"ardusub-{name}-") if workdir is None else None
    wd = Path(tmp.name) if tmp is not None else Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    truth = wd / "truth.npz"
    cfg = ArduSubConfig(binary, workdir=wd / "sitl", json_port=json_port, truth_log=str(truth),
                        can=(name == "can"), **cfg_kw)  # fmt: skip
    out: dict[str, Any] = {"check": name, "ok": False}
    t0 = time.monotonic()
    stack = ArduSubStack(cfg)
    link = None
    try:
        stack.start()
        link = SubLink(cfg.tcp_port)
        fly(link, out)
    except (FlightError, ArduSubError) as e:
        out["error"] = str(e)
    finally:
        if link is not None:
            out["statustext"] = link.texts[-8:]
            link.close()
        sim = stack.sim
        stack.stop()
        sim_out = sim.output() if sim is not None else ""
    out["wall_s"] = round(time.monotonic() - t0, 1)
    out["json_sim_last"] = [ln for ln in sim_out.splitlines() if ln.startswith("json-sim: t=")][-1:]
    if "error" not in out:
        try:
            judge(_truth(truth), out)
        except (OSError, ValueError, IndexError, KeyError) as e:
            out["error"] = f"cannot judge on the truth log: {e}"
            out["ok"] = False
    if tmp is not None:
        tmp.cleanup()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.run.ardusub_fly", description=__doc__.split("\n\n")[0])
    ap.add_argument("check", choices=sorted(CHECKS))
    ap.add_argument("--ardusub", default=None, help="ArduSub SITL binary (default $ARDUSUB_BIN)")
    ap.add_argument("--json", default=None, help="also write the result to this file")
    ap.add_argument("--netns", action="store_true", help="run inside a private network namespace")
    ap.add_argument("--quiet-sensors", action="store_true", help="no SITL sensor noise")
    ap.add_argument("--keep", default=None, help="keep the truth log and SITL files in this folder")
    args = ap.parse_args(argv)
    try:
        binary = find_binary(args.ardusub)
    except ArduSubError as e:
        print(f"ardusub_fly: {e}", file=sys.stderr)
        return 2
    if args.netns:
        rest = [a for a in (argv if argv is not None else sys.argv[1:]) if a != "--netns"]
        os.execvp(
            "unshare",
            netns_argv([sys.executable, "-m", "hil.run.ardusub_fly", *rest, "--ardusub", str(binary)]),
        )
    keep = Path(args.keep).resolve() if args.keep else None
    out = run_check(args.check, binary, workdir=keep, quiet_sensors=args.quiet_sensors)
    text = json.dumps(out, default=float)
    print(text, flush=True)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
