"""Fixed-length sensor histories, oldest first."""

from __future__ import annotations

import numpy as np


class History:
    """A (length, *shape) float32 ring buffer; `push` overwrites the oldest reading."""

    def __init__(self, length: int, shape: tuple[int, ...]) -> None:
        self.buffer = np.zeros((length, *shape), dtype=np.float32)
        self._next = 0  # the slot the next reading goes to: the oldest one

    def fill(self, reading: np.ndarray) -> None:
        """Set every slot to `reading` (at reset: no older readings exist)."""
        self.buffer[:] = reading
        self._next = 0

    def push(self, reading: np.ndarray) -> None:
        self.buffer[self._next] = reading
        self._next = (self._next + 1) % len(self.buffer)

    def array(self) -> np.ndarray:
        """A (length, *shape) copy, oldest reading first."""
        k = self._next
        return self.buffer.copy() if k == 0 else np.concatenate([self.buffer[k:], self.buffer[:k]])
