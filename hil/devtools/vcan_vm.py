"""Run one command inside a small QEMU VM that has a real SocketCAN ``vcan0`` (``hil vcan-vm -- CMD``).

Why: SocketCAN needs the ``vcan`` kernel module and CAP_NET_ADMIN, which CI containers and most developer
sandboxes lack. The VM (TCG, no KVM needed) boots a stock Debian kernel in ~4 s, sees the host's ``/``
read-only over 9p (so ``/work/main/.venv/bin/python`` just works), has ``lo`` and ``vcan0`` up and a tmpfs
``/tmp``, runs the command in the same working directory, streams its output and returns its exit code.

Results come back through a second, read-write 9p share: the directory ``--out DIR`` (default: a fresh
temporary one) is mounted at the same path inside the guest and exported as ``$HIL_VCAN_OUT`` (write junit
xml there). Note that the host's ``/tmp`` is hidden in the guest (it has its own tmpfs), except ``--out``.

Exit codes: the command's own code (0-255); 124 when ``--timeout`` expired; 125 when the VM could not
start or did not report a code; 77 when QEMU/busybox/the kernel are unavailable on a developer machine
(one line says what to apt-get install). With ``CI=true`` unavailability is a hard failure (125).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hil.devtools import vcan_vm_image as img

RC_TIMEOUT = 124
RC_VM_FAILED = 125
RC_UNAVAILABLE = 77
RC_USAGE = 2

RUN_SCRIPT = ".hil-vcan-run.sh"
RC_FILE = ".hil-vcan-rc"

_SAFE_PATH = re.compile(r"/[A-Za-z0-9._/+@%=,-]*")


class VmUnavailable(RuntimeError):
    """QEMU, busybox or the kernel cannot be had on this machine (message says what to install)."""


class VmFailed(RuntimeError):
    """The VM started but did not boot or did not report the command's exit code."""


def in_ci() -> bool:
    """True when the environment says we run in CI (``CI=true`` or ``CI=1``)."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def find_qemu() -> str | None:
    """Path of qemu-system-x86_64 (``$HIL_QEMU`` overrides), or None."""
    exe = os.environ.get("HIL_QEMU", "qemu-system-x86_64")
    return shutil.which(exe)


def check_share_path(path: str) -> str:
    """Validate a guest-visible absolute path: it travels on the kernel command line, so no spaces."""
    if not _SAFE_PATH.fullmatch(path):
        raise ValueError(
            f"path {path!r} must be absolute and made of [A-Za-z0-9._/+@%=,-] only "
            "(it travels on the kernel command line)"
        )
    return path


def decode_qemu_exit(code: int) -> int | None:
    """The guest's code from QEMU's isa-debug-exit status ``(v << 1) | 1``; None for a plain exit."""
    if code > 0 and code & 1:
        return code >> 1
    return None


def run_script(cmd: Sequence[str], cwd: str, env: dict[str, str]) -> str:
    """The ``/bin/sh`` script run inside the guest (chrooted into the host's ``/``)."""
    if not cmd:
        raise ValueError("no command given")
    lines = ["#!/bin/sh", "# written by hil.devtools.vcan_vm; runs inside the VM"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in sorted(env.items())]
    lines += [
        'mkdir -p "$HOME" "$NUMBA_CACHE_DIR"',
        f"cd {shlex.quote(cwd)} || exit {img.RC_INIT_FAILED}",
        f"exec {shlex.join(cmd)}",
        "",
    ]
    return "\n".join(lines)


def guest_env(out: str, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment of the command in the guest: host PATH/CI, writable caches in tmpfs, no bytecode."""
    env = {
        "PATH": os.environ.get("PATH", "/usr/local/bin:/usr/bin:/bin:/usr/sbin:/sbin"),
        "HOME": "/tmp/home",
        "TMPDIR": "/tmp",
        "LANG": "C.UTF-8",
        "TERM": "dumb",
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
        "NUMBA_CACHE_DIR": "/tmp/numba-cache",
        "MPLCONFIGDIR": "/tmp/mpl",
        "HIL_VCAN_VM": "1",
        "HIL_VCAN_OUT": out,
    }
    for k in ("CI", "HIL_VENV"):
        if k in os.environ:
            env[k] = os.environ[k]
    env.update(extra or {})
    return env


def qemu_argv(
    qemu: str, image: img.VmImage, out: str, memory: str = "512M", smp: int = 2, cwd: str | None = None
) -> list[str]:
    """QEMU command line: TCG, no network device, serial on stdio, two 9p shares, debug-exit port.

    The guest has its own tmpfs /tmp; a working directory under the host's /tmp (a CI clone, say) is kept
    visible at its path through `hil_keep=` (bind-mounted before the tmpfs hides it)."""
    append = f"console=ttyS0 quiet loglevel=3 panic=-1 random.trust_cpu=on hil_out={check_share_path(out)}"
    if cwd and (cwd == "/tmp" or cwd.startswith("/tmp/")):
        append += f" hil_keep={check_share_path(cwd)}"
    return [
        qemu,
        "-machine",
        "pc,accel=tcg",
        "-cpu",
        "max",
        "-smp",
        str(smp),
        "-m",
        memory,
        "-nodefaults",
        "-no-user-config",
        "-display",
        "none",
        "-serial",
        "stdio",
        "-no-reboot",
        "-nic",
        "none",
        "-kernel",
        str(image.kernel),
        "-initrd",
        str(image.initramfs),
        "-append",
        append,
        "-device",
        "isa-debug-exit,iobase=0xf4,iosize=0x04",
        "-fsdev",
        "local,id=fs0,path=/,security_model=none,readonly=on,multidevs=remap",
        "-device",
        f"virtio-9p-pci,fsdev=fs0,mount_tag={img.ROOT_TAG}",
        "-fsdev",
        f"local,id=fs1,path={out},security_model=none,multidevs=remap",
        "-device",
        f"virtio-9p-pci,fsdev=fs1,mount_tag={img.OUT_TAG}",
    ]


@dataclass
class VmResult:
    """Outcome of one VM run. ``rc`` is the command's exit code; times in seconds (wall clock)."""

    rc: int
    output: list[str] = field(default_factory=list)  # the command's lines (boot noise excluded)
    boot_log: list[str] = field(default_factory=list)
    boot_s: float = 0.0  # QEMU start -> command start
    run_s: float = 0.0  # command start -> VM exit
    timed_out: bool = False


class _Console:
    """Splits the serial console into boot noise, the command's output and the exit marker."""

    def __init__(self, emit: Callable[[str], None]) -> None:
        self.emit = emit
        self.boot: deque[str] = deque(maxlen=400)
        self.output: list[str] = []
        self.running = False
        self.rc: int | None = None
        self.init_error: str | None = None
        self.t_run: float | None = None

    def feed(self, line: str) -> None:
        # the guest console is a tty, so progress output (pytest's "collecting ...") redraws one line with
        # carriage returns: keep what a terminal would show, the last non-blank segment
        segments = [s for s in line.rstrip("\r\n").split("\r") if s.strip()]
        line = segments[-1].rstrip() if segments else ""
        if line.startswith(img.MARK_RC) and line.endswith("@@"):
            try:
                self.rc = int(line[len(img.MARK_RC) : -2])
            except ValueError:
                pass
            self.running = False
        elif line.startswith(img.MARK_FAIL):
            self.init_error = line[len(img.MARK_FAIL) : -2].strip()
        elif line == img.MARK_RUN:
            self.running = True
            self.t_run = time.monotonic()
        elif self.running:
            self.output.append(line)
            self.emit(line)
        else:
            self.boot.append(line)


def run_in_vm(
    cmd: Sequence[str],
    *,
    out_dir: str | os.PathLike | None = None,
    cwd: str | None = None,
    env: dict[str, str] | None = None,
    timeout: float = 900.0,
    cache: Path | None = None,
    emit: Callable[[str], None] = print,
    log: Callable[[str], None] = lambda m: None,
    memory: str = "512M",
    smp: int = 2,
) -> VmResult:
    """Boot the VM, run ``cmd`` (argv) in ``cwd`` (default: ours) with vcan0 up; return its exit code.

    ``out_dir`` is the read-write share (same path in the guest, ``$HIL_VCAN_OUT``); a temporary one is
    made and removed when None. ``emit`` receives each output line of the command as it arrives.
    Raises VmUnavailable (QEMU/busybox/kernel missing) or VmFailed (no exit code came back).
    """
    qemu = find_qemu()
    if qemu is None:
        raise VmUnavailable(f"qemu-system-x86_64 not found: {img.APT_HINT}")
    cwd = os.path.realpath(cwd or os.getcwd())
    try:
        image = img.prepare(cache, log=log)
    except img.ImageError as e:
        raise VmUnavailable(str(e)) from e
    tmp = None
    if out_dir is None:
        tmp = tempfile.mkdtemp(prefix="hil-vcan-")
        out = tmp
    else:
        out = os.path.realpath(out_dir)
        os.makedirs(out, exist_ok=True)
    try:
        check_share_path(out)
        rc_file = Path(out) / RC_FILE
        rc_file.unlink(missing_ok=True)
        script = Path(out) / RUN_SCRIPT
        script.write_text(run_script(cmd, cwd, guest_env(out, env)))
        script.chmod(0o755)
        return _boot(qemu_argv(qemu, image, out, memory, smp, cwd), rc_file, timeout, emit)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _boot(argv: list[str], rc_file: Path, timeout: float, emit: Callable[[str], None]) -> VmResult:
    console = _Console(emit)
    errors: deque[str] = deque(maxlen=50)
    t0 = time.monotonic()
    try:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
    except OSError as e:
        raise VmFailed(f"cannot start QEMU: {e}") from e

    def pump(stream, sink) -> None:
        for raw in iter(stream.readline, b""):
            sink(raw.decode("utf-8", "replace"))

    readers = [
        threading.Thread(target=pump, args=(proc.stdout, console.feed), daemon=True),
        threading.Thread(target=pump, args=(proc.stderr, lambda s: errors.append(s.rstrip())), daemon=True),
    ]
    for r in readers:
        r.start()
    timed_out = False
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        proc.kill()
        proc.wait()
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    for r in readers:
        r.join(5)
    t_end = time.monotonic()
    t_run = console.t_run or t_end
    result = VmResult(
        rc=RC_TIMEOUT,
        output=console.output,
        boot_log=list(console.boot),
        boot_s=t_run - t0,
        run_s=t_end - t_run,
        timed_out=timed_out,
    )
    if timed_out:
        return result
    rc = None
    try:
        rc = int(rc_file.read_text().strip())
    except (OSError, ValueError):
        rc = console.rc
    if rc is None and console.t_run is not None:
        # the command ran but its marker got lost: trust the debug-exit port. Never before that point:
        # QEMU's own start-up errors exit with 1, which would read as "(0 << 1) | 1", success.
        rc = decode_qemu_exit(proc.returncode)
    if console.init_error is not None:
        raise VmFailed(f"VM init failed: {console.init_error}\n" + "\n".join(list(console.boot)[-40:]))
    if rc is None:
        tail = "\n".join([*list(console.boot)[-40:], *errors])
        raise VmFailed(f"VM exited (QEMU status {proc.returncode}) without reporting an exit code:\n{tail}")
    result.rc = rc
    return result


def _parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    p = argparse.ArgumentParser(
        prog="hil vcan-vm",
        description="Run CMD in a QEMU VM with vcan0 up.",
        epilog="Example: hil vcan-vm -- .venv/bin/python -m pytest -m vcan",
    )
    p.add_argument("--out", help="read-write results dir, same path in the guest ($HIL_VCAN_OUT)")
    p.add_argument("--cwd", help="working directory of CMD (default: the current one)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="extra guest environment")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds for the whole VM run (default 900)")
    p.add_argument("--memory", default="512M", help="guest RAM (default 512M)")
    p.add_argument("--smp", type=int, default=2, help="guest CPUs (default 2)")
    p.add_argument("--prepare-only", action="store_true", help="only fetch/build the cached boot image")
    p.add_argument("-v", "--verbose", action="store_true", help="show the boot log and timings")
    if "--" in argv:
        i = argv.index("--")
        opts, cmd = argv[:i], argv[i + 1 :]
    else:
        opts, cmd = argv, []
    ns = p.parse_args(opts)
    if not cmd and not ns.prepare_only:
        p.error("give the command after --, e.g. hil vcan-vm -- python -m pytest -m vcan")
    return ns, cmd


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``hil vcan-vm [options] -- CMD [ARGS...]``; returns CMD's exit code (see module docstring)."""
    try:
        ns, cmd = _parse(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as e:
        return int(e.code or 0) if isinstance(e.code, int) else RC_USAGE
    env = {}
    for kv in ns.env:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            print(f"hil vcan-vm: --env wants KEY=VALUE, got {kv!r}", file=sys.stderr)
            return RC_USAGE
        env[k] = v

    def log(msg: str) -> None:
        print(f"hil vcan-vm: {msg}", file=sys.stderr, flush=True)

    def unavailable(msg: str) -> int:
        if in_ci():
            log(f"ERROR (CI=true, the VM must start): {msg}")
            return RC_VM_FAILED
        log(f"skipped: {msg}")
        return RC_UNAVAILABLE

    if ns.prepare_only:
        if find_qemu() is None:
            return unavailable(f"qemu-system-x86_64 not found: {img.APT_HINT}")
        try:
            t0 = time.monotonic()
            image = img.prepare(log=log)
        except img.ImageError as e:
            return unavailable(str(e))
        log(
            f"image ready in {time.monotonic() - t0:.1f} s ({'built' if image.built else 'cached'}): "
            f"{image.kernel} {image.initramfs}"
        )
        return 0
    out_log = None
    if ns.out:
        os.makedirs(ns.out, exist_ok=True)
        out_log = open(os.path.join(ns.out, "output.log"), "w")

    def emit(line: str) -> None:
        print(line, flush=True)
        if out_log:
            out_log.write(line + "\n")

    try:
        res = run_in_vm(
            cmd,
            out_dir=ns.out,
            cwd=ns.cwd,
            env=env,
            timeout=ns.timeout,
            emit=emit,
            log=log,
            memory=ns.memory,
            smp=ns.smp,
        )
    except ValueError as e:
        log(f"error: {e}")
        return RC_USAGE
    except VmUnavailable as e:
        return unavailable(str(e))
    except VmFailed as e:
        log(f"ERROR: {e}")
        return RC_VM_FAILED
    finally:
        if out_log:
            out_log.close()
    if ns.verbose:
        for line in res.boot_log:
            log(f"boot| {line}")
    if res.timed_out:
        log(f"ERROR: timed out after {ns.timeout:.0f} s; VM killed")
        return RC_TIMEOUT
    log(f"exit {res.rc} (boot {res.boot_s:.1f} s, command {res.run_s:.1f} s)")
    return res.rc


if __name__ == "__main__":
    sys.exit(main())
