"""A trial's sample chunks filtered ahead of its commit, byte for byte as HDF5 filters them.

Compressing a 60 s trial's samples (11 MB at 1 kHz) with gzip is most of a commit's time.
The samples are final when the trial ends, so :func:`prepare_commit` filters their chunks
at once in background threads (``zlib`` releases the GIL, so two cores share the work)
while the session reports the trial; the commit then stores the filtered chunks as they
are (``write_direct_chunk``) into ordinary chunked datasets with the same filter pipeline,
inside the same journaled commit.  Readers (h5py, h5dump, MATLAB, R) see a standard HDF5
gzip dataset: what HDF5 would have written.  This moves the compression, it does not
remove it: :attr:`PreparedSamples.seconds` is its time.

The pipeline of a sample dataset (:func:`~softnash_study.storage.layout._filters`),
applied in this order on write (HDF5 reverses it on read), as the HDF5 sources define
each filter (``H5Zshuffle.c``, ``H5Zdeflate.c``, ``H5Zfletcher32.c``, ``H5checksum.c``):

1. shuffle (filter 2): for ``n`` elements of ``s`` bytes, byte ``j`` of element ``i``
   moves to position ``j n + i`` (bytes past the last whole element stay in place);
2. deflate (filter 1): ``compress2`` at the stored level, i.e. a zlib stream
   (:func:`zlib.compress`);
3. fletcher32 (filter 3): the data followed by its checksum, little-endian, over the
   16-bit big-endian words ``w_0 .. w_{m-1}`` of the data (an odd last byte ``b`` is the
   word ``b << 8``)::

       c1 = F(sum_i w_i),   c2 = F(sum_i (m - i) w_i),   checksum = c2 << 16 | c1
       F(x) = 0 if x == 0, else 1 + (x - 1) mod 65535

   (the C code folds its sums ``x -> (x & 0xffff) + (x >> 16)``, which keeps ``x mod
   65535`` and never makes a positive sum 0, so it ends in ``1 .. 65535`` for data that
   is not all zeros).

A chunk at the end of a dataset is filtered whole, its rows past the dataset's end
zeros (HDF5's default fill value), as HDF5 does.  Filters this module does not produce
(lzf), an uncompressed file (nothing worth moving) or a preparation that failed leave the
commit to write the samples itself.
"""

from __future__ import annotations

import os
import threading
import time
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple, Optional

import h5py
import numpy as np

from softnash_study.errors import SoftNashError
from softnash_study.storage.checks import _check_record
from softnash_study.storage.layout import AUTO, ALL_FIELDS, _chunk_rows, _file_filters
from softnash_study.storage.verify import _open_read

#: threads that filter a trial's chunks: the machine's cores but one (left to the session's own
#: threads: the device's idle service, the main thread), at least 1 and at most 2
WORKERS = max(1, min(2, (os.cpu_count() or 1) - 1))
#: words the checksum sums at a time (its int64 sums stay below 2**16 * _BLOCK**2 / 2 < 2**63)
_BLOCK = 1 << 20
_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """The process's filter threads, started once (not per trial: starting threads at the end of
    every trial competed for the cores with the session's own threads)."""
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="chunk-filter")
        return pool


class Pipeline(NamedTuple):
    """The filters of a sample dataset that this module can apply (h5py's keyword arguments)."""

    shuffle: bool
    level: Optional[int]  # deflate level, None: no deflate
    fletcher32: bool

    @classmethod
    def of(cls, filters: dict[str, Any]) -> Optional["Pipeline"]:
        """The pipeline of ``filters`` (from ``layout._filters``); None for one it cannot apply (lzf)."""
        comp = filters.get("compression")
        if comp not in (None, "gzip") or set(filters) - {"compression", "compression_opts", "shuffle", "fletcher32"}:
            return None
        return cls(bool(filters.get("shuffle", False)), int(filters["compression_opts"]) if comp else None,
                   bool(filters.get("fletcher32", False)))


def shuffle(raw: bytes, itemsize: int) -> bytes:
    """HDF5's shuffle filter: byte ``j`` of element ``i`` (of ``n``) to position ``j n + i``."""
    n = len(raw) // itemsize
    if itemsize <= 1 or n <= 1:
        return bytes(raw)
    whole = np.frombuffer(raw, dtype=np.uint8, count=n * itemsize).reshape(n, itemsize)
    return np.ascontiguousarray(whole.T).tobytes() + bytes(raw[n * itemsize:])


def fletcher32(data: bytes) -> int:
    """HDF5's Fletcher-32 checksum of ``data`` (module docstring: ``c2 << 16 | c1``)."""
    if len(data) == 0:
        return 0
    w = np.frombuffer(data, dtype=">u2", count=len(data) // 2).astype(np.int64)
    if len(data) % 2:
        w = np.append(w, np.int64(data[-1]) << 8)
    m = len(w)
    s1 = s2 = 0
    for o in range(0, m, _BLOCK):
        b = w[o:o + _BLOCK]
        b1 = int(b.sum())
        # sum over the block of (m - i) w_i = (m - o - len(b)) * b1 + sum_j (len(b) - j) w_{o+j}
        s2 += (m - o - len(b)) * b1 + int(np.dot(np.arange(len(b), 0, -1, dtype=np.int64), b))
        s1 += b1

    def fold(x: int) -> int:
        return 0 if x == 0 else 1 + (x - 1) % 65535

    return (fold(s2) << 16) | fold(s1)


def filter_chunk(block: np.ndarray, pipe: Pipeline) -> bytes:
    """One whole chunk (C order) through the pipeline: the bytes HDF5 stores for it."""
    raw = np.ascontiguousarray(block).tobytes()
    if pipe.shuffle:
        raw = shuffle(raw, block.dtype.itemsize)
    if pipe.level is not None:
        raw = zlib.compress(raw, pipe.level)
    if pipe.fletcher32:
        raw += fletcher32(raw).to_bytes(4, "little")
    return raw


def _chunk_blocks(arr: np.ndarray, rows: int):
    """``(row offset, whole chunk)`` of every chunk of ``arr``; the last padded with zeros."""
    n = arr.shape[0]
    for r0 in range(0, n, rows):
        block = arr[r0:r0 + rows]
        if block.shape[0] < rows:
            pad = np.zeros((rows,) + arr.shape[1:], dtype=arr.dtype)
            pad[:block.shape[0]] = block
            block = pad
        yield r0, block


class PreparedSamples:
    """A trial's sample chunks being filtered in background threads (:func:`prepare_samples`)."""

    def __init__(self, arrays: dict[str, np.ndarray], filters: dict[str, Any], pipe: Pipeline):
        self.arrays = arrays  # the record's own arrays (identity is checked at the commit)
        self.filters = dict(filters)
        self.pipe = pipe
        self.rows: dict[str, int] = {}
        self.futures: dict[str, list[tuple[int, Future]]] = {}
        self.started = time.perf_counter()
        self._done_at = self.started

    def _mark_done(self, _future: Future) -> None:
        self._done_at = max(self._done_at, time.perf_counter())

    def wait(self) -> None:
        """Until every chunk is filtered (or failed)."""
        for chunks in self.futures.values():
            for _, fut in chunks:
                fut.exception()

    @property
    def seconds(self) -> float:
        """Wall time from the start to the last chunk filtered (after :meth:`wait`)."""
        self.wait()
        return self._done_at - self.started

    def chunks(self, name: str, arr: np.ndarray, rows: int,
               filters: dict[str, Any]) -> Optional[list[tuple[int, bytes]]]:
        """The filtered chunks of dataset ``name`` if they are of this very array, chunking and
        filters; None otherwise (or if filtering failed): the commit then writes ``arr`` itself."""
        if self.arrays.get(name) is not arr or self.rows.get(name) != rows or filters != self.filters:
            return None
        out = []
        for r0, fut in self.futures[name]:
            if fut.exception() is not None:
                return None
            out.append((r0, fut.result()))
        return out


def prepare_samples(arrays: dict[str, np.ndarray], filters: dict[str, Any], *,
                    workers: Optional[int] = None) -> Optional[PreparedSamples]:
    """Start filtering the chunks of ``arrays`` (a record's checked samples) for datasets with
    ``filters`` in ``workers`` threads (default :data:`WORKERS`); None when there is nothing to
    gain: filters this module cannot apply (lzf), or no compression (HDF5's checksum in C costs
    less than the threads' numpy checksum, benchmarks/bench_commit.py)."""
    pipe = Pipeline.of(filters)
    if pipe is None or pipe.level is None:
        return None
    prep = PreparedSamples(arrays, filters, pipe)
    pool = _pool(max(1, WORKERS if workers is None else workers))
    for name, arr in arrays.items():
        if arr.shape[0] == 0:
            continue
        trailing = ALL_FIELDS[name][0]
        rows = _chunk_rows(arr.shape[0], arr.itemsize * int(np.prod(trailing, dtype=np.int64)))
        prep.rows[name] = rows
        prep.futures[name] = [(r0, pool.submit(filter_chunk, block, pipe)) for r0, block in _chunk_blocks(arr, rows)]
        for _, fut in prep.futures[name]:
            fut.add_done_callback(prep._mark_done)
    return prep


def prepare_commit(path: Path, record) -> Optional[PreparedSamples]:
    """Start filtering ``record``'s samples for a commit into the participant file ``path``
    (its own compression, as ``compression="auto"`` commits use).  Pass the result to
    :func:`~softnash_study.storage.commit_trial` or ``commit_practice`` (``prepared=``) and
    do not change the record's samples meanwhile.  None when there is nothing to prepare
    (an unreadable file, lzf, a record the commit will refuse): the commit then does it all."""
    try:
        arrays = _check_record(record)
        with _open_read(Path(path)) as f:
            filters = _file_filters(f, AUTO, None)
    except (SoftNashError, OSError, ValueError, KeyError):
        return None
    return prepare_samples(arrays, filters)


def write_chunks(d: h5py.Dataset, chunks: list[tuple[int, bytes]]) -> None:
    """Store filtered chunks into ``d`` as they are (all filters applied: mask 0)."""
    tail = (0,) * (d.ndim - 1)
    for r0, data in chunks:
        d.id.write_direct_chunk((r0,) + tail, data, filter_mask=0)
