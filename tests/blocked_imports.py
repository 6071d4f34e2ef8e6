"""Run a module or code with some top-level packages made unimportable, as if they were not installed.

    python tests/blocked_imports.py -m autopilot --help
    python tests/blocked_imports.py -c "import autopilot.cli"

HIL_BLOCKED (comma-separated, default vehicle_sim,hil,matplotlib,mavsdk,scipy) names the packages. Every
refused import prints `blocked-import: NAME by IMPORTER` on stderr (IMPORTER: the module whose code asked),
so a test can tell an import our code attempted from an optional one a library tries and survives (numba
looks for scipy).
"""

from __future__ import annotations

import importlib.abc
import os
import runpy
import sys

BLOCKED = frozenset(os.environ.get("HIL_BLOCKED", "vehicle_sim,hil,matplotlib,mavsdk,scipy").split(","))


def _importer() -> str:
    """The module whose code is importing: the first frame outside importlib and this file."""
    f = sys._getframe(2)
    while f is not None:
        name = f.f_code.co_filename
        if not (name.startswith("<frozen") or "importlib" in name or name == __file__):
            return str(f.f_globals.get("__name__", "?"))
        f = f.f_back
    return "?"


class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname.partition(".")[0] in BLOCKED:
            print(f"blocked-import: {fullname} by {_importer()}", file=sys.stderr, flush=True)
            raise ModuleNotFoundError(f"No module named {fullname!r} (blocked by the test)", name=fullname)
        return None


def main() -> None:
    if sys.path and os.path.abspath(sys.path[0]) == os.path.dirname(os.path.abspath(__file__)):
        del sys.path[0]  # this file's folder, tests/, holds test packages named like ours (tests/autopilot)
    sys.meta_path.insert(0, Refuse())
    kind, target, *rest = sys.argv[1:]
    if kind == "-m":
        sys.argv = [target, *rest]
        runpy.run_module(target, run_name="__main__", alter_sys=True)
    else:
        sys.argv = ["-c", *rest]
        exec(compile(target, "<-c>", "exec"), {"__name__": "__main__"})


if __name__ == "__main__":
    main()
