"""deploy/systemd: the autopilot's unit is valid for systemd (systemd-analyze verify, no warning), its
command line with the example environment file is one hil-autopilot accepts, and its places agree (the numba
cache inside CacheDirectory=, the parameters inside StateDirectory=, the env file inside /etc/<name>)."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.cli import build_parser
from bridge.can import BACKENDS
from bridge.mavlink.endpoint import parse_endpoint
from vehicles import load

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "systemd"
UNIT = DEPLOY / "hil-autopilot.service"
ENV = DEPLOY / "autopilot.env"


def entries(path: Path) -> list[tuple[str, str, str]]:
    """(section, key, value) of a unit or environment file, in order (systemd allows repeated keys)."""
    out, section = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.append((section, key.strip(), value.strip()))
    return out


def values(key: str) -> list[str]:
    return [v for _s, k, v in entries(UNIT) if k == key]


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="needs systemd-analyze (apt-get install systemd)"
)
def test_unit_verifies_without_warnings(tmp_path):
    unit = tmp_path / UNIT.name  # ExecStart must name an existing executable: this python stands in
    text = UNIT.read_text().replace("/opt/hil-stack/venv/bin/hil-autopilot", sys.executable)
    unit.write_text(
        text.replace("EnvironmentFile=/etc/hil-autopilot/autopilot.env", f"EnvironmentFile={ENV}")
    )
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


def test_the_command_line_is_one_hil_autopilot_accepts():
    (exec_start,) = values("ExecStart")
    argv = shlex.split(exec_start)
    assert argv[0] == "/opt/hil-stack/venv/bin/hil-autopilot" and argv[-1] == "$HIL_AUTOPILOT_ARGS"
    (args_line,) = [v for _s, k, v in entries(ENV) if k == "HIL_AUTOPILOT_ARGS"]
    args = build_parser().parse_args([*argv[1:-1], *args_line.split()])
    assert load(args.vehicle).name
    parse_endpoint(args.hil)
    for gcs in args.gcs:
        parse_endpoint(gcs)
    assert args.bus.partition(":")[0] in BACKENDS


def test_the_places_agree():
    (state,), (cache,), (conf,) = (
        values("StateDirectory"),
        values("CacheDirectory"),
        values("ConfigurationDirectory"),
    )
    env = dict(v.split("=", 1) for v in values("Environment"))
    assert env["NUMBA_CACHE_DIR"].startswith(f"/var/cache/{cache}/")
    (exec_start,) = values("ExecStart")
    params = shlex.split(exec_start)[shlex.split(exec_start).index("--params") + 1]
    assert params.startswith(f"/var/lib/{state}/")
    assert values("EnvironmentFile") == [f"/etc/{conf}/autopilot.env"]
    assert values("SupplementaryGroups") == ["dialout"]
    assert values("CPUSchedulingPolicy") == ["fifo"]
    assert int(values("CPUSchedulingPriority")[0]) <= int(values("LimitRTPRIO")[0])
    assert "network-online.target" in values("After")[0] and "network-online.target" in values("Wants")[0]
    assert (
        not values("MemoryDenyWriteExecute")
        and not values("PrivateDevices")
        and not values("RestrictRealtime")
    )
