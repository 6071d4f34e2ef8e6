"""Where numba's compiled-kernel cache goes when the installed code's own folder is read-only.

The kernels are compiled with `cache=True`; numba keeps them in `__pycache__` beside the source or, when that
is read-only, in `~/.cache/numba`. On a companion computer with a read-only root and no writable home (a
systemd service with ProtectSystem=strict) neither works and numba raises "cannot cache function ...: no
locator available" while the autopilot is imported. So before numba is imported, `place_numba_cache` sets
NUMBA_CACHE_DIR to the first writable folder of: systemd's $CACHE_DIRECTORY (CacheDirectory=), then
$XDG_CACHE_HOME or ~/.cache under hil-stack/numba, /var/cache/hil/numba, and last a per-user folder in the
temporary directory (the cache then lasts until reboot: a cold start each boot, docs/companion.md).
Nothing changes when NUMBA_CACHE_DIR is set (the operator's choice) or the source folder is writable.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable, Mapping

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def writable_dir(path: str) -> bool:
    """True when `path` exists or can be made, and can be written (a read-only mount says no, to root too)."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def candidates(env: Mapping[str, str]) -> list[str]:
    """The folders tried, in order, for a read-only install (see the module docstring)."""
    out = []
    if env.get("CACHE_DIRECTORY"):  # systemd: colon-separated when CacheDirectory= names several
        out.append(os.path.join(env["CACHE_DIRECTORY"].split(":")[0], "numba"))
    home = env.get("HOME") or os.path.expanduser("~")
    xdg = env.get("XDG_CACHE_HOME") or os.path.join(home, ".cache")
    out.append(os.path.join(xdg, "hil-stack", "numba"))
    out.append("/var/cache/hil/numba")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    out.append(os.path.join(tempfile.gettempdir(), f"hil-stack-numba-{uid}"))
    return out


def choose_numba_cache_dir(
    env: Mapping[str, str], source_dir: str, writable: Callable[[str], bool] = writable_dir
) -> str | None:
    """The folder to give numba as NUMBA_CACHE_DIR, or None to leave numba's own choice."""
    if env.get("NUMBA_CACHE_DIR") or writable(source_dir):
        return None
    return next((c for c in candidates(env) if writable(c)), None)


def place_numba_cache() -> str | None:
    """Set NUMBA_CACHE_DIR for a read-only install; only before numba is imported (it reads it then)."""
    if "numba" in sys.modules:
        return None
    where = choose_numba_cache_dir(os.environ, os.path.join(PACKAGE_DIR, "__pycache__"))
    if where is not None:
        os.environ["NUMBA_CACHE_DIR"] = where
    return where
