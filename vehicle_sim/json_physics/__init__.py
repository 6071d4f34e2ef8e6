"""vehicle_sim as ArduPilot SITL's physics over its JSON interface: the process (server) and its compiled
per-frame path (frame). The wire codec is vehicle_sim.faces.ardupilot_json."""
