"""One read loop for the autopilot's MAVLink links (the HIL client, the board link): what waits on a
non-blocking socket, read by recv(), and whether the link is still up.

A stream (TCP, a serial port) is read until a short read says its buffer is empty (no second recv() just to
be told so); a datagram socket (UDP: one recv() is one datagram) until it would block. A datagram socket's
ECONNREFUSED (an ICMP port-unreachable: the peer is not listening yet) is not a failure; any other error,
or a stream's end (b""), is: the caller closes the link and its loop reopens it.
"""

from __future__ import annotations

import errno

RECV_SIZE = 65536  # bytes per recv(): a 20 ms control step's HIL traffic is ~1 kB


def read_waiting(sock, datagram: bool) -> tuple[list[bytes], bool]:
    """(the reads waiting on `sock` now, in order; False when the link failed or its peer closed it)."""
    reads: list[bytes] = []
    while True:
        try:
            data = sock.recv(RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return reads, True
        except OSError as exc:
            return reads, datagram and exc.errno == errno.ECONNREFUSED
        if not data:  # a stream's peer closed it
            return reads, False
        reads.append(data)
        if not datagram and len(data) < RECV_SIZE:
            return reads, True
