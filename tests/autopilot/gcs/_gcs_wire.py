"""Helper for GCS-face unit tests: messages as a GCS (255/190) would put them on the wire."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as M

_enc = M.MAVLink(None, srcSystem=255, srcComponent=190)


def wire(msg):
    """Pack `msg` as sysid 255 / compid 190 and decode it again (so src ids and field types are real)."""
    buf = msg.pack(_enc)
    parser = M.MAVLink(None)
    out = parser.parse_buffer(buf)
    assert out and len(out) == 1
    return out[0]
