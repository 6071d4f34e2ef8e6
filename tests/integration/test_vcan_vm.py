"""Integration tests of the vcan VM tool (hil.devtools.vcan_vm): real QEMU boots, real 9p shares, real vcan0.

Skips (saying what to install) where QEMU or a static busybox is missing. The first run on a machine
fetches the kernel into the cache (~10 s to 1.5 min, once); each boot then takes ~3-5 s plus the command.
"""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.devtools import vcan_vm
from hil.devtools import vcan_vm_image as img

REPO = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.slow]  # boots QEMU VMs: ~60 s

if os.environ.get("HIL_VCAN_VM"):
    pytest.skip("already inside the vcan VM (no nested VMs)", allow_module_level=True)
if vcan_vm.find_qemu() is None:
    pytest.skip(f"qemu-system-x86_64 not found; to run these: {img.APT_HINT}", allow_module_level=True)


@pytest.fixture(scope="module")
def image() -> img.VmImage:
    """The cached boot image (built on first use). Unavailable -> skip, but a hard failure in CI."""
    try:
        return img.prepare()
    except img.ImageError as e:
        if vcan_vm.in_ci():
            raise
        pytest.skip(f"vcan VM image unavailable: {e}")


def test_cli_runs_the_command_with_vcan0_up_and_returns_its_exit_code(image, tmp_path):
    probe = REPO / ".hil-vcan-ro-probe"
    check = tmp_path / "check.sh"
    check.write_text(
        "cat /sys/class/net/vcan0/type\n"  # 280 = ARPHRD_CAN
        "echo vcan-flags=$(cat /sys/class/net/vcan0/flags) lo-flags=$(cat /sys/class/net/lo/flags)\n"
        "echo cwd=$(pwd)\n"
        f"if touch {probe} 2>/dev/null; then echo root-rw; else echo root-ro; fi\n"
        'echo "written in the guest" > "$HIL_VCAN_OUT/result.txt"\n'
        "exit 7\n"
    )
    try:
        argv = [sys.executable, "-m", "hil.devtools.vcan_vm", "--out", str(tmp_path), "--", "sh", str(check)]
        r = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    finally:
        probe.unlink(missing_ok=True)
    assert r.returncode == 7, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert "280" in lines, r.stdout
    flags = dict(kv.split("=") for kv in next(x for x in lines if x.startswith("vcan-flags")).split())
    assert int(flags["vcan-flags"], 16) & 1 and int(flags["lo-flags"], 16) & 1, "vcan0 and lo must be up"
    assert f"cwd={REPO}" in lines
    assert "root-ro" in lines, "the host's / must be read-only in the guest"
    assert (tmp_path / "result.txt").read_text() == "written in the guest\n"
    assert "cwd=" in (tmp_path / "output.log").read_text()
    assert "@@hil-vcan-vm" not in r.stdout, "init's markers must not leak into the command's output"


def test_pytest_in_the_vm_passes_the_vcan_smoke_and_reports_a_failing_test(image, tmp_path):
    failing = tmp_path / "test_fails_in_guest.py"
    failing.write_text("def test_fails():\n    assert 1 == 2, 'deliberate'\n")
    junit = tmp_path / "junit.xml"
    lines: list[str] = []
    res = vcan_vm.run_in_vm(
        [
            sys.executable,
            "-m",
            "pytest",
            "-c",
            str(REPO / "pyproject.toml"),
            "--color=no",
            "-p",
            "no:cacheprovider",
            "-q",
            f"--junitxml={junit}",
            str(REPO / "tests/integration/test_vcan_smoke.py"),
            str(failing),
        ],
        out_dir=tmp_path,
        cwd=str(REPO),
        emit=lines.append,
        timeout=150,
    )
    out = "\n".join(lines)
    assert res.rc == 1, out
    suite = ET.parse(junit).getroot().find("testsuite")
    assert int(suite.get("failures")) == 1, out
    assert int(suite.get("skipped")) == 0, "vcan0 must exist in the guest, so nothing may skip:\n" + out
    passed = int(suite.get("tests")) - int(suite.get("failures")) - int(suite.get("errors"))
    assert passed >= 3, out
    print(f"boot {res.boot_s:.1f} s, pytest {res.run_s:.1f} s")


def test_timeout_kills_the_vm_and_says_so(image):
    res = vcan_vm.run_in_vm(["sleep", "120"], timeout=8, emit=lambda line: None)
    assert res.timed_out and res.rc == vcan_vm.RC_TIMEOUT
