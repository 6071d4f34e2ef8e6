"""The same BlueROV2 Heavy mission flown by ArduSub's controllers and by ours, on the same physics.

    python -m hil.papers.ardusub_compare [--ardusub PATH] [--controllers pid,...] [--out
    docs/ardusub-results.md]

ArduSub: SITL on vehicle_sim's JSON face (hil.run.ardusub_fly ``auto``: the 3 m square of
hil/scenarios/bluerov2-square.toml at 2 m depth, uploaded with pymavlink, WPNAV_SPEED 30 cm/s,
WPNAV_RADIUS 30 cm), run in a private network namespace when possible. Ours: the scenario in-process
(hil.run.inprocess.run_inprocess, lockstep) for each controller that supports the vehicle, started at the
depth ArduSub's vehicle had when AUTO began (it sinks while SITL's GPS and EKF origin settle, ~65 s).

Both are judged on vehicle_sim's truth with the same code: tracking error = distance to the planned
polyline (hil.analysis.track), from the closest approach to waypoint 1 to reaching the last; time to finish =
mission start to being within the acceptance radius (0.3 m) of every waypoint in turn; thrust used =
integral of the sum of |thruster force| (N s) over that time. The forces are the plant's (vehicle_sim's
thruster states after its T200 curve and motor lag, the same model for ArduSub's PWM and our commands),
sampled every 20 ms on both sides; ArduSub's interval starts when it enters AUTO, ours when the mission
starts.

Where the thrust goes (the second table, same interval): the horizontal (t1-t4) and vertical (t5-t8)
thrusters' shares; jitter = the share of the thrust above 0.5 Hz (1 - the impulse of the forces low-passed by
a zero-phase 2nd-order Butterworth at 0.5 Hz over the impulse of the forces: noise-driven commands); thrust
per metre of the truth's path, against the floor of cruising nose first at the mean speed
(autopilot.guidance.limits.cruise_thrust: the drag through the allocator's forces, the vertical thrusters
holding the pitch moment of the horizontal ones 8.5 cm below the centre).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt

from autopilot.control.registry import available_controllers
from autopilot.guidance.limits import cruise_thrust
from autopilot.guidance.mission import HEADING_MODES, HEADING_THRUST
from hil.analysis.track import track_metrics
from hil.papers.reproductions import variant
from hil.run.ardusub import ArduSubError, find_binary, netns_argv, netns_available
from hil.run.inprocess import run_inprocess
from hil.scenarios.model import load_scenario
from vehicle_sim.records.truth_log import load_truth_log
from vehicles.model import load_vehicle

ACCEPT_M = 0.3
JITTER_HZ = 0.5  # the corners and ramps of a 0.2-0.3 m/s mission change the forces over >= 2 s; above: noise
ARDUSUB_RUN = "2026-12-24"  # the date of the ArduSub SITL run in docs/ardusub-results.md
NOTES = """
Reading the tables (ArduSub measured {run}, built from blitzy-public-samples/ardupilot-blitzy 2598e9d4b2):
- Same plant, thrusters and mission; different navigation: ArduSub flies on its EKF3 with SITL's GPS,
  compass, IMU and baro noise (its defaults), ours on our estimator with our sensor models (seed 0). The
  thrust is the same measure on both sides: the plant's thruster forces (the T200 curve and motor lag for
  ArduSub's PWM and our commands alike), every 20 ms, from the mission start (ArduSub: AUTO) to the finish.
- Both keep moving through the corners. Ours blend each corner inside half the acceptance radius at the
  speed the vehicle's limits allow (docs/guidance.md: 2.1 m/s^2 from the thrust and mass, ramps >= 2 /
  bandwidth), so pid's corners are flown at the full 0.3 m/s; backstepping's slower loop (0.5 rad/s: 4 s
  ramps) rounds them wider (worst 11 cm). Before, each leg was rest-to-rest with a yaw turn in place (~14 s
  per corner, 121.8 s in all).
- Where the thrust goes: the drag of the speed flown. ArduSub did not fly at its WPNAV_SPEED of 30 cm/s
  (mean 0.18 m/s, never above 0.25), ours do. Nose first, cruising costs sum |f| = 2.1 x the surge drag (the
  four 45 deg thrusters give 1.41 F_X, the verticals 0.71 F_X holding the pitch moment of the horizontal ones,
  8.5 cm below the centre): 113 N s per metre at 0.28 m/s against 82 at 0.175, the "nose-first cruise floor"
  column, and every nose-first row sits on it. Not noise (jitter above 0.5 Hz: 0.3 % of pid's thrust, the same
  thrust with the true state fed back), not the corners (cheaper per second than the cruise), not the
  allocation (the pseudo-inverse's sum |f| equals the L1-optimal one for these demands).
- WP_YAW_MODE 4 (thrust, docs/guidance.md) flies each leg 38 deg off its course, where a vectored thruster
  pair pushes nearly along the track: a third less thrust at the same speed, so at the mission's 0.3 m/s pid,
  dtac and backstepping finish before ArduSub with less thrust and RMSE <= 0.03 m. The "at 0.2 m/s" rows (the
  mission's DO_CHANGE_SPEED set to 0.2) fly nose first at about ArduSub's speed: pid, dtac and backstepping
  use less thrust than ArduSub there too (dtac since its recipe models the thrusters' lag, DT_TACT: without it
  the estimator's velocity noise through M_lo / h put 10 % of its thrust above 0.5 Hz).
- ansf and l1 control depth and pitch only: the autopilot refuses this horizontal mission (MISSION_ACK error
  and STATUSTEXT at upload, MISSION mode denied for a stored one) instead of holding at waypoint 1.
  Time to finish "-" = the last waypoint was not reached in the scenario's 150 s.
"""
SCENARIO = "bluerov2-square"


def finish_time(t: np.ndarray, pos: np.ndarray, wps: np.ndarray, accept_m: float, t0: float) -> float | None:
    """First time (s) >= t0 at which the truth has been within accept_m of every waypoint in order."""
    k, i = 0, int(np.searchsorted(t, t0))
    while k < len(wps):
        d = np.linalg.norm(pos[i:] - wps[k], axis=1)
        hit = np.flatnonzero(d <= accept_m)
        if hit.size == 0:
            return None
        i += int(hit[0])
        k += 1
    return float(t[i])


def finish_count(t: np.ndarray, pos: np.ndarray, wps: np.ndarray, accept_m: float, t0: float) -> int:
    """How many waypoints the truth reached in order (within accept_m) from t0."""
    k, i = 0, int(np.searchsorted(t, t0))
    while k < len(wps):
        hit = np.flatnonzero(np.linalg.norm(pos[i:] - wps[k], axis=1) <= accept_m)
        if hit.size == 0:
            break
        i += int(hit[0])
        k += 1
    return k


def mission_figures(t, pos, forces, wps, t0: float, accept_m: float = ACCEPT_M) -> dict[str, Any]:
    """RMSE / worst tracking error (m), time to finish (s) and thrust used (N s) from t0 (mission start)."""

    t, pos, forces, wps = (np.asarray(a, dtype=float) for a in (t, pos, forces, wps))
    tf = finish_time(t, pos, wps, accept_m, t0)
    end = tf if tf is not None else float(t[-1])
    w = (t >= t0) & (t <= end)
    impulse = float(np.sum(np.abs(forces[w]).sum(axis=1)[:-1] * np.diff(t[w])))
    # tracking from the closest approach to waypoint 1 (within 20 s of first entering its radius), so the
    # approach itself (accept_m away by definition) is not counted as a tracking error
    d1 = np.linalg.norm(pos - wps[0], axis=1)
    inside = np.flatnonzero(w & (d1 <= accept_m))
    if inside.size:
        near = inside[t[inside] <= t[inside[0]] + 20.0]
        w &= t >= t[near[np.argmin(d1[near])]]
    m = track_metrics(t[w], pos[w], wps, accept_m)
    return {
        "rmse_m": m.rms_m,
        "worst_m": m.max_m,
        "time_to_finish_s": None if tf is None else tf - t0,
        "thrust_n_s": impulse,
        "waypoints_reached": finish_count(t, pos, wps, accept_m, t0),
        **thrust_breakdown(t, pos, forces, t0, end),
    }


def thrust_breakdown(t, pos, forces, t0: float, end: float) -> dict[str, float]:
    """Where the thrust of [t0, end] goes (module docstring): horizontal / vertical thrusters (N s), jitter
    (share above JITTER_HZ), path length (m) and mean speed (m/s) of the truth."""
    w = (t >= t0) & (t <= end)
    dt = np.diff(t[w])

    def impulse(f):
        return float(np.sum(np.abs(f[w]).sum(axis=1)[:-1] * dt)) if dt.size else 0.0

    total = impulse(forces)
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    smooth = forces
    if period > 0 and t.size > 12:
        b, a = butter(2, JITTER_HZ * 2.0 * period)
        smooth = filtfilt(b, a, forces, axis=0)
    path = float(np.linalg.norm(np.diff(pos[w], axis=0), axis=1).sum()) if dt.size else 0.0
    span = float(end - t0)
    return {
        "horizontal_n_s": impulse(forces[:, :4]),
        "vertical_n_s": impulse(forces[:, 4:]),
        "jitter": 1.0 - impulse(smooth) / total if total > 0 else 0.0,
        "path_m": path,
        "mean_speed_m_s": path / span if span > 0 else 0.0,
    }


def run_ardusub(binary: str, netns: bool, keep: Path) -> dict[str, Any]:
    """hil.run.ardusub_fly auto in a subprocess (inside a network namespace when asked); its JSON + truth."""

    keep.mkdir(parents=True, exist_ok=True)
    code = (
        "import json,sys; from pathlib import Path; from hil.run.ardusub_fly import run_check; "
        f"o = run_check('auto', Path({binary!r}), workdir=Path({str(keep)!r})); "
        "print('RESULT ' + json.dumps(o, default=float))"
    )
    argv = [sys.executable, "-c", code]
    r = subprocess.run(netns_argv(argv) if netns else argv, capture_output=True, text=True, timeout=1800)
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"ArduSub run failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
    return json.loads(line[len("RESULT ") :])


def run_ours(
    controllers: list[str],
    start_eta: np.ndarray,
    speeds: tuple[float | None, ...] = (None,),
    yaw_modes: tuple[int, ...] = (),
) -> list[dict[str, Any]]:
    """One row per controller and speed (m/s; None: the mission's 0.3 m/s, else its DO_CHANGE_SPEED set to
    that), then one per heading mode (WP_YAW_MODE, at the mission's speed; the default is 0), flown in
    process from start_eta; a skip reason for a controller that does not fit or whose mission the autopilot
    refuses."""
    sc = load_scenario(SCENARIO)
    wps = np.array(sc.mission.waypoints, dtype=float)
    flights = [(sp, None) for sp in speeds] + [(None, m) for m in yaw_modes]
    rows = []
    for name in controllers:
        for speed, mode in flights:
            who = f"ours: {name}" + ("" if speed is None else f" at {speed:g} m/s")
            if mode is not None:
                who += f", WP_YAW_MODE {mode} ({HEADING_MODES[mode]})"
            row: dict[str, Any] = {"who": who}
            try:
                v = variant(sc, controller=name)
            except ValueError as e:
                row["skipped"] = str(e).splitlines()[0]
                rows.append(row)
                break
            v.eta0 = np.array(start_eta, dtype=float)
            if speed is not None:
                v.mission = dataclasses.replace(v.mission, speed_m_s=float(speed))
            setup = None if mode is None else (lambda core, m=mode: core.guidance.set_heading_mode(m))
            try:
                r = run_inprocess(v, progress=False, setup=setup)
            except RuntimeError as e:  # the autopilot refused the mission (a depth/pitch law)
                row["skipped"] = f"mission refused: {e}"
                rows.append(row)
                break
            a = r.arrays
            row.update(mission_figures(a["t"], a["eta"][:, :3], a["forces"], wps, 0.0))
            rows.append(row)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    out = [
        "| flown by | waypoints reached | RMSE (m) | worst (m) | time to finish (s) | thrust used (N s) |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        if "skipped" in r:
            out.append(f"| {r['who']} | skipped: {r['skipped']} | | | | |")
            continue
        out.append(
            f"| {r['who']} | {r['waypoints_reached']}/5 | {f(r['rmse_m'], '.3f')} | "
            f"{f(r['worst_m'], '.3f')} | {f(r['time_to_finish_s'], '.1f')} | {f(r['thrust_n_s'], '.0f')} |"
        )
    return "\n".join(out)


def breakdown_table(rows: list[dict[str, Any]], vehicle: str = "bluerov2-heavy") -> str:
    """The second table (module docstring) for the rows that flew."""
    veh = load_vehicle(vehicle)
    out = [
        "| flown by | mean speed (m/s) | horizontal thrusters (N s) | vertical thrusters (N s) | jitter > "
        f"{JITTER_HZ:g} Hz | thrust per metre (N s/m) | nose-first cruise floor at that speed (N s/m) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        if "skipped" in r or "horizontal_n_s" not in r:
            continue
        v = r["mean_speed_m_s"]
        floor = cruise_thrust(veh, 0.0, v) / v if v > 0 else math.nan
        per_m = r["thrust_n_s"] / r["path_m"] if r["path_m"] > 0 else math.nan
        out.append(
            f"| {r['who']} | {v:.3f} | {r['horizontal_n_s']:.0f} | {r['vertical_n_s']:.0f} | "
            f"{100 * r['jitter']:.1f} % | {per_m:.0f} | {floor:.0f} |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.papers.ardusub_compare", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--ardusub", default=None, help="ArduSub SITL binary (default $ARDUSUB_BIN)")
    ap.add_argument("--controllers", default="all", help="our controllers, comma separated (default all)")
    ap.add_argument(
        "--out", default=None, help="write the markdown table here (e.g. docs/ardusub-results.md)"
    )
    ap.add_argument("--keep", default="runs/ardusub-compare", help="folder for ArduSub's truth log and files")
    ap.add_argument(
        "--also-at",
        default="",
        metavar="SPEEDS",
        help="comma-separated cruise speeds (m/s) to fly ours at as well, e.g. 0.2 (ArduSub's flown speed)",
    )
    ap.add_argument(
        "--yaw-modes",
        default="",
        metavar="MODES",
        help=f"comma-separated WP_YAW_MODE values to fly ours with as well, e.g. {HEADING_THRUST} (thrust)",
    )
    ap.add_argument(
        "--reuse-ardusub",
        default=None,
        metavar="MD",
        help="no SITL run: take ArduSub's row and start depth from this earlier output (e.g. "
        "docs/ardusub-results.md) and rerun ours only",
    )
    args = ap.parse_args(argv)
    names = available_controllers() if args.controllers == "all" else args.controllers.split(",")
    try:
        speeds = (None, *(float(x) for x in args.also_at.split(",") if x.strip()))
    except ValueError:
        print(f"ardusub_compare: --also-at {args.also_at!r}: give speeds in m/s, e.g. 0.2", file=sys.stderr)
        return 2
    try:
        modes = tuple(int(x) for x in args.yaw_modes.split(",") if x.strip())
        if any(m not in HEADING_MODES for m in modes):
            raise ValueError
    except ValueError:
        print(f"ardusub_compare: --yaw-modes {args.yaw_modes!r}: give WP_YAW_MODE values, one of "
              f"{sorted(HEADING_MODES)}", file=sys.stderr)  # fmt: skip
        return 2
    if args.reuse_ardusub:
        return _reuse(Path(args.reuse_ardusub), names, args.out, speeds, modes)
    try:
        binary = find_binary(args.ardusub)
    except ArduSubError as e:
        print(f"ardusub_compare: {e}", file=sys.stderr)
        return 2
    keep = Path(args.keep).resolve()
    netns = netns_available()
    a = run_ardusub(str(binary), netns, keep)
    (keep / "ardusub-auto.json").write_text(json.dumps(a, default=float, indent=1) + "\n")
    if a.get("t_auto") is None:
        print(f"ardusub_compare: ArduSub did not fly the mission: {a.get('error')}", file=sys.stderr)
        return 1
    tr = load_truth_log(keep / "truth.npz")
    wps = np.array(a["waypoints_ned"], dtype=float)
    row = {"who": "ArduSub 4.7.0-dev (SITL, its own EKF and controllers)"}
    row.update(mission_figures(tr["t"], tr["eta"][:, :3], tr["thruster_forces"], wps, a["t_auto"]))
    i0 = int(np.searchsorted(tr["t"], a["t_auto"]))
    start = tr["eta"][min(i0, len(tr["t"]) - 1)].copy()
    rows = [row, *run_ours(names, start, speeds, modes)]
    text = (
        f"Mission: {SCENARIO} (3 m square at 2 m depth, 0.3 m/s, acceptance 0.3 m), start depth "
        f"{start[2]:.2f} m, vehicle bluerov2-heavy, physics vehicle_sim (same for all rows); "
        f"ArduSub in a network namespace: {netns}; load {os.getloadavg()[0]:.1f}.\n\n{table(rows)}\n\n"
        f"Where the thrust goes (same interval):\n\n{breakdown_table(rows)}\n"
    )
    print(text)
    _write(args.out, text, time.strftime("%Y-%m-%d"))
    return 0


def _write(out: str | None, text: str, run: str) -> None:
    """The markdown file: title, how it is made, the run's line and table, the notes (ArduSub's run date)."""
    if out:
        Path(out).write_text(
            "# ArduSub vs our controllers on the same physics\n\n"
            "Generated by `python -m hil.papers.ardusub_compare --also-at 0.2 --yaw-modes 4 --out "
            "docs/ardusub-results.md` "
            "(definitions: its docstring; `--reuse-ardusub docs/ardusub-results.md` keeps ArduSub's row "
            "where no SITL binary is at hand).\n\n" + text + NOTES.format(run=run)
        )


def _reuse(
    md: Path,
    names: list[str],
    out: str | None,
    speeds: tuple[float | None, ...] = (None,),
    modes: tuple[int, ...] = (),
) -> int:
    """Ours rerun from ArduSub's start depth, ArduSub's rows (both tables, and the run's notes) copied from
    `md`."""
    try:
        old = md.read_text()
    except OSError as e:
        print(f"ardusub_compare: cannot read {md}: {e.strerror}", file=sys.stderr)
        return 2
    kept = [ln for ln in old.splitlines() if ln.startswith("| ArduSub")]
    row = kept[0] if kept else None
    m = re.search(r"start depth ([0-9.]+) m", old)
    ns = re.search(r"network namespace: (\w+)", old)
    if row is None or m is None:
        print(f"ardusub_compare: {md} holds no ArduSub row or start depth", file=sys.stderr)
        return 2
    start = np.zeros(6)
    start[2] = float(m.group(1))
    rows = run_ours(names, start, speeds, modes)
    ours, parts = table(rows).splitlines(), breakdown_table(rows).splitlines()
    text = (
        f"Mission: {SCENARIO} (3 m square at 2 m depth, 0.3 m/s, acceptance 0.3 m), start depth "
        f"{start[2]:.2f} m, vehicle bluerov2-heavy, physics vehicle_sim (same for all rows); "
        f"ArduSub in a network namespace: {ns.group(1) if ns else '?'}; ArduSub's row kept from {md.name} "
        f"(its run of {ARDUSUB_RUN}), ours rerun {time.strftime('%Y-%m-%d')} (load "
        f"{os.getloadavg()[0]:.1f}).\n\n" + "\n".join([*ours[:2], row, *ours[2:]]) + "\n\n"
        "Where the thrust goes (same interval):\n\n" + "\n".join([*parts[:2], *kept[1:2], *parts[2:]]) + "\n"
    )
    print(text)
    _write(out, text, ARDUSUB_RUN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
