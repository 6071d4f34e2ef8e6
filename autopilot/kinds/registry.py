"""The vehicle kinds' profiles by name (autopilot.kinds.profile): one function picks a vehicle's."""

from __future__ import annotations

from autopilot.kinds.multicopter.profile import MulticopterProfile
from autopilot.kinds.underwater import UnderwaterProfile

PROFILES = {p.kind: p for p in (UnderwaterProfile, MulticopterProfile)}


def profile_class(kind: str):
    """The KindProfile class of a vehicle file's kind ("underwater", "multicopter"); ValueError otherwise."""
    try:
        return PROFILES[kind]
    except KeyError:
        raise ValueError(f"unknown vehicle kind {kind!r}; known: {', '.join(sorted(PROFILES))}") from None
