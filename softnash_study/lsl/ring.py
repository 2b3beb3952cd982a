"""A single-writer, single-reader ring of sample rows in shared memory (servo -> LSL process).

The display feed (``display/feed.py``) shares only the *latest* frame through a
seqlock; a stream must deliver *every* sample, so this is a ring of ``capacity``
rows of ``width`` float64 values plus one ``uint64`` counter ``c`` (rows written so far)::

    writer:  copy rows into slots (c .. c+n-1) mod capacity ; c <- c + n
    reader:  c1 <- c ; copy slots (last .. c1-1) mod capacity ; c2 <- c
             rows older than c2 - capacity may have been overwritten while copying: dropped, counted lost

The writer never waits, locks or allocates (slice copies into preallocated views).
Ordering: x86-64 keeps stores in program order, so the reader never sees ``c``
before the rows it counts.  The reader polls (every few ms); with the default
capacity of 16,384 rows it may fall 16 s behind a 1 kHz writer before a row is lost.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Sequence

import numpy as np

from softnash_study.display.feed import Segment
from softnash_study.errors import InputError

HEADER_BYTES = 64  # the counter, padded to a cache line


class RingRead(NamedTuple):
    rows: np.ndarray  # (n, width) copies, oldest first
    next_index: int  # the row count to pass to the next read
    lost: int  # rows overwritten before they could be read


class SampleRing:
    """``capacity`` rows of ``width`` float64 in one shared-memory segment.

    Create it on the writer's side with ``SampleRing(width=..., capacity=...)``;
    attach in the reader's process with ``SampleRing(width=..., capacity=..., name=ring.name)``.
    """

    def __init__(self, *, width: int, capacity: int = 16384, name: Optional[str] = None):
        if width < 1 or capacity < 2:
            raise InputError(f"sample ring: width must be >= 1 and capacity >= 2, got {width} and {capacity}")
        self.width, self.capacity = int(width), int(capacity)
        self._seg = Segment(HEADER_BYTES + 8 * self.width * self.capacity, name)
        buf = self._seg.shm.buf
        self._count = buf[0:8].cast("Q")
        self._data = np.ndarray((self.capacity, self.width), dtype=np.float64, buffer=buf, offset=HEADER_BYTES)

    @property
    def name(self) -> str:
        return self._seg.name

    @property
    def written(self) -> int:
        """Rows written so far."""
        return int(self._count[0])

    # ------------------------------------------------------------------ writer
    def write_columns(self, columns: Sequence[np.ndarray], k0: int, k1: int) -> None:
        """Append rows ``k0 .. k1-1`` built from ``columns`` (each (N,) or (N, w)), in column order.

        The widths of the columns must add up to ``width``.  ``k1 - k0`` must not
        exceed ``capacity``.
        """
        n = k1 - k0
        if n <= 0:
            return
        c = self._count[0]
        i = c % self.capacity
        first = min(n, self.capacity - i)
        self._fill(columns, k0, k0 + first, i)
        if first < n:
            self._fill(columns, k0 + first, k1, 0)
        self._count[0] = c + n

    def _fill(self, columns: Sequence[np.ndarray], a: int, b: int, slot: int) -> None:
        j = 0
        dst = self._data[slot:slot + (b - a)]
        for col in columns:
            if col.ndim == 1:
                dst[:, j] = col[a:b]
                j += 1
            else:
                w = col.shape[1]
                dst[:, j:j + w] = col[a:b]
                j += w

    # ------------------------------------------------------------------ reader
    def read_new(self, last: int) -> RingRead:
        """Copy every row written since row count ``last``."""
        c1 = int(self._count[0])
        lost = 0
        if c1 - last > self.capacity:
            lost = c1 - last - self.capacity
            last = c1 - self.capacity
        n = c1 - last
        if n <= 0:
            return RingRead(np.empty((0, self.width)), c1, 0)
        idx = (np.arange(last, c1) % self.capacity)
        rows = self._data[idx]  # fancy indexing copies
        c2 = int(self._count[0])
        overwritten = c2 - self.capacity - last  # rows [last, c2 - capacity) may be torn
        if overwritten > 0:
            rows = rows[overwritten:]
            lost += overwritten
        return RingRead(rows, c1, lost)

    def close(self) -> None:
        self._count.release()
        self._data = None  # type: ignore[assignment]
        self._seg.close()
