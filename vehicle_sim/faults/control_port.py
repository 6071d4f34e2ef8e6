"""The simulator's live fault command port: UDP on 127.0.0.1, one JSON object per datagram, one JSON ack back.

Request: a vehicle_sim.faults.board spec without at_s, e.g. ``{"target": "esc", "mode": "silent", "index": 1,
"duration_s": 5}``; ``{"target": "all", "mode": "clear"}`` ends every fault; ``{"type": "status"}`` only asks.
Answer (to the sender's address): ``{"ok": true, "t_s": sim time, "active": ["esc1:silent", ...]}`` or
``{"ok": false, "error": "one line"}``. Junk (not UTF-8, not JSON, not an object, bad fields, oversized) gets
an error answer and changes nothing; nothing here raises into the simulator loop, and ``poll`` never blocks.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Callable
from typing import Any

from vehicle_sim.faults.board import FaultBoard, FaultSpecError, parse_fault_spec

MAX_REQUEST = 4096  # bytes; a longer datagram is refused
MAX_PER_POLL = 32  # datagrams handled per poll (a flood cannot starve the physics loop)


def handle_request(data: bytes, board: FaultBoard, t_s: float) -> dict[str, Any]:
    """Decode one request and apply it to ``board`` at sim time t_s; returns the ack dict (pure)."""
    if len(data) > MAX_REQUEST:
        return {"ok": False, "error": f"request of {len(data)} bytes is too long (max {MAX_REQUEST})"}
    try:
        req = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        return {"ok": False, "error": f"not a JSON object: {str(e).splitlines()[0]}"}
    if isinstance(req, dict) and req.get("type") == "status" and set(req) == {"type"}:
        return {"ok": True, "t_s": round(t_s, 6), "active": board.labels()}
    try:
        spec = parse_fault_spec(req, "fault")
        board.apply(spec, t_s)
    except FaultSpecError as e:
        return {"ok": False, "error": str(e)}
    return {"ok": True, "t_s": round(t_s, 6), "active": board.labels()}


class ControlPort:
    """Non-blocking UDP server of fault commands. port 0 picks a free one (see ``port``)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.requests = 0
        self.errors = 0

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def fileno(self) -> int:
        return self.sock.fileno()

    def poll(self, board: FaultBoard, t_s: float, on_change: Callable[[], None] | None = None) -> int:
        """Handle waiting requests (at most MAX_PER_POLL); returns how many. Never raises on bad input."""
        n = 0
        while n < MAX_PER_POLL:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable of an earlier answer: skip it
                n += 1
                continue
            n += 1
            self.requests += 1
            rev = board.revision
            ack = handle_request(data, board, t_s)
            if not ack["ok"]:
                self.errors += 1
            if board.revision != rev and on_change is not None:
                on_change()
            try:
                self.sock.sendto((json.dumps(ack) + "\n").encode(), addr)
            except OSError:
                pass
        return n

    def close(self) -> None:
        self.sock.close()
