"""Issue 15: the redesign changed no behaviour. Every bundled scenario, in process and over the HIL path (two
real processes, MAVLink + CAN in lockstep), gives the arrays and metrics recorded before it
(hil.devtools.equiv).

The multicopter delivery over the HIL path is left out here: its ground station arms on the wall clock, so it
is compared within a tolerance only, and its own test (test_seed004_hil.py) already flies it through the
stack.
"""

import subprocess
import sys

import pytest

from hil.devtools import equiv

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(1500)
def test_every_bundled_scenario_gives_the_recorded_numbers(tmp_path):
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "hil.devtools.equiv",
            "--jobs",
            "1",
            "--exclude",
            ",".join(sorted(equiv.TOLERANT)),
            "--keep",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=1400,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert "DIFFERS" not in p.stdout
    n = 2 * len(equiv.scenario_names()) - len(equiv.TOLERANT)
    assert f"equiv: {n} of {n} same" in p.stdout, p.stdout
