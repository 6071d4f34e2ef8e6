"""Unit tests of the vcan VM tool's pure parts: cpio writer, vmlinux extraction, recipe key, CLI edges."""

from __future__ import annotations

import gzip
import lzma

import pytest

from hil.devtools import vcan_vm
from hil.devtools import vcan_vm_image as img


def _parse_newc(data: bytes) -> list[tuple[str, int, bytes, tuple[int, int]]]:
    """Minimal independent newc reader: (name, mode, data, rdev) per member, trailer excluded."""
    out, pos = [], 0
    while True:
        assert data[pos : pos + 6] == b"070701", f"bad magic at {pos}"
        f = [int(data[pos + 6 + 8 * i : pos + 14 + 8 * i], 16) for i in range(13)]
        namesize, filesize = f[11], f[6]
        name_start = pos + 110
        name = data[name_start : name_start + namesize - 1].decode()
        assert data[name_start + namesize - 1] == 0
        body = name_start + namesize
        body += -body % 4
        content = data[body : body + filesize]
        pos = body + filesize
        pos += -pos % 4
        if name == "TRAILER!!!":
            assert pos == len(data)
            return out
        out.append((name, f[1], content, (f[9], f[10])))


def test_cpio_round_trip_keeps_names_modes_data_and_devices():
    entries = [
        img.CpioEntry("bin", img.S_IFDIR | 0o755),
        img.CpioEntry("bin/a", img.S_IFREG | 0o755, b"abc"),  # odd sizes exercise the 4-byte padding
        img.CpioEntry("bin/longer-name", img.S_IFREG | 0o644, b"12345"),
        img.CpioEntry("dev/console", img.S_IFCHR | 0o600, rdev=(5, 1)),
    ]
    got = _parse_newc(img.cpio_newc(entries))
    assert got == [(e.name, e.mode, e.data, e.rdev) for e in entries]


def test_cpio_is_deterministic_and_rejects_absolute_names():
    e = [img.CpioEntry("init", img.S_IFREG | 0o755, b"#!/bin/sh\n")]
    assert img.cpio_newc(e) == img.cpio_newc(list(e))
    with pytest.raises(ValueError, match="bad cpio member"):
        img.cpio_newc([img.CpioEntry("/init", img.S_IFREG | 0o755)])


def test_extract_vmlinux_skips_false_magic_and_finds_the_elf():
    elf = b"\x7fELF" + bytes(range(256)) * 50
    fake = img.XZ_MAGIC + b"not a real stream"
    blob = b"MZ setup code" + fake + b"pad" + lzma.compress(elf, format=lzma.FORMAT_XZ) + b"trailing"
    assert img.extract_vmlinux(blob) == elf


def test_extract_vmlinux_returns_none_without_an_elf_payload():
    assert img.extract_vmlinux(b"no magic at all") is None
    not_elf = lzma.compress(b"plain data", format=lzma.FORMAT_XZ)
    assert img.extract_vmlinux(b"xx" + not_elf) is None


def _elf(with_interp: bool) -> bytes:
    head = bytearray(64)
    head[:6] = b"\x7fELF\x02\x01"
    head[32:40] = (64).to_bytes(8, "little")  # e_phoff
    head[54:56] = (56).to_bytes(2, "little")  # e_phentsize
    head[56:58] = (2).to_bytes(2, "little")  # e_phnum
    ph_load = (1).to_bytes(4, "little") + bytes(52)
    ph_second = (3 if with_interp else 4).to_bytes(4, "little") + bytes(52)
    return bytes(head) + ph_load + ph_second


def test_is_static_elf_detects_an_interpreter():
    assert img.is_static_elf(_elf(with_interp=False))
    assert not img.is_static_elf(_elf(with_interp=True))
    assert not img.is_static_elf(b"#!/bin/sh\n" + bytes(80))


def test_module_names_and_decompression():
    assert img.module_name("lib/modules/6.1/kernel/net/can/can-raw.ko.xz") == "can-raw"
    assert img.module_name("lib/modules/6.1/kernel/fs/9p/9p.ko") == "9p"
    assert img.module_name("lib/modules/6.1/modules.dep") is None
    assert img.decompress_module("x.ko.xz", lzma.compress(b"mod")) == b"mod"
    assert img.decompress_module("x.ko.gz", gzip.compress(b"mod")) == b"mod"
    with pytest.raises(img.ImageError):
        img.decompress_module("x.ko.zst", b"")


def test_recipe_key_changes_with_every_input():
    base = ("init", ["a", "b"], "linux-image-6.1.0-1-amd64", "d1")
    key = img.recipe_key(*base)
    assert key == img.recipe_key(*base)
    variants = [
        ("init2", *base[1:]),
        (base[0], ["b", "a"], *base[2:]),
        (*base[:2], "k2", "d1"),
        (*base[:3], "d2"),
    ]
    assert all(img.recipe_key(*v) != key for v in variants)


def test_init_script_loads_modules_in_order_and_reports_the_code():
    s = img.init_script(img.MODULES)
    assert "for m in " + " ".join(img.MODULES) + ";" in s
    assert "type vcan" in s and "ip link set lo up" in s and "seek=244" in s
    assert img.MARK_RUN in s and img.MARK_RC in s


def test_decode_qemu_exit():
    assert vcan_vm.decode_qemu_exit((0 << 1) | 1) == 0
    assert vcan_vm.decode_qemu_exit((7 << 1) | 1) == 7
    assert vcan_vm.decode_qemu_exit(0) is None  # poweroff / reboot without the port
    assert vcan_vm.decode_qemu_exit(2) is None


def test_share_path_must_be_absolute_without_spaces():
    assert vcan_vm.check_share_path("/tmp/hil-vcan-ab_c1") == "/tmp/hil-vcan-ab_c1"
    for bad in ("/tmp/with space", "relative/dir", "/tmp/x;rm", "/tmp/\n"):
        with pytest.raises(ValueError, match="kernel command line"):
            vcan_vm.check_share_path(bad)


def test_run_script_quotes_the_command_and_sets_the_guest_env():
    s = vcan_vm.run_script(["python", "-c", "print('a b')"], "/work/main", {"K": "v w"})
    assert "export K='v w'" in s
    assert "cd /work/main" in s
    assert s.rstrip().endswith("exec python -c 'print('\"'\"'a b'\"'\"')'")
    with pytest.raises(ValueError):
        vcan_vm.run_script([], "/", {})
    env = vcan_vm.guest_env("/tmp/out")
    assert env["PYTHONDONTWRITEBYTECODE"] == "1" and env["NUMBA_CACHE_DIR"].startswith("/tmp/")
    assert env["HIL_VCAN_OUT"] == "/tmp/out"


def test_console_splits_boot_noise_output_and_exit_marker():
    seen = []
    c = vcan_vm._Console(seen.append)
    for line in [
        "[ 0.1] boot noise\r\n",
        img.MARK_RUN + "\r\n",
        "hello\r\n",
        "x\ry\n",
        "collecting 0 items\rcollected 3 items   \r\n",
        f"{img.MARK_RC}3@@\r\n",
    ]:
        c.feed(line)
    # carriage returns redraw the line (tty progress output): the last non-blank segment is what stays
    assert seen == ["hello", "y", "collected 3 items"] and c.output == seen
    assert list(c.boot) == ["[ 0.1] boot noise"]
    assert c.rc == 3


def test_main_without_command_is_a_usage_error(capsys):
    assert vcan_vm.main([]) == vcan_vm.RC_USAGE
    assert vcan_vm.main(["--env", "novalue", "--", "true"]) == vcan_vm.RC_USAGE


def test_missing_qemu_says_how_to_install_and_fails_only_in_ci(monkeypatch, capsys):
    monkeypatch.setenv("HIL_QEMU", "/nonexistent/qemu-system-x86_64")
    monkeypatch.delenv("CI", raising=False)
    assert vcan_vm.main(["--", "true"]) == vcan_vm.RC_UNAVAILABLE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "apt-get install qemu-system-x86" in err[0]
    monkeypatch.setenv("CI", "true")
    assert vcan_vm.main(["--", "true"]) == vcan_vm.RC_VM_FAILED
    assert "CI=true" in capsys.readouterr().err


def test_boot_takes_the_code_from_the_marker_not_from_the_process_status(tmp_path):
    fake_qemu = ["sh", "-c", f"echo noise; echo '{img.MARK_RUN}'; echo hi; echo '{img.MARK_RC}4@@'; exit 9"]
    seen: list[str] = []
    res = vcan_vm._boot(fake_qemu, tmp_path / "no-rc-file", timeout=20, emit=seen.append)
    assert res.rc == 4 and seen == ["hi"] and res.boot_log == ["noise"]


def test_boot_prefers_the_rc_file(tmp_path):
    (tmp_path / "rc").write_text("200\n")
    fake_qemu = ["sh", "-c", f"echo '{img.MARK_RUN}'; echo '{img.MARK_RC}127@@'; exit 255"]
    assert vcan_vm._boot(fake_qemu, tmp_path / "rc", timeout=20, emit=lambda s: None).rc == 200


def test_qemu_start_up_error_is_a_vm_failure_not_success(tmp_path):
    # QEMU exits 1 on a bad option: that is (0 << 1) | 1 for the debug-exit port, i.e. "success"
    fake_qemu = ["sh", "-c", "echo 'qemu: could not load kernel' >&2; exit 1"]
    with pytest.raises(vcan_vm.VmFailed, match="could not load kernel"):
        vcan_vm._boot(fake_qemu, tmp_path / "rc", timeout=20, emit=lambda s: None)


def test_init_failure_is_reported_with_its_reason(tmp_path):
    fake_qemu = ["sh", "-c", f"echo '{img.MARK_FAIL} create vcan0@@'; echo '{img.MARK_RC}125@@'; exit 251"]
    with pytest.raises(vcan_vm.VmFailed, match="create vcan0"):
        vcan_vm._boot(fake_qemu, tmp_path / "rc", timeout=20, emit=lambda s: None)


@pytest.mark.parametrize(("cwd", "kept"), [("/tmp/ci/main", True), ("/tmp", True), ("/work/main", False)])
def test_a_working_directory_under_tmp_is_kept_visible(tmp_path, cwd, kept):
    """The guest mounts its own tmpfs on /tmp; a CI clone under the host's /tmp must stay reachable."""
    image = img.VmImage(tmp_path / "vmlinux", tmp_path / "initrd", "k", False)
    argv = vcan_vm.qemu_argv("qemu", image, "/work/out", cwd=cwd)
    append = argv[argv.index("-append") + 1]
    assert ("hil_keep=" + cwd in append) is kept
    assert "hil_keep=*) KEEP=" in img.init_script(["vcan"])
