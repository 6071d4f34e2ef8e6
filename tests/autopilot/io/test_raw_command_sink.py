"""autopilot.io.sink.RawCommandSink: the commands of the usual slot layout (command i to ESC slot i) go out
as the general slot mapping sends them."""

from __future__ import annotations

import numpy as np

from autopilot.io.sink import RawCommandSink
from bridge.mavlink.hil_contract import CAN_SENT, LOCKSTEP


class _Publisher:
    last_ok = True

    def __init__(self) -> None:
        self.sent: list = []

    def publish(self, cmds):
        self.sent.append(list(cmds))


def test_identity_layout_publishes_what_the_slot_mapping_publishes():
    rng = np.random.default_rng(4)
    fast, general = _Publisher(), _Publisher()
    sink = RawCommandSink(fast, [0, 1, 2, 3])
    ref = RawCommandSink(general, [0, 1, 2, 3])
    ref._identity = False  # the general path: fill the slot list
    assert sink._identity
    for n in (4, 4, 3, 5, 0):
        c = rng.uniform(-1.2, 1.2, n)
        for arg in (c, list(c), [int(v) for v in np.sign(c)]):
            assert sink.send(7, arg, LOCKSTEP) == ref.send(7, arg, LOCKSTEP) == LOCKSTEP | CAN_SENT
    assert fast.sent == general.sent and len(fast.sent) == 15  # (the publisher converts each to float)
