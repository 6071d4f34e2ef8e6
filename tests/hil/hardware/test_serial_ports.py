"""hil.hardware.serial_ports on real ptys: owner, group, by-id aliases, which process holds a port."""

from __future__ import annotations

import os
import subprocess
import sys

from hil.hardware.check import FAIL, OK, WARN
from hil.hardware.serial_ports import Port, check_serial_ports, describe, find_ports, judge


def _pty() -> tuple[int, str]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    return master, path


def test_a_free_pty_and_its_by_id_alias(tmp_path):
    master, path = _pty()
    try:
        by_id = tmp_path / "serial" / "by-id"
        by_id.mkdir(parents=True)
        (by_id / "usb-ArduPilot_Pixhawk1_1234-if00").symlink_to(path)
        ports = find_ports(str(tmp_path))
        assert ports == {path: (str(by_id / "usb-ArduPilot_Pixhawk1_1234-if00"),)}
        p = describe(path, ports[path])
        assert p.holders == () and p.access
        c = judge(p, needed=True, in_groups=True)
        assert c.level == OK and "Pixhawk1" in c.text and "free, read/write ok" in c.text, c
    finally:
        os.close(master)


def test_a_process_holding_the_port_is_named():
    master, path = _pty()
    code = (
        f"import os, time; fd = os.open({path!r}, os.O_RDWR | os.O_NOCTTY); print('open', flush=True); "
        "time.sleep(30)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        (c,) = [c for c in check_serial_ports((path,)) if c.name == f"serial {path}"]
        assert c.level == FAIL and f"held by pid {holder.pid} (python" in c.text, c
    finally:
        holder.kill()
        holder.wait()
        os.close(master)


def test_no_access_says_which_group():
    p = Port("/dev/ttyACM0", "root", "dialout", 0o660, (), (), access=False)
    c = judge(p, needed=False, in_groups=False)
    assert c.level == WARN and "sudo usermod -aG dialout $USER" in c.text
    assert judge(p, needed=True, in_groups=True).level == FAIL


def test_a_missing_needed_port_is_a_line_not_a_crash(tmp_path):
    lines = check_serial_ports(("/dev/ttyACM99",), dev=str(tmp_path))
    assert [(c.name, c.level) for c in lines] == [("serial /dev/ttyACM99", FAIL)]
    assert check_serial_ports((), dev=str(tmp_path))[0].level == WARN  # none at all: a warning
