"""The hardware checks of `hil doctor --hardware` on a companion computer: serial ports and who holds them,
CAN interfaces and their state, the flight controller's heartbeat and stream rates, the ESC nodes on a bus.

One module per thing checked; each check returns `check.Check` lines (ok / warn / fail and the reason) and
never raises for a missing or broken device (`check.guarded`).
"""
