"""Rows of numbers appended one at a time over a long run, kept in one growing array.

A Python tuple of four floats costs about 190 bytes; a fastslam_node run at 30 scans/s kept two
per scan (its trajectory and the scan's place on the particle lineage) and grew by some
0.7 MB a minute for them alone. A :class:`RowLog` keeps 8 bytes per value, grows by doubling
(amortised O(1) per row), and hands out its rows as one array without converting a list.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np


class RowLog:
    """A growing (n, width) float64 table."""

    def __init__(self, width: int, capacity: int = 1024) -> None:
        self.width = int(width)
        self._capacity = max(1, int(capacity))
        self._data = np.empty((self._capacity, self.width), dtype=np.float64)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, key: int | slice) -> np.ndarray:
        """Rows as of :meth:`array` (``log[-1]`` is the newest)."""
        return self.array()[key]

    def append(self, row: Iterable[float]) -> None:
        """Add one row of ``width`` values (ValueError if it has another length)."""
        values = tuple(row)
        if len(values) != self.width:
            msg = f'a row of {len(values)} values for a table {self.width} wide'
            raise ValueError(msg)
        if self._n == len(self._data):
            grown = np.empty((2 * len(self._data), self.width), dtype=np.float64)
            grown[:self._n] = self._data[:self._n]
            self._data = grown
        self._data[self._n] = values
        self._n += 1

    def array(self) -> np.ndarray:
        """The rows so far, (n, width), read-only. Later appends do not change it."""
        view = self._data[:self._n]
        view.flags.writeable = False
        return view

    def clear(self) -> None:
        self._data = np.empty((self._capacity, self.width), dtype=np.float64)
        self._n = 0

    @property
    def nbytes(self) -> int:
        """Bytes held (the allocated table, of which len(self) rows are used)."""
        return int(self._data.nbytes)
