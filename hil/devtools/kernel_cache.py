"""Numba's cache kept true to the kernels' sources: the project's cached kernels are cleared when the source
of any file holding a kernel changed since the last check.

numba keys a cached kernel by the stamp of its own file only. A kernel that calls a kernel of another file
(vehicle_sim.fused_tick calls the IMU's, the plant's and the HIL framer's) is compiled with that callee inside
it, so after the callee's file changes the caller still loads the old machine code from its own cache: the
callee's tests pass while the fused path runs the old callee. The check hashes every .py file of the project's
packages that holds an ``njit``/``jit`` kernel, compares the digest with the one the last check wrote
(``__pycache__/hil-kernels.sha256`` at the top of the tree) and, when they differ, removes every numba cache
file (``*.nbi``, ``*.nbc``) below the packages. ``./run`` calls it before every task; a fresh clone has no
cache and nothing to remove. Not covered: a module-level constant of a kernel-free module that a kernel reads
(numba freezes it into the machine code); numba's own stamp misses that too.

    python -m hil.devtools.kernel_cache [--root DIR]     prints one line when it cleared the cache
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

PACKAGES = ("autopilot", "bridge", "common", "hil", "vehicle_sim", "vehicles")
STAMP = Path("__pycache__") / "hil-kernels.sha256"
MARKERS = (b"@njit", b"@jit", b"@numba.njit", b"@nb.njit")


def kernel_files(root: Path, packages=PACKAGES) -> list[tuple[Path, bytes]]:
    """The packages' .py files that define a compiled kernel, with their contents, in a fixed order."""
    out = []
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            text = path.read_bytes()
            if any(m in text for m in MARKERS):
                out.append((path, text))
    return out


def digest(root: Path, packages=PACKAGES) -> str:
    """sha256 over the kernel files' paths (relative to root) and contents."""
    h = hashlib.sha256()
    for path, text in kernel_files(root, packages):
        h.update(str(path.relative_to(root)).encode() + b"\0" + text + b"\0")
    return h.hexdigest()


def cache_files(root: Path, packages=PACKAGES) -> list[Path]:
    """numba's cache files (index and data) below the packages."""
    return [
        p for pkg in packages for ext in ("nbi", "nbc") for p in (root / pkg).rglob(f"__pycache__/*.{ext}")
    ]


def check(root: Path, packages=PACKAGES) -> int:
    """Clear the cache when the kernels' digest differs from the stamp (none: a first check); write the stamp.
    Returns the number of cache files removed."""
    want = digest(root, packages)
    stamp = root / STAMP
    try:
        have = stamp.read_text().strip()
    except OSError:
        have = None
    removed = 0
    if have != want:
        for path in cache_files(root, packages):
            try:
                path.unlink()
                removed += 1
            except FileNotFoundError:  # another process removed it
                pass
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(want + "\n")
    return removed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.devtools.kernel_cache", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[2]), help="the source tree's top")
    args = ap.parse_args(argv)
    try:
        removed = check(Path(args.root))
    except OSError as e:  # a read-only tree: nothing to keep true here (and nothing of ours can go stale)
        print(f"kernel cache: not checked: {e}", file=sys.stderr)
        return 0
    if removed:
        print(f"kernel cache: a kernel's source changed: removed {removed} cached kernel files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
