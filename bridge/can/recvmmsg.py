"""Every datagram a non-blocking UDP socket holds, read in one system call: Linux ``recvmmsg(2)`` through
ctypes (the standard library reads one datagram per call).

Why: an mcast CAN bus carries one CAN frame per datagram, so reading a control step's frames one
``recvfrom`` at a time costs a system call per frame plus one more that finds the socket empty (and raises
BlockingIOError in Python): 2-3 us each here. ``recvmmsg`` with MSG_DONTWAIT takes up to BATCH datagrams per
call into preallocated slots, and an empty socket is one call that returns -1 (EAGAIN), no exception.

``DatagramReader.available()`` is False where libc has no recvmmsg (not Linux): the caller then reads with
recvfrom. The reader does not return sender addresses: it serves sockets whose own packets are already
dropped in the kernel (bridge.can.mcast's socket filter).
"""

from __future__ import annotations

import ctypes
import errno
import os
import socket
import sys

import numpy as np

#: bytes per datagram slot: above the largest valid mcast CAN packet (74 bytes, CAN FD), so a longer one still
#: reads longer than valid (the caller counts it malformed) instead of passing as a truncated valid one
SLOT = 128
#: datagrams per call: a control step brings ~5 frames; a burst of more takes further calls
BATCH = 64
_AGAIN = frozenset({errno.EAGAIN, errno.EWOULDBLOCK})


class _IoVec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_void_p),
        ("namelen", ctypes.c_uint32),
        ("iov", ctypes.c_void_p),
        ("iovlen", ctypes.c_size_t),
        ("control", ctypes.c_void_p),
        ("controllen", ctypes.c_size_t),
        ("flags", ctypes.c_int),
    ]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("hdr", _MsgHdr), ("len", ctypes.c_uint)]


def _libc_recvmmsg():
    """libc's recvmmsg with its argument types, or None where there is none."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).recvmmsg
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return fn


_RECVMMSG = _libc_recvmmsg()


class DatagramReader:
    """Reads a datagram socket (by descriptor) BATCH datagrams per system call into fixed slots."""

    @staticmethod
    def available() -> bool:
        return _RECVMMSG is not None

    def __init__(self, fd: int) -> None:
        if _RECVMMSG is None:
            raise OSError(errno.ENOSYS, "recvmmsg is not available here")
        self._fd = fd
        self._buf = ctypes.create_string_buffer(BATCH * SLOT)
        self._iov = (_IoVec * BATCH)()
        self._msgs = (_MMsgHdr * BATCH)()
        base = ctypes.addressof(self._buf)
        for i in range(BATCH):
            self._iov[i].base, self._iov[i].len = base + i * SLOT, SLOT
            self._msgs[i].hdr.iov, self._msgs[i].hdr.iovlen = ctypes.addressof(self._iov[i]), 1
        self._ptr = ctypes.addressof(self._msgs)
        self._data = memoryview(self._buf).cast("B")
        # each message's received length (mmsghdr.msg_len) as an index into the message array seen as uint32
        self._lens = memoryview(self._msgs).cast("B").cast("I")
        step, off = ctypes.sizeof(_MMsgHdr), _MMsgHdr.len.offset
        self._len_at = [(i * step + off) // 4 for i in range(BATCH)]
        #: the slots and the message array as numpy arrays over the same memory, for a compiled decoder of a
        #: whole batch (read_batch): datagram i is slots[i * SLOT:][:msg_words[i * len_stride + len_off]]
        self.slots = np.frombuffer(self._buf, dtype=np.uint8)
        self.msg_words = np.frombuffer(self._msgs, dtype=np.uint32)
        self.len_stride, self.len_off = step // 4, off // 4

    def read_batch(self) -> tuple[int, OSError | None]:
        """One system call: (datagrams now in the slots, up to BATCH; the error that stopped the read or
        None). The slots hold them until the next call; fewer than BATCH means the socket is empty now. Never
        blocks; an empty socket gives (0, None)."""
        n = _RECVMMSG(self._fd, self._ptr, BATCH, socket.MSG_DONTWAIT, None)
        if n < 0:
            e = ctypes.get_errno()
            return 0, (None if e in _AGAIN else OSError(e, os.strerror(e)))
        return n, None

    def read(self) -> tuple[list[bytes], OSError | None]:
        """(every datagram the socket holds now, in order; the error that stopped the read or None). Never
        blocks (MSG_DONTWAIT); an empty socket gives ([], None)."""
        out: list[bytes] = []
        data, lens, len_at = self._data, self._lens, self._len_at
        while True:
            n = _RECVMMSG(self._fd, self._ptr, BATCH, socket.MSG_DONTWAIT, None)
            if n < 0:
                e = ctypes.get_errno()
                return out, (None if e in _AGAIN else OSError(e, os.strerror(e)))
            for i in range(n):
                o = i * SLOT
                out.append(bytes(data[o : o + lens[len_at[i]]]))
            if n < BATCH:
                return out, None
