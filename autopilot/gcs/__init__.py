"""The autopilot's MAVLink vehicle face (GCS side): what MAVSDK, MAVProxy and QGroundControl talk to.

Names are loaded lazily (autopilot.commander imports autopilot.gcs.personality, and the server imports the
commander), so `from autopilot.gcs import GcsServer` works without an import cycle.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "GcsConfig": "server",
    "GcsServer": "server",
    "Mode": "personality",
    "Personality": "personality",
    "get_personality": "personality",
    "ParamError": "params",
    "ParamRegistry": "params",
    "ParamSpec": "params",
    "EscTelemetry": "view",
    "VehicleView": "view",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"autopilot.gcs.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'autopilot.gcs' has no attribute {name!r}")
