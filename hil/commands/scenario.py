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

from hil import scenarios
from hil.errors import UserError
from hil.run.scenario_run import run_scenario
from hil.scenarios.model import ScenarioError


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
    args = _parser().parse_args(argv)
    if args.action == "list":
        for name in scenarios.available():
            try:
                sc = scenarios.load(name)
            except ScenarioError as e:
                print(f"{name:24s} (broken: {e})")
                continue
            veh, ctrl, what = sc.listing()
            print(f"{name:24s} {veh:16s} {ctrl:6s} {what:18s} {sc.description}")
        return 0
    try:
        sc = scenarios.load(args.scenario)
    except ScenarioError as e:
        raise UserError(str(e)) from None
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{args.path}"
    print(run_scenario(sc, args.path, out, bus=args.bus, progress=not args.no_progress), file=sys.stdout)
    return 0
