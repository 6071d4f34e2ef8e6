"""hil.devtools.kernel_cache: numba's cache goes stale when a callee's file changes, and the check clears it.

A package of two files in a temporary tree, real numba, real processes: ``caller`` (a.py) calls ``callee``
(b.py), both cached. After b.py changes, numba alone still runs the old callee inside the caller (the
reason the check exists); after the check, the new one."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from hil.devtools.kernel_cache import check

PKG = ("kpkg",)
RUN = "import sys; sys.path.insert(0, sys.argv[1]); from kpkg.a import caller; print(caller(1.0))"


def _write(root, value: float) -> None:
    pkg = root / "kpkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text(
        textwrap.dedent(
            """
            from numba import njit
            from kpkg.b import callee

            @njit(cache=True)
            def caller(x):
                return callee(x)
            """
        )
    )
    (pkg / "b.py").write_text(
        f"from numba import njit\n\n@njit(cache=True)\ndef callee(x):\n    return x * {value}\n"
    )


def _run(root) -> float:
    out = subprocess.run([sys.executable, "-c", RUN, str(root)], capture_output=True, text=True, check=True)
    return float(out.stdout)


def test_a_changed_callee_runs_stale_in_its_caller_until_the_check_clears_the_cache(tmp_path):
    _write(tmp_path, 2.0)
    assert check(tmp_path, PKG) == 0  # a first check: no cache yet, the stamp written
    assert _run(tmp_path) == 2.0  # compiled and cached
    assert check(tmp_path, PKG) == 0  # nothing changed: the cache stays
    _write(tmp_path, 3.0)
    assert _run(tmp_path) == 2.0  # numba alone: the caller's cache holds the old callee
    assert check(tmp_path, PKG) > 0  # b.py changed: the cache goes
    assert _run(tmp_path) == 3.0


def test_an_edit_outside_the_kernel_files_keeps_the_cache(tmp_path):
    _write(tmp_path, 2.0)
    check(tmp_path, PKG)
    _run(tmp_path)
    (tmp_path / "kpkg" / "plain.py").write_text("X = 1\n")  # no kernel in it
    assert check(tmp_path, PKG) == 0
    assert list((tmp_path / "kpkg" / "__pycache__").glob("*.nbi"))
