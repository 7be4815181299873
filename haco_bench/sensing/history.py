"""Fixed-length sensor histories, oldest first."""

from __future__ import annotations

import numpy as np


class History:
    """A (length, *shape) float32 buffer; `push` drops the oldest reading."""

    def __init__(self, length: int, shape: tuple[int, ...]) -> None:
        self.buffer = np.zeros((length, *shape), dtype=np.float32)

    def fill(self, reading: np.ndarray) -> None:
        """Set every slot to `reading` (at reset: no older readings exist)."""
        self.buffer[:] = reading

    def push(self, reading: np.ndarray) -> None:
        self.buffer[:-1] = self.buffer[1:]
        self.buffer[-1] = reading

    def array(self) -> np.ndarray:
        return self.buffer.copy()
