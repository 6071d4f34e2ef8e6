"""autopilot.io.board.link: the board link's connect errors are one line saying what to do (the retry loop
itself is bridge.mavlink.endpoint.connect_client's, tested in tests/bridge/mavlink/test_endpoint.py)."""

from __future__ import annotations

import pytest

from autopilot.io.board.link import BoardLink, BoardLinkError


def test_bad_unservable_and_unreachable_links_are_one_line_errors(free_tcp_port):
    with pytest.raises(BoardLinkError, match=r"e\.g\. serial:/dev/ttyACM0:115200"):
        BoardLink("serial:/dev/ttyACM0")
    with pytest.raises(BoardLinkError, match="listens"):
        BoardLink("tcpin:5").connect(timeout_s=0.1)
    link = BoardLink(f"tcp:127.0.0.1:{free_tcp_port}")
    with pytest.raises(BoardLinkError) as e:
        link.connect(timeout_s=0.2)
    msg = str(e.value)
    assert "\n" not in msg
    assert f"the flight controller at tcp:127.0.0.1:{free_tcp_port} (Connection refused)" in msg
    assert "--sensors fc:LINK" in msg and not link.connected
