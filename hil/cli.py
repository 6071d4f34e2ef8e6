"""The `hil` command: one entry point for the operator.

Subcommands import their modules lazily so `hil --help` is instant and a missing optional part gives one
clear line instead of a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hil.errors import UserError

# name -> (module, help). Each module has main(argv: list[str]) -> int.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("vehicle_sim.cli", "run the simulated vehicle alone (same options as `vehicle-sim`)"),
    "autopilot": ("autopilot.cli", "run the autopilot alone (same options as `hil-autopilot`)"),
    "up": ("hil.commands.up", "start vehicle_sim and the autopilot, supervised, and show a live status line"),
    "demo": ("hil.commands.demo", "start the stack and fly the built-in mission through MAVSDK"),
    "mission": (
        "hil.commands.mission",
        "upload and fly a QGroundControl .plan or WPL mission file through MAVSDK",
    ),
    "scenario": (
        "hil.commands.scenario",
        "run a scenario file (lockstep, deterministic) and write a run folder",
    ),
    "report": ("hil.analysis.report", "regenerate the report of a run folder"),
    "compare": ("hil.commands.compare", "run several controllers on one scenario and compare them"),
    "sweep": ("hil.commands.sweep", "run a Monte Carlo sweep of a scenario (local processes or Ray)"),
    "tune": ("hil.commands.tune", "tune a controller's gains with Optuna over sampled scenarios"),
    "bench": ("hil.commands.bench", "run the benchmarks and print a table"),
    "doctor": ("hil.commands.doctor", "check this machine: dependencies, ports, CAN buses"),
    "fault": ("hil.commands.fault", "inject or clear a fault in a running simulator (its control port)"),
    "vcan-vm": ("hil.devtools.vcan_vm", "run a command inside a throw-away QEMU VM that has a real vcan0"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="hil", description="hil-stack: hardware-in-the-loop for uncrewed vehicles"
    )
    parser.add_argument("command", nargs="?", choices=sorted(SUBCOMMANDS), help="what to do")
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        print("\ncommands:")
        for name, (_, text) in SUBCOMMANDS.items():
            print(f"  {name:10s} {text}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"hil: unknown command {name!r}; known: {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    module_name = SUBCOMMANDS[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        print(
            f"hil {name}: not available in this build ({exc.name} missing); reinstall with ./run",
            file=sys.stderr,
        )
        return 2
    try:
        return int(module.main(rest) or 0)
    except UserError as exc:
        print(f"hil {name}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
