"""PX4's UUV controllers against ours on the same physics: station keeping at 2 m depth.

    python -m hil.papers.px4_compare [--px4 PATH] [--controllers pid,...] [--hold-s 60] [--out docs/px4.md]

The task is station keeping, not the square mission of docs/ardusub-results.md: PX4's UUV (airframe 1022)
does not fly missions (MISSION mode holds where it is: uuv_pos_control follows trajectory_setpoint6dof, which
nothing publishes in AUTO or from MAVLink offboard; docs/px4.md), so what both can do on the same vehicle
is hold a pose. PX4: SITL on vehicle_sim (hil.run.px4, lockstep capped at 4x), armed in MANUAL, dived with
the heave stick to 2 m (its own estimate), then POSCTL with centred sticks, which holds the pose PX4 had
on entering it. Ours: the bluerov2-square scenario in-process (hil.run.inprocess.run_inprocess, lockstep)
with vehicle bluerov2-heavy-px4 (the same physics as PX4's run), started at PX4's true pose and body
velocity on entering POSCTL and given that point as its one waypoint, held for the rest of the run.

Both are judged on vehicle_sim's truth with the same code over ``hold_s`` from the start of the hold:
position error = distance to the hold point (RMSE, worst), depth error RMSE, worst heading change, thrust
used = integral of the sum of |thruster force| (N s). With ``--out`` the table replaces the block between
BEGIN_MARK and END_MARK in that file.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.control.registry import available_controllers
from hil.papers.reproductions import variant
from hil.run.inprocess import run_inprocess
from hil.run.px4 import Px4Config, Px4Error, Px4Stack, choose_instance, find_binary
from hil.run.px4_fly import Px4Link
from hil.scenarios.model import load_scenario
from vehicle_sim.records.truth_log import load_truth_log

SCENARIO = "bluerov2-square"
VEHICLE = "bluerov2-heavy-px4"
DEPTH_M = 2.0
SPEED = 4.0  # lockstep cap (sim s per wall s): the GCS's sticks are on the wall clock
BEGIN_MARK = "<!-- px4_compare: begin (generated, do not edit) -->"
END_MARK = "<!-- px4_compare: end -->"


def hold_figures(t, eta, forces, t0: float, hold_s: float, point: np.ndarray, psi0: float) -> dict[str, Any]:
    """RMSE / worst distance to ``point`` (m), depth RMSE (m), worst heading change (rad) and thrust used
    (N s) over [t0, t0 + hold_s]."""
    t, eta, forces = (np.asarray(a, dtype=float) for a in (t, eta, forces))
    w = (t >= t0) & (t <= t0 + hold_s)
    e = np.linalg.norm(eta[w, :3] - point, axis=1)
    dz = eta[w, 2] - point[2]
    dpsi = (eta[w, 5] - psi0 + np.pi) % (2 * np.pi) - np.pi
    tw = t[w]
    impulse = float(np.sum(np.abs(forces[w]).sum(axis=1)[:-1] * np.diff(tw)))
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "worst_m": float(np.max(e)),
        "depth_rmse_m": float(np.sqrt(np.mean(dz**2))),
        "worst_yaw_rad": float(np.max(np.abs(dpsi))),
        "thrust_n_s": impulse,
        "held_s": float(tw[-1] - tw[0]) if tw.size else 0.0,
    }


def run_px4(binary: Path, hold_s: float, keep: Path) -> dict[str, Any]:
    """PX4 holds station (module doc); returns its figures, the hold point and the true pose at the start."""
    keep.mkdir(parents=True, exist_ok=True)
    truth = keep / "px4-truth.csv"
    if truth.exists():
        truth.unlink()
    cfg = Px4Config(binary, instance=choose_instance(), speed_factor=SPEED, truth_log=str(truth))
    cfg.workdir = Path(tempfile.mkdtemp(prefix="px4-compare-", dir=keep))
    stack = Px4Stack(cfg).start()
    try:
        link = Px4Link(cfg.api)
        stick = {"v": (0, 0, 500, 0)}

        def tick() -> None:
            link.heartbeat()
            link.sticks(*stick["v"])

        link.sim_time_after(2.0, tick)
        link.set_mode("MANUAL", tick=tick)
        stick["v"] = (0, 0, 0, 0)  # throttle low to arm
        link.arm(tick=tick)
        stick["v"] = (0, 0, 250, 0)  # heave down (throttle -0.5)

        def deep() -> bool:
            lp = link.last.get("LOCAL_POSITION_NED")
            return lp is not None and lp.z >= DEPTH_M

        link.wait(deep, 300.0, f"dive to {DEPTH_M} m", tick)
        stick["v"] = (0, 0, 500, 0)
        link.set_mode("POSCTL", tick=tick)
        t0 = link.t_px4
        link.sim_time_after(hold_s + 1.0, tick)
    finally:
        stack.stop()
    tr = load_truth_log(truth)
    i0 = int(np.searchsorted(tr["t"], t0))
    start = tr["eta"][i0].copy()
    out = hold_figures(tr["t"], tr["eta"], tr["thruster_forces"], t0, hold_s, start[:3], start[5])
    out.update({"t0": t0, "start_eta": start.tolist(), "start_nu": tr["nu"][i0].tolist()})
    return out


def run_ours(
    controllers: list[str], start_eta: np.ndarray, start_nu: np.ndarray, hold_s: float
) -> list[dict[str, Any]]:
    sc = load_scenario(SCENARIO)
    rows = []
    for name in controllers:
        row: dict[str, Any] = {"who": f"ours: {name}"}
        try:
            v = variant(sc, controller=name, duration_s=hold_s)
        except ValueError as e:
            row["skipped"] = str(e).splitlines()[0]
            rows.append(row)
            continue
        v.vehicle = VEHICLE
        v.eta0 = np.array(start_eta, dtype=float)
        v.nu0 = np.array(start_nu, dtype=float)  # PX4's vehicle still moves from the dive: so does ours
        v.mission.waypoints = np.array([start_eta[:3]], dtype=float)
        v.mission.hold_s = math.inf
        r = run_inprocess(v, progress=False)
        a = r.arrays
        row.update(hold_figures(a["t"], a["eta"], a["forces"], 0.0, hold_s, start_eta[:3], start_eta[5]))
        rows.append(row)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    out = [
        "| held by | RMSE (m) | worst (m) | depth RMSE (m) | worst heading change (deg) "
        "| thrust used (N s) |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        if "skipped" in r:
            out.append(f"| {r['who']} | skipped: {r['skipped']} | | | | |")
            continue
        out.append(
            f"| {r['who']} | {f(r['rmse_m'], '.3f')} | {f(r['worst_m'], '.3f')} | "
            f"{f(r['depth_rmse_m'], '.3f')} | {f(math.degrees(r['worst_yaw_rad']), '.1f')} | "
            f"{f(r['thrust_n_s'], '.0f')} |"
        )
    return "\n".join(out)


def write_block(path: Path, text: str) -> None:
    """Replace the generated block of ``path`` (BEGIN_MARK .. END_MARK) with ``text``, or append it."""
    doc = path.read_text() if path.exists() else ""
    block = f"{BEGIN_MARK}\n{text}\n{END_MARK}"
    if BEGIN_MARK in doc and END_MARK in doc:
        head, rest = doc.split(BEGIN_MARK, 1)
        doc = head + block + rest.split(END_MARK, 1)[1]
    else:
        doc = doc.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(doc)


def main(argv: list[str] | None = None) -> int:
    doc = __doc__.split("\n\n")[0]
    ap = argparse.ArgumentParser(prog="python -m hil.papers.px4_compare", description=doc)
    ap.add_argument("--px4", default=None, help="PX4 SITL binary (default $PX4_BIN)")
    ap.add_argument("--controllers", default="all", help="our controllers, comma separated (default all)")
    ap.add_argument("--hold-s", type=float, default=60.0, help="sim s of station keeping (default 60)")
    ap.add_argument("--out", default=None, help="markdown file whose generated block gets the table")
    ap.add_argument("--keep", default="runs/px4-compare", help="folder for PX4's truth log and files")
    args = ap.parse_args(argv)
    try:
        binary = find_binary(args.px4)
    except Px4Error as e:
        print(f"px4_compare: {e}", file=sys.stderr)
        return 2
    names = available_controllers() if args.controllers == "all" else args.controllers.split(",")
    keep = Path(args.keep).resolve()
    try:
        p = run_px4(binary, args.hold_s, keep)
    except (Px4Error, RuntimeError) as e:
        print(f"px4_compare: PX4 did not hold station: {e}", file=sys.stderr)
        return 1
    start = np.array(p["start_eta"])
    row = {"who": "PX4 (SITL, airframe 1022, EKF2 + uuv_pos_control POSCTL)", **p}
    rows = [row, *run_ours(names, start, np.array(p["start_nu"]), args.hold_s)]
    text = (
        f"Task: hold station for {args.hold_s:g} s at PX4's pose on entering POSCTL (depth {start[2]:.2f} m, "
        f"heading {math.degrees(start[5]):.1f} deg), vehicle {VEHICLE}, physics vehicle_sim (same for all "
        f"rows); load {os.getloadavg()[0]:.1f}. Regenerate: `python -m hil.papers.px4_compare --out "
        "docs/px4.md` (definitions: its docstring).\n\n" + table(rows)
    )
    print(text)
    if args.out:
        write_block(Path(args.out), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
