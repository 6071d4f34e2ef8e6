"""Integration-test fixtures of the reliability table (issue 9).

A test that tries a fault or a hostile input carries ``@pytest.mark.reliability`` and records what it tried:

    def test_x(reliability):
        reliability.record("GCS fuzz", "random bytes on the GCS port", "loop rate kept, answers", "49.8 Hz")

The rows travel on the test report (``user_properties``, key ``reliability``) with the test's outcome, so
``python -m hil.devtools.reliability`` (which runs ``pytest -m reliability`` with
``hil.devtools.reliability_plugin``) can write
docs/reliability.md; in an ordinary run they are just ignored.
"""

from __future__ import annotations

import pytest

ROW_KEY = "reliability"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "reliability: tries a fault or hostile input and records a row of docs/reliability.md"
    )


class ReliabilityRecorder:
    """Collects (category, fault, expected, observed) rows of one test; pass/fail comes from its result."""

    def __init__(self, node: pytest.Item) -> None:
        self._node = node

    def record(self, category: str, fault: str, expected: str, observed: str) -> None:
        """One row: what was tried (`fault`, in `category`), what should happen, what did (one line each)."""
        row = {
            "category": str(category),
            "fault": str(fault),
            "expected": str(expected),
            "observed": str(observed),
            "test": self._node.nodeid,
        }
        self._node.user_properties.append((ROW_KEY, row))


@pytest.fixture
def reliability(request: pytest.FixtureRequest) -> ReliabilityRecorder:
    """`reliability.record(category, fault, expected, observed)` adds a row to the reliability table."""
    return ReliabilityRecorder(request.node)
