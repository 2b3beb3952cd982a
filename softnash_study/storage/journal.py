"""Commits in place with an undo journal: a commit's cost does not grow with the file.

A commit opens the participant file through :class:`OverlayFile`, a file object
given to h5py (its ``fileobj`` driver), that splits every write at the file's size
when the commit started, its *boundary* ``b``:

- bytes at or beyond ``b`` (the new trial's chunks, new object headers: HDF5
  allocates new objects at the end of the file) go straight to the file.  Nothing
  committed refers to them until the commit's last step, so a crash there leaves
  only unreferenced bytes after the end of the committed file;
- bytes below ``b`` (the superblock's end-of-file address, the changed group and
  heap blocks: a few kB) are held in memory, page by page, until h5py has closed
  the file.

Then, with the file locked against readers::

    fsync  <file>                                   the appended bytes are on disk
    write  <file>.journal.tmp: b + the OLD bytes of every held page, sha256; fsync
    rename <file>.journal.tmp -> <file>.journal; fsync the folder
    write  the held pages into <file>; fsync
    unlink <file>.journal; fsync the folder          <- the commit point

so a commit costs the trial's own bytes plus a few pages, whatever the file's size.
Before the journal is renamed into place the committed bytes are untouched; after
it, the journal can restore them: :func:`roll_back` writes the old pages back and
truncates the file to ``b``.  The next writer does that (under the writer lock);
a reader that finds a journal while it holds the file's shared lock knows its writer
died inside the commit, and reads the file as it was before it
(:class:`RolledBackView`) without writing anything.

At the start a commit also writes ``<file>.journal`` holding only ``b`` (an
*intent*): a commit that fails or dies before its undo journal exists is undone by
truncating the file to ``b`` (its bytes below ``b`` were never written).
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import os
import struct
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Optional

import h5py

from softnash_study.storage.atomic import _fsync_dir, atomic_write

PAGE = 4096
MAGIC_INTENT = b"SNJRNL-I"
MAGIC_UNDO = b"SNJRNL-U"
_HEAD = struct.Struct("<8sQQ")  # magic, boundary, number of pages
_PAGE = struct.Struct("<QI")  # offset, length


def journal_path(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


class OverlayFile(io.RawIOBase):
    """A read-write view of an open file for h5py: writes below ``boundary`` are held
    in memory (page by page) and read back from there; the rest goes to the file.

    A write to the file that fails (a full disk) is never reported to HDF5, whose
    error paths through a Python file object are not safe: it is kept in memory like
    every later write, ``failed`` holds the error, and the commit raises it once h5py
    has closed the file (the commit is then rolled back).
    """

    def __init__(self, fh, boundary: int):
        super().__init__()
        self.fh = fh
        self.boundary = boundary
        self.pages: dict[int, bytearray] = {}  # below the boundary: journaled at the end
        self.spill: dict[int, bytearray] = {}  # after a failed write: everything, never written
        self.failed: Optional[OSError] = None
        self.pos = 0
        self.end = 0

    # -- io protocol used by h5py's fileobj driver
    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 0:
            self.pos = offset
        elif whence == 1:
            self.pos += offset
        else:
            self.pos = self.size() + offset
        return self.pos

    def tell(self) -> int:
        return self.pos

    def size(self) -> int:
        return max(os.fstat(self.fh.fileno()).st_size, self.end if self.spill else 0)

    def _put(self, store: dict[int, bytearray], start: int, data, limit: Optional[int]) -> None:
        """Copy ``data`` (at ``start``) into the pages of ``store``, loading each page from the file first."""
        end = start + len(data)
        for k in range(start // PAGE, (end - 1) // PAGE + 1):
            page = store.get(k)
            if page is None:
                size = PAGE if limit is None else min(PAGE, limit - k * PAGE)
                page = bytearray(self._read(k * PAGE, size).ljust(size, b"\0"))
                store[k] = page
            lo, hi = max(start, k * PAGE), min(end, k * PAGE + len(page))
            page[lo - k * PAGE:hi - k * PAGE] = data[lo - start:hi - start]

    def _read(self, offset: int, n: int) -> bytes:
        """``n`` bytes at ``offset`` as this commit sees them (file, then held pages, then spilled ones)."""
        buf = bytearray(os.pread(self.fh.fileno(), n, offset))
        if self.spill:
            buf = buf.ljust(max(0, min(n, self.end - offset)), b"\0")
        end = offset + len(buf)
        for store in (self.pages, self.spill):
            for k in range(offset // PAGE, (end - 1) // PAGE + 1) if store and end > offset else ():
                page = store.get(k)
                if page is not None:
                    lo, hi = max(offset, k * PAGE), min(end, k * PAGE + len(page))
                    if lo < hi:
                        buf[lo - offset:hi - offset] = page[lo - k * PAGE:hi - k * PAGE]
        return bytes(buf)

    def readinto(self, buf) -> int:
        view = memoryview(buf).cast("B")
        data = self._read(self.pos, len(view))
        view[:len(data)] = data
        self.pos += len(data)
        return len(data)

    def _pwrite_all(self, data, offset: int) -> None:
        while len(data):
            n = os.pwrite(self.fh.fileno(), data, offset)
            data, offset = data[n:], offset + n

    def write(self, buf) -> int:
        data = memoryview(buf).cast("B")
        n = len(data)
        start, end = self.pos, self.pos + n
        if self.failed is not None:
            self._put(self.spill, start, data, None)
        else:
            if start < self.boundary:
                cut = min(end, self.boundary)
                self._put(self.pages, start, data[:cut - start], self.boundary)
                data, start = data[cut - start:], cut
            if len(data):
                try:
                    self._pwrite_all(data, start)
                except OSError as exc:
                    self.failed = exc
                    self._put(self.spill, start, data, None)
        self.pos = end
        self.end = max(self.end, end)
        return n

    def truncate(self, size: Optional[int] = None) -> int:
        size = self.pos if size is None else size
        if self.failed is None:
            try:  # never cut committed bytes (HDF5 reads files longer than their end-of-file address)
                self.fh.truncate(max(size, self.boundary))
            except OSError as exc:
                self.failed = exc
        self.end = max(self.end, size) if self.spill else self.end
        return size

    def flush(self) -> None:
        pass

    # -- the commit's end
    def held(self) -> list[tuple[int, bytes]]:
        return [(k * PAGE, bytes(self.pages[k])) for k in sorted(self.pages)]


class RolledBackView(io.RawIOBase):
    """A read-only view of a file as it was before a commit that died after writing its
    undo journal: the journal's old pages over the file, cut at the boundary."""

    def __init__(self, fh, boundary: int, pages: list[tuple[int, bytes]]):
        super().__init__()
        self.fh, self.boundary, self.old, self.pos = fh, boundary, pages, 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = 0) -> int:
        self.pos = offset if whence == 0 else self.pos + offset if whence == 1 else self.boundary + offset
        return self.pos

    def tell(self) -> int:
        return self.pos

    def readinto(self, buf) -> int:
        view = memoryview(buf).cast("B")
        want = max(0, min(len(view), self.boundary - self.pos))
        data = os.pread(self.fh.fileno(), want, self.pos)
        got = len(data)
        view[:got] = data
        end = self.pos + got
        for off, page in self.old:
            lo, hi = max(self.pos, off), min(end, off + len(page))
            if lo < hi:
                view[lo - self.pos:hi - self.pos] = page[lo - off:hi - off]
        self.pos = end
        return got


# --------------------------------------------------------------------------- journal files


def write_intent(path: Path, boundary: int) -> None:
    """``<file>.journal`` holding only the boundary (no fsync: losing it loses nothing)."""
    with open(journal_path(path), "wb") as fh:
        fh.write(_HEAD.pack(MAGIC_INTENT, boundary, 0))


def write_undo(path: Path, boundary: int, old_pages: list[tuple[int, bytes]]) -> None:
    """The undo journal, durable and complete before any committed byte is overwritten."""
    jp = journal_path(path)

    def write(tmp: Path) -> None:
        h = hashlib.sha256()
        with open(tmp, "wb") as fh:
            head = _HEAD.pack(MAGIC_UNDO, boundary, len(old_pages))
            fh.write(head)
            h.update(head)
            for off, data in old_pages:
                rec = _PAGE.pack(off, len(data)) + data
                fh.write(rec)
                h.update(rec)
            fh.write(h.digest())

    # <journal>.tmp, not a unique name: roll_back removes a stale one
    atomic_write(jp, write, tmp=jp.with_name(jp.name + ".tmp"))


def read_journal(path: Path) -> Optional[tuple[str, int, list[tuple[int, bytes]]]]:
    """``('intent'|'undo', boundary, old pages)``; None when there is no journal or
    only a partly written intent (nothing of the file was touched then)."""
    try:
        raw = journal_path(path).read_bytes()
    except FileNotFoundError:
        return None
    if len(raw) < _HEAD.size:
        return None
    magic, boundary, count = _HEAD.unpack_from(raw)
    if magic == MAGIC_INTENT:
        return "intent", boundary, []
    if magic != MAGIC_UNDO or hashlib.sha256(raw[:-32]).digest() != raw[-32:]:
        # an undo journal is renamed into place whole: a bad one is a damaged disk
        raise OSError(f"{journal_path(path).name} is damaged")
    pages, at = [], _HEAD.size
    for _ in range(count):
        off, n = _PAGE.unpack_from(raw, at)
        at += _PAGE.size
        pages.append((off, raw[at:at + n]))
        at += n
    return "undo", boundary, pages


@contextmanager
def file_lock(path: Path, kind: int, *, timeout_s: float) -> Iterator[int]:
    """``flock`` on the participant file itself: readers share it, a commit's last step
    (journal, overwrite, unlink) holds it exclusively.  Yields the open descriptor."""
    fd = os.open(path, os.O_RDWR if kind == fcntl.LOCK_EX else os.O_RDONLY)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(fd, kind | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"{path.name} is locked by another process") from None
                time.sleep(0.005)
        yield fd
    finally:
        os.close(fd)


def roll_back(path: Path) -> bool:
    """Undo a commit that did not reach its commit point (the caller holds the writer
    lock).  Returns True when something was undone."""
    jp = journal_path(path)
    tmp = jp.with_name(jp.name + ".tmp")
    with_tmp = tmp.exists()
    if with_tmp:
        os.unlink(tmp)
    j = read_journal(path) if jp.exists() else None
    if not jp.exists():
        return with_tmp
    if j is not None:
        kind, boundary, pages = j
        with file_lock(path, fcntl.LOCK_EX, timeout_s=30.0) as fd:
            for off, data in pages:
                os.pwrite(fd, data, off)
            if os.fstat(fd).st_size > boundary:
                os.ftruncate(fd, boundary)
            os.fsync(fd)
    os.unlink(jp)
    _fsync_dir(path.parent)
    return True


def finish(path: Path, overlay: OverlayFile) -> None:
    """The commit's last steps (see the module docstring); the caller holds the writer lock."""
    fd = overlay.fh.fileno()
    os.fsync(fd)
    held = overlay.held()
    with file_lock(path, fcntl.LOCK_EX, timeout_s=30.0):
        if held:
            old = [(off, os.pread(fd, len(data), off)) for off, data in held]
            write_undo(path, overlay.boundary, old)
            for off, data in held:
                os.pwrite(fd, data, off)
            os.fsync(fd)
        os.unlink(journal_path(path))
        _fsync_dir(path.parent)


def commit_in_place(path: Path, mutate: Callable[[h5py.File], None]) -> None:
    """Apply ``mutate`` to the participant file in place, atomically (module docstring).

    The caller holds the writer lock.  Any failure, a full disk included, undoes the
    commit: the committed bytes were never written, the appended ones are cut off.
    """
    roll_back(path)  # what a writer that died inside a commit left
    boundary = os.path.getsize(path)
    try:
        write_intent(path, boundary)
        with open(path, "r+b") as fh:
            overlay = OverlayFile(fh, boundary)
            with h5py.File(overlay, "r+") as f:
                mutate(f)
            if overlay.failed is not None:
                raise overlay.failed
            finish(path, overlay)
    except BaseException:
        roll_back(path)
        raise


@contextmanager
def open_snapshot(path: Path, *, timeout_s: float = 30.0) -> Iterator[h5py.File]:
    """Open the participant file read-only as last committed, holding its shared lock.

    A journal found under the shared lock belongs to a writer that died inside its
    commit's last step: the file is read as it was before that commit (the journal's
    old pages over it), and nothing is written.
    """
    with file_lock(path, fcntl.LOCK_SH, timeout_s=timeout_s) as fd:
        j = read_journal(path)
        if j is not None and j[0] == "undo":
            fh = os.fdopen(os.dup(fd), "rb")
            try:
                with h5py.File(RolledBackView(fh, j[1], j[2]), "r") as f:
                    yield f
            finally:
                fh.close()
        else:
            with h5py.File(path, "r") as f:
                yield f
