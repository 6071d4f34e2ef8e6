"""The autopilot installs and starts without the simulator, the plots and the MAVSDK client (issue 17).

Three witnesses, cheapest first:
- with vehicle_sim, hil, matplotlib, mavsdk and scipy refused by an import blocker (tests/blocked_imports.py),
  `import autopilot.cli`, `hil-autopilot --help` and a short real start against a bare TCP peer work, and no
  module of ours even tried to import them (numba looks for scipy and lives without it: allowed);
- a fresh venv (no system site-packages) holding only the base dependencies of pyproject.toml, resolved
  from their installed metadata and linked from this interpreter's site-packages, and only the autopilot's
  packages (autopilot, bridge, common, vehicles) plus hil for `hil doctor --hardware`: vehicle_sim,
  matplotlib and mavsdk are not importable there, and the autopilot starts;
- `pip install .` into a fresh venv, no extras: the installed distribution list has no matplotlib and no
  mavsdk, and the console script `hil-autopilot` starts. The venv is made without pip and this
  interpreter's pip installs into it (`pip --python`): ensurepip's bundled pip 23 took ~60 s for the same
  install that pip 26 does in ~15 s, and the ensurepip step itself ~14 s (measured on the shared 2-core
  machine, load ~4). Marked slow; it needs the package index (or PIP_FIND_LINKS holding the wheels).

And the extras: `.[test]` (what ./run installs) and `.[all]` pull every other extra.
"""

from __future__ import annotations

import importlib.metadata as md
import os
import socket
import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
BLOCKER = ROOT / "tests" / "blocked_imports.py"
OURS = ("autopilot", "bridge", "common", "vehicles")  # what the autopilot process is made of
FORBIDDEN = ("vehicle_sim", "matplotlib", "mavsdk")  # absent from the autopilot-only venv
# Start-up on a loaded 2-core machine: numba loads its cached kernels in ~1 s here, compiles them in ~5 s
# (docs/companion.md); the bound only catches a hung process.
START_TIMEOUT_S = 120.0


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", **extra)
    return env


class BarePeer:
    """A TCP listener that accepts the autopilot's HIL connection and sends nothing: "against nothing"."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.conns: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        try:
            while True:
                self.conns.append(self.sock.accept()[0])
        except OSError:
            return

    def close(self) -> None:
        for c in self.conns:
            c.close()
        self.sock.close()


def _start_args(peer: BarePeer, tmp: Path) -> list[str]:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a free UDP port for the GCS face's peer
    gcs.bind(("127.0.0.1", 0))
    port = gcs.getsockname()[1]
    gcs.close()
    return [
        f"--hil=tcp:127.0.0.1:{peer.port}",
        "--bus=none",
        "--output=mavlink",
        "--duration=1.5",
        f"--params={tmp / 'params.json'}",
        f"--gcs=udpout:127.0.0.1:{port}",
    ]


def _run(argv: list[str], env: dict[str, str], timeout: float = START_TIMEOUT_S):
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=timeout, cwd=ROOT.parent)


def _ours_blocked(stderr: str) -> list[str]:
    """`blocked-import` lines whose importer is one of our packages."""
    lines = [ln for ln in stderr.splitlines() if ln.startswith("blocked-import:")]
    return [ln for ln in lines if ln.rpartition(" by ")[2].partition(".")[0] in (*OURS, "hil", "vehicle_sim")]


def _assert_started(r: subprocess.CompletedProcess) -> None:
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert "autopilot: READY" in r.stdout, r.stdout[-2000:]
    assert "autopilot: timing" in r.stdout, r.stdout[-2000:]  # the loop ran and stopped cleanly


# ---------------------------------------------------------------- the import blocker


def test_import_needs_none_of_them():
    code = (
        "import sys, autopilot.cli\n"
        "bad = [m for m in sys.modules if m.partition('.')[0] in "
        "('vehicle_sim', 'hil', 'matplotlib', 'mavsdk', 'scipy')]\n"
        "assert not bad, bad\n"
        "print('imported', len(sys.modules))\n"
    )
    r = _run([sys.executable, "-X", "importtime", str(BLOCKER), "-c", code], _env())
    assert r.returncode == 0, r.stderr[-3000:]
    assert _ours_blocked(r.stderr) == []
    timed = [ln for ln in r.stderr.splitlines() if ln.startswith("import time:")]
    imported = {ln.rpartition("|")[2].strip() for ln in timed}
    assert {"autopilot.cli", "autopilot.app", "numba", "dronecan", "pymavlink"} <= imported


def test_help_and_a_short_start_with_them_blocked(tmp_path):
    r = _run([sys.executable, str(BLOCKER), "-m", "autopilot", "--help"], _env())
    assert r.returncode == 0 and r.stdout.startswith("usage: hil-autopilot"), r.stderr[-2000:]
    peer = BarePeer()
    try:
        r = _run([sys.executable, str(BLOCKER), "-m", "autopilot", *_start_args(peer, tmp_path)], _env())
    finally:
        peer.close()
    _assert_started(r)
    assert _ours_blocked(r.stderr) == [], _ours_blocked(r.stderr)


# ---------------------------------------------------------------- the extras


# extras that `./run test` ('.[test]') may leave out; empty: the README's one-command set-up gets everything
NOT_PULLED_BY_TEST: tuple[str, ...] = ()


def extras() -> dict[str, set[str]]:
    """Each extra's requirement names, with the project's own extras (hil-stack[a,b]) expanded."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    raw = {k: [Requirement(r) for r in v] for k, v in data["project"]["optional-dependencies"].items()}
    me = data["project"]["name"]

    def names(extra: str, seen: frozenset = frozenset()) -> set[str]:
        out = set()
        for r in raw[extra]:
            if r.name == me:
                for sub in r.extras - seen:
                    out |= names(sub, seen | {extra})
            else:
                out.add(r.name.lower())
        return out

    return {k: names(k) for k in raw}


def test_the_base_install_leaves_the_simulation_extras_out_and_test_pulls_everything():
    base = {r.name.lower() for r in base_requirements()}
    assert base.isdisjoint({"matplotlib", "mavsdk", "pyserial"}), base
    ex = extras()
    assert {"matplotlib", "mavsdk"} <= ex["sim"] and "pyserial" in ex["companion"]
    for name, reqs in ex.items():
        if name not in ("test", *NOT_PULLED_BY_TEST):
            assert reqs <= ex["test"], (
                f"'.[test]' (./run) misses the extra {name!r}: {sorted(reqs - ex['test'])}"
            )
            assert reqs <= ex["all"], f"'.[all]' misses the extra {name!r}: {sorted(reqs - ex['all'])}"


# ---------------------------------------------------------------- a venv of the base dependencies only


def base_requirements() -> list[Requirement]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [Requirement(r) for r in data["project"]["dependencies"]]


def closure(reqs: list[Requirement]) -> dict[str, md.Distribution]:
    """The installed distributions the requirements pull in, transitively, without extras."""
    seen: dict[str, md.Distribution] = {}
    todo = list(reqs)
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        key = req.name.lower().replace("_", "-")
        if key in seen:
            continue
        seen[key] = dist = md.distribution(req.name)
        todo += [Requirement(r) for r in dist.requires or []]
    return seen


def _top_level(dist: md.Distribution) -> set[str]:
    """The site-packages entries of a distribution (packages, modules, .libs, its .dist-info)."""
    out = set()
    for f in dist.files or []:
        parts = Path(f).parts
        if parts and parts[0] not in ("..", "__pycache__") and parts[0]:
            out.add(parts[0])
    return out


def make_autopilot_venv(where: Path) -> Path:
    """A venv of the base dependencies (linked) and the autopilot's packages plus hil; returns its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where)], check=True, timeout=120)
    py = where / "bin" / "python"
    where_site = "import sysconfig; print(sysconfig.get_path('purelib'))"
    site = Path(_run([str(py), "-c", where_site], {}).stdout.strip())
    for dist in closure(base_requirements()).values():
        base = Path(dist.locate_file(""))
        for name in _top_level(dist):
            if not (site / name).exists():
                (site / name).symlink_to(base / name)
    for pkg in (*OURS, "hil"):
        (site / pkg).symlink_to(ROOT / pkg)
    return py


@pytest.fixture(scope="module")
def autopilot_venv(tmp_path_factory) -> Path:
    return make_autopilot_venv(tmp_path_factory.mktemp("autopilot-venv") / "venv")


def _venv_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}


def test_venv_has_only_the_base_dependencies(autopilot_venv):
    code = (
        "import importlib.util as u\n"
        f"print(' '.join(n for n in {(*FORBIDDEN, 'scipy', 'numba', 'dronecan')!r} if u.find_spec(n)))\n"
    )
    r = _run([str(autopilot_venv), "-c", code], _venv_env())
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["scipy", "numba", "dronecan"], r.stdout  # present: base; absent: the rest


def test_autopilot_starts_in_the_venv(autopilot_venv, tmp_path):
    r = _run([str(autopilot_venv), "-m", "autopilot", "--help"], _venv_env())
    assert r.returncode == 0 and r.stdout.startswith("usage: hil-autopilot"), r.stderr[-2000:]
    peer = BarePeer()
    try:
        r = _run([str(autopilot_venv), "-m", "autopilot", *_start_args(peer, tmp_path)], _venv_env())
    finally:
        peer.close()
    _assert_started(r)


def test_hil_doctor_hardware_runs_in_the_venv(autopilot_venv):
    r = _run([str(autopilot_venv), "-m", "hil", "doctor", "--hardware"], _venv_env())
    assert r.returncode in (0, 1), r.stderr[-3000:]  # 1: a FAIL line (no device here), never a traceback
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert "package numba" in r.stdout and "package matplotlib" not in r.stdout, r.stdout


# ---------------------------------------------------------------- a real pip install


@pytest.mark.slow
@pytest.mark.integration
def test_pip_install_without_extras(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    # this interpreter's pip, installing into the fresh venv (see the module docstring for why not the
    # venv's own); the venv then holds only what the install brought. --no-compile: byte-compiling all of
    # scipy/numpy/numba (~6 s) is not what this checks; the start below compiles what it imports.
    pip = [sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python")]
    install = [*pip, "install", "-q", "--no-compile", "--disable-pip-version-check", str(ROOT)]
    r = _run(install, _venv_env(), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    listed = _run([*pip, "list", "--format=freeze"], _venv_env()).stdout.lower()
    names = {ln.partition("==")[0] for ln in listed.split()}
    assert "hil-stack" in names and "numba" in names and "scipy" in names, names
    assert not names & {"matplotlib", "mavsdk", "mavsdk-grpc", "pyserial"}, names
    peer = BarePeer()
    try:
        r = _run([str(venv / "bin" / "hil-autopilot"), *_start_args(peer, tmp_path)], _venv_env())
    finally:
        peer.close()
    _assert_started(r)
