"""Helpers for the `hil` command tests: the process tree of a PID (from /proc) and liveness."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# the installed console script (`python -m hil.cli` would import hil.cli twice: its UserError would not match)
HIL = str(Path(sys.executable).parent / "hil")


def children_of(pid: int) -> list[int]:
    """Direct children of `pid` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(d.name))
    return out


def descendants(pid: int) -> list[int]:
    todo, seen = [pid], []
    while todo:
        for c in children_of(todo.pop()):
            if c not in seen:
                seen.append(c)
                todo.append(c)
    return seen


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def gone(pid: int) -> bool:
    """True when `pid` no longer exists (or is a zombie nobody will reap: counted as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False
