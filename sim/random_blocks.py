"""Standard normal draws handed out one row at a time but drawn in blocks: one generator call per
256 samples instead of one or more per sample (the SITL draws some every 4 ms sensor period)."""
from __future__ import annotations

import numpy as np

__all__ = ["NormalBlocks"]


class NormalBlocks:
    """Rows of ``width`` independent N(0, 1) draws, each multiplied by ``scale`` (a number or a
    (width,) array), from ``rng`` in blocks of ``rows``. The sequence of rows depends only on the
    generator's state, not on the block size's relation to the caller's pace."""

    def __init__(self, rng: np.random.Generator, width: int, scale=1.0, rows: int = 256):
        self._rng = rng
        self._shape = (rows, width)
        self._scale = scale
        self._block = np.zeros((0, width))
        self._row = 0

    def next(self) -> np.ndarray:
        """(width,) the next row (a view into the block: copy it to keep it past the next call)."""
        if self._row >= len(self._block):
            self._block = self._rng.standard_normal(self._shape) * self._scale
            self._row = 0
        self._row += 1
        return self._block[self._row - 1]
