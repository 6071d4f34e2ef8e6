"""The Ray backend on a real local cluster: a head and one worker node started here (`ray start`, 1 CPU
each), the sweep joins it by address; its rows equal the process pool's. Ray is the optional extra
`cluster` (installed with `test`)."""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hil.sweeps.campaign import run_sweep
from hil.sweeps.rows import deterministic
from hil.sweeps.spec import load_spec

from .conftest import spec_text

pytest.importorskip("ray")
pytestmark = pytest.mark.integration
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(monkeypatch):
    """A head (1 CPU) and one more node (1 CPU) on this machine, stopped afterwards. Ray >= 2.61 wants a
    token on every cluster: a fresh random one, given to the nodes and to this process (the driver)."""
    tmp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    port = _free_port()
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "RAY_USAGE_STATS_ENABLED": "0"}
    common = ["--num-cpus", "1", "--disable-usage-stats"]
    head = [RAY, "start", "--head", "--port", str(port), "--node-ip-address", "127.0.0.1",
            "--temp-dir", tmp, "--include-dashboard=false", *common]  # fmt: skip
    try:
        for argv in (head, [RAY, "start", "--address", f"127.0.0.1:{port}", "--node-ip-address", "127.0.0.1",
                            *common]):  # fmt: skip
            r = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, (r.stdout + r.stderr)[-1500:]
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)


def test_ray_cluster_rows_equal_the_pool_rows(cluster, write_spec, tmp_path):
    spec = load_spec(write_spec(spec_text(samples=2)))  # 4 runs of 3 sim s
    on_ray = run_sweep(spec, tmp_path / "ray", backend="ray", address=cluster, progress=False, report=False)
    pool = run_sweep(spec, tmp_path / "pool", workers=2, progress=False, report=False)
    assert [deterministic(r) for r in on_ray] == [deterministic(r) for r in pool]
    assert all(r["status"] in ("ok", "failed") for r in on_ray)
    assert len({r["worker"] for r in on_ray}) == 2  # both nodes' workers ran runs
