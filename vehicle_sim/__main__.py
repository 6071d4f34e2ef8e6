"""`python -m vehicle_sim` runs the simulator CLI (see vehicle_sim.cli)."""

import sys

from vehicle_sim.cli import main

sys.exit(main())
