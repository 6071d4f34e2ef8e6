"""`hil scenario run NAME|FILE [--path inprocess|hil] [--out DIR]` and `hil scenario list`.

run: loads the scenario (bundled name or .toml path), runs it deterministically in lockstep (in-process by
default; `--path hil` runs the simulator and the autopilot as two processes over MAVLink + CAN), writes the
run folder (hil.analysis.report) and prints the summary line with the speed reached. Bad input: one line
(UserError).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil scenario", description="deterministic scenario runs")
    sub = ap.add_subparsers(dest="action", required=True)
    run = sub.add_parser("run", help="run a scenario and write a run folder")
    run.add_argument("scenario", help="bundled scenario name (see `hil scenario list`) or a .toml file")
    run.add_argument(
        "--path",
        choices=["inprocess", "hil"],
        default="inprocess",
        help="inprocess: one loop, no transport (default); hil: two processes, MAVLink + CAN",
    )
    run.add_argument("--out", default=None, help="run folder (default runs/<scenario>-<path>)")
    run.add_argument("--bus", default=None, help="HIL path CAN bus, e.g. mcast:N (default: a free mcast:N)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    sub.add_parser("list", help="list the bundled scenarios")
    return ap


def main(argv: list[str] | None = None) -> int:
    from hil.cli import UserError
    from hil.scenarios.model import ScenarioError, available_scenarios, load_scenario

    args = _parser().parse_args(argv)
    from hil.scenarios import delivery

    if args.action == "run" and delivery.is_delivery_scenario(args.scenario):  # the multicopter runner
        return delivery.main_run(args.scenario, args.path, Path(args.out) if args.out else None)
    if args.action == "list":
        for name in available_scenarios(delivery.KIND):
            try:
                d = delivery.load_delivery(name)
            except ScenarioError as e:
                print(f"{name:24s} (broken: {e})")
                continue
            ctrl = d.runs[0].controller if d.runs else "-"
            print(f"{name:24s} {d.vehicle:16s} {ctrl:6s} {'delivery':18s} {d.description}")
        for name in available_scenarios():
            sc = load_scenario(name)
            kind = "mission" if sc.mission is not None else f"reference ({sc.reference.type})"
            veh = Path(sc.vehicle).stem if sc.vehicle.endswith(".toml") else sc.vehicle
            print(f"{name:24s} {veh:16s} {sc.controller.name:6s} {kind:18s} {sc.description}")
        return 0
    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as e:
        raise UserError(str(e)) from None
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{args.path}"
    from hil.analysis.report import write_run
    from hil.run.inprocess import run_hil, run_inprocess

    try:
        if args.path == "inprocess":
            result = run_inprocess(sc, progress=not args.no_progress)
        else:
            result = run_hil(sc, out, bus=args.bus, progress=not args.no_progress)
    except ValueError as e:
        raise UserError(str(e)) from None
    except (RuntimeError, TimeoutError, OSError) as e:  # a process or the link failed: one line
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{args.path} run failed: {first} (process logs in {out})") from None
    write_run(result, sc, out, sc.text or None)
    from hil.analysis.metrics import compute_metrics, summary_line

    m = compute_metrics(result.arrays, result.events, sc.metrics.settle_band, sc.metrics.after_s)
    print(
        f"hil scenario: {sc.name} [{result.path}] {summary_line(m)}; "
        f"{result.sim_s:.1f} sim s in {result.wall_s:.1f} wall s = {result.speed:.0f}x real time; "
        f"run folder {out}",
        file=sys.stdout,
    )
    return 0
