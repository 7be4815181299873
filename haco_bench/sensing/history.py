"""Fixed-length sensor histories, oldest first."""

from __future__ import annotations

import numpy as np


class History:
    """A (length, *shape) float32 ring buffer; `push` overwrites the oldest reading.

    Each reading is stored twice, at slot k and k + length of a buffer twice as long, so
    the history in order is always one contiguous slice and `array` one copy of it.
    """

    def __init__(self, length: int, shape: tuple[int, ...]) -> None:
        self.length = length
        self._buffer = np.zeros((2 * length, *shape), dtype=np.float32)
        self._next = 0  # the slot the next reading goes to: the oldest one

    def fill(self, reading: np.ndarray) -> None:
        """Set every slot to `reading` (at reset: no older readings exist)."""
        self._buffer[:] = reading
        self._next = 0

    def push(self, reading: np.ndarray) -> None:
        k = self._next
        self._buffer[k] = reading
        self._buffer[k + self.length] = self._buffer[k]
        self._next = k + 1 if k + 1 < self.length else 0

    def array(self) -> np.ndarray:
        """A (length, *shape) copy, oldest reading first."""
        return self._buffer[self._next : self._next + self.length].copy()
