"""In-process fuzz of the GCS face's handlers: seeded hostile MAVLink (tests.integration._fuzz) straight into
GcsServer._handle, so a handler bug shows as a traceback instead of a counted handler error."""

from __future__ import annotations

import os

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.server import GcsConfig, GcsServer
from autopilot.gcs.view import VehicleView
from tests.integration._fuzz import MavlinkFuzzer


@pytest.mark.parametrize("default_seed", [1, 2])
def test_fuzzed_messages_never_raise_in_handlers(tmp_path, default_seed):
    """Fixed seeds by default (deterministic in CI); HIL_FUZZ_SEED=N explores another one."""
    seed = int(os.environ.get("HIL_FUZZ_SEED", default_seed))
    print(f"fuzz seed {seed}")
    srv = GcsServer(GcsConfig(endpoints=["udpout:127.0.0.1:9"], param_file=tmp_path / "p.json"))
    fz = MavlinkFuzzer(seed)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    src = (srv.link.endpoints[0], ("127.0.0.1", 9))
    handled = 0
    for i in range(4000):
        try:
            msgs = parser.parse_buffer(fz.next()) or []
        except Exception:  # the link counts these (rx_bad); not the handlers' business
            msgs = []
        parser.buf, parser.buf_index = bytearray(), 0
        for m in msgs:
            if m.get_type() == "BAD_DATA" or m.get_type().startswith("UNKNOWN"):
                continue
            srv._handle(m, src, i * 0.01)  # raises on a handler bug (poll() would only count it)
            handled += 1
        if i % 50 == 0:
            srv.poll(i * 0.01, VehicleView())
    assert handled > 500
    assert srv.stats.handler_errors == 0
    assert len(srv._param_queue) <= len(srv.params)
    assert srv.scheduler.interval_us(M.MAVLINK_MSG_ID_HEARTBEAT) > 0, "the fuzz turned HEARTBEAT off"
    srv.close()
