"""claim_bus: two stacks on one machine never get the same mcast bus (bridge.can.mcast.BusClaim)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bridge.can.mcast import CLAIM_NUMBERS, CanBusError, claim_bus

OUTSIDE = range(251, 254)  # numbers no stack claims (CLAIM_NUMBERS ends at 250): this test's alone

_TRY = """
import sys
from bridge.can.mcast import CanBusError, claim_bus
n = int(sys.argv[1])
try:
    print(claim_bus(range(n, n + 1)).spec)
except CanBusError as ex:
    print("refused:", ex)
"""


def _claim_elsewhere(n: int) -> str:
    """What another process gets when it claims bus n alone."""
    out = subprocess.run([sys.executable, "-c", _TRY, str(n)], capture_output=True, text=True, timeout=60)
    return out.stdout.strip()


def test_a_held_bus_is_refused_to_another_process_until_closed():
    claim = claim_bus()
    assert claim.number in CLAIM_NUMBERS and claim.spec == f"mcast:{claim.number}"
    if claim._lock is None:
        claim.close()
        pytest.skip("no abstract Unix sockets here: bus numbers are only random")
    assert _claim_elsewhere(claim.number) == (
        f"refused: every mcast bus {claim.number}..{claim.number} is claimed by a running stack"
    )
    claim.close()
    assert _claim_elsewhere(claim.number) == f"mcast:{claim.number}"


def test_claims_in_one_process_are_distinct_and_the_last_free_one_is_found():
    with claim_bus(OUTSIDE) as a, claim_bus(OUTSIDE) as b, claim_bus(OUTSIDE) as c:
        assert sorted({a.number, b.number, c.number}) == list(OUTSIDE)
        if a._lock is not None:
            with pytest.raises(CanBusError, match=r"every mcast bus 251\.\.253 is claimed"):
                claim_bus(OUTSIDE)
    with claim_bus(OUTSIDE):  # all three were given back
        pass
