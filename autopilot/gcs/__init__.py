"""The autopilot's MAVLink vehicle face (GCS side): what MAVSDK, MAVProxy and QGroundControl talk to.

Import the modules themselves (autopilot.gcs.server, .params, .personality, ...); the shared value types
(Mode, ParamSpec) live in autopilot.types, so the core needs nothing from here.
"""
