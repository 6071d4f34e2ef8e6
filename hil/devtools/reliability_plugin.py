"""pytest plugin of `python -m hil.devtools.reliability`: collects the reliability rows of a run into a JSON
file.

Rows are recorded by the ``reliability`` fixture (tests/integration/conftest.py) on each test report's
``user_properties`` (key ``reliability``). This plugin reads them from the call-phase report (or the setup
report when setup failed), adds the test's outcome and, for a failure, the first line of the error, and writes
``{"rows": [...]}`` to the file named by the environment variable HIL_RELIABILITY_JSON at the end of the
session. Load it with ``pytest -p hil.devtools.reliability_plugin``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

ROW_KEY = "reliability"
ENV_OUT = "HIL_RELIABILITY_JSON"

_rows: list[dict] = []
_seen: set[str] = set()


def _first_line(report: pytest.TestReport) -> str:
    text = str(getattr(report, "longreprtext", "") or "")
    for line in text.splitlines():
        if line.startswith("E "):
            return line[2:].strip()[:200]
    return text.strip().splitlines()[-1][:200] if text.strip() else ""


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    rows = [v for k, v in report.user_properties if k == ROW_KEY]
    if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
        if report.nodeid in _seen:
            return
        _seen.add(report.nodeid)
        outcome = "pass" if report.passed else ("skip" if report.skipped else "fail")
        error = "" if report.passed else _first_line(report)
        if not rows:  # a marked test that failed before recording still gets a row
            rows = [
                {
                    "category": "?",
                    "fault": report.nodeid,
                    "expected": "",
                    "observed": "",
                    "test": report.nodeid,
                }
            ]
        for r in rows:
            _rows.append({**r, "outcome": outcome, "error": error, "duration_s": round(report.duration, 1)})


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    out = os.environ.get(ENV_OUT)
    if out:
        Path(out).write_text(json.dumps({"rows": _rows, "exitstatus": int(exitstatus)}, indent=1) + "\n")
