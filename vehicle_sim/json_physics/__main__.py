"""`python -m vehicle_sim.json_physics` runs vehicle_sim as ArduPilot SITL's JSON physics (see .server)."""

import sys

from vehicle_sim.json_physics.server import main

sys.exit(main())
