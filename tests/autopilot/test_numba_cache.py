"""autopilot.numba_cache: where numba's kernel cache goes when the installed code is read-only.

The choice is a pure function of the environment and a writability test (checked here with a table); the
real case starts the autopilot from a copy of its packages on a read-only bind mount with a read-only home
(a mount namespace, `unshare -m`; skipped where that is not allowed), where numba alone would stop with
"cannot cache function ...: no locator available".
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.numba_cache import candidates, choose_numba_cache_dir
from tests.test_autopilot_only import OURS, BarePeer, _start_args

ROOT = Path(__file__).resolve().parents[2]


def _writable_only(*ok: str):
    return lambda path: any(path == p or path.startswith(p + "/") for p in ok)


def test_a_set_numba_cache_dir_or_a_writable_source_is_left_alone():
    env = {"HOME": "/home/pi", "NUMBA_CACHE_DIR": "/data/nb"}
    assert choose_numba_cache_dir(env, "/opt/hil/autopilot/__pycache__", _writable_only()) is None
    env = {"HOME": "/home/pi"}
    assert choose_numba_cache_dir(env, "/src/autopilot/__pycache__", _writable_only("/src")) is None


def test_read_only_source_takes_the_first_writable_candidate():
    src = "/usr/lib/python3/dist-packages/autopilot/__pycache__"
    systemd = {"HOME": "/", "CACHE_DIRECTORY": "/var/cache/hil-autopilot:/var/cache/other"}
    assert choose_numba_cache_dir(systemd, src, _writable_only("/var/cache/hil-autopilot")) == (
        "/var/cache/hil-autopilot/numba"
    )
    xdg = {"HOME": "/home/pi", "XDG_CACHE_HOME": "/run/user/1000/cache"}
    assert choose_numba_cache_dir(xdg, src, _writable_only("/run/user", "/home/pi")) == (
        "/run/user/1000/cache/hil-stack/numba"
    )
    home = {"HOME": "/home/pi"}
    assert choose_numba_cache_dir(home, src, _writable_only("/home/pi")) == "/home/pi/.cache/hil-stack/numba"
    last = candidates({"HOME": "/nonexistent"})[-1]
    assert choose_numba_cache_dir({"HOME": "/nonexistent"}, src, _writable_only(last)) == last
    assert choose_numba_cache_dir({"HOME": "/nonexistent"}, src, _writable_only()) is None


def _can_unshare() -> bool:
    if shutil.which("unshare") is None:
        return False
    r = subprocess.run(["unshare", "-m", "true"], capture_output=True)
    return r.returncode == 0


@pytest.mark.integration
@pytest.mark.slow  # compiles every kernel into the empty cache: ~20 s
@pytest.mark.skipif(not _can_unshare(), reason="needs `unshare -m` (root or user namespaces) for a ro mount")
def test_autopilot_starts_from_a_read_only_install(tmp_path):
    ro, cache = tmp_path / "ro", tmp_path / "var-cache"
    site, home = ro / "site", ro / "home"
    home.mkdir(parents=True)
    for pkg in OURS:
        shutil.copytree(ROOT / pkg, site / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    cache.mkdir()
    drop = ("PYTHONPATH", "NUMBA_CACHE_DIR", "XDG_CACHE_HOME")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(PYTHONPATH=str(site), HOME=str(home), CACHE_DIRECTORY=str(cache), PYTHONDONTWRITEBYTECODE="1")
    peer = BarePeer()
    try:
        mount = f'mount --bind {ro} {ro} && mount -o remount,bind,ro {ro} && exec "$@"'
        argv = [sys.executable, "-m", "autopilot", *_start_args(peer, tmp_path)]
        r = subprocess.run(
            ["unshare", "-m", "sh", "-c", mount, "sh", *argv],
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
            cwd=tmp_path,
        )
    finally:
        peer.close()
    assert r.returncode == 0, f"{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert "autopilot: READY" in r.stdout
    kept = list((cache / "numba").rglob("*.nbi"))
    assert kept, f"no numba index written under {cache / 'numba'}"
    assert not list(site.rglob("*.nbi"))  # nothing could be, and nothing was, written beside the source
