"""Standard normal draws of one sensor, drawn in blocks and handed out in order (NormalStream).

Every sensor owns its own seeded ``numpy.random.Generator`` (one stream per sensor, spawned from one seed in
vehicle_sim.sensors.suite, so changing one sensor's rate does not change another sensor's noise).
"""

from __future__ import annotations

import numpy as np


class NormalStream:
    """Standard normal draws of one sensor's Generator, drawn ``block`` at a time and handed out in order.

    ``take(n)`` returns the next n draws: the same numbers, in the same order, as ``rng.standard_normal(n)``
    called per sample (numpy fills a block and a scalar draw with the same generator routine), for a tenth
    of the cost per sample. The Generator itself runs ahead of what was handed out; nothing else may draw
    from it after the stream is made.
    """

    def __init__(self, rng: np.random.Generator, block: int = 2048) -> None:
        self.rng = rng
        self.block = int(block)
        self._buf = np.empty(0)
        self._i = 0

    def take(self, n: int) -> np.ndarray:
        """The next n draws (a read-only view: do not change it)."""
        i = self._i
        j = i + n
        if j > self._buf.shape[0]:
            self._refill(n)
            i, j = 0, n
        self._i = j
        return self._buf[i:j]

    def reserve(self, n: int) -> tuple[np.ndarray, int]:
        """(buf, i): the next n draws are buf[i : i + n] (for a kernel that reads them in place)."""
        i = self._i
        if i + n > self._buf.shape[0]:
            self._refill(n)
            i = 0
        self._i = i + n
        return self._buf, i

    def ahead(self, n: int) -> tuple[np.ndarray, int]:
        """(buf, i) as ``reserve`` gives them, without handing the draws out: buf[i:] holds at least n (a
        refill where ``reserve(n)`` would refill). For a kernel that reads several samples' draws in place
        and then says with ``skip_to`` where it stopped."""
        i = self._i
        if i + n > self._buf.shape[0]:
            self._refill(n)
            i = 0
        return self._buf, i

    def skip_to(self, i: int) -> None:
        """The draws before buf[i] (of the buffer ``ahead`` returned) are handed out."""
        self._i = i

    def left(self) -> int:
        """How many draws the buffer still holds (served without a refill)."""
        return self._buf.shape[0] - self._i

    def fits(self, n: int) -> int:
        """How many samples of at most n draws each the stream serves from its buffer, taken one by one
        with a refill only where ``reserve(n)`` would refill: what is left, or, when the first does not fit
        (it refills: what is left and a new block), that."""
        room = self._buf.shape[0] - self._i
        if room < n:
            room += max(self.block, n)
        return room // n

    def _refill(self, n: int) -> None:
        """The draws not handed out yet, then a new block (at least n in all): the stream's order kept."""
        self._buf = np.concatenate((self._buf[self._i :], self.rng.standard_normal(max(self.block, n))))
        self._i = 0

    def one(self) -> float:
        """The next draw as a float (the same number as ``float(rng.standard_normal())``)."""
        i = self._i
        if i >= self._buf.shape[0]:
            self._buf = self.rng.standard_normal(self.block)
            i = 0
        self._i = i + 1
        return float(self._buf[i])
