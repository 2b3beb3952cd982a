"""Crash-safe file writing: the one atomic write, fsync of a file and of its folder, and the writer lock.

:func:`atomic_write` is how every whole file of the package is put in place (a new
participant file, a rewrite without dropped objects, a rescue file, the undo journal,
schedules, exports and analysis reports, calibration and power outputs, screenshots)::

    write   <tmp>                      the whole new content, beside <file>
    fsync   <tmp>
    rename  <tmp> -> <file>            os.replace (atomic on POSIX); or, never to replace
                                       a file, os.link (fails if <file> exists)
    fsync   the folder                 makes the rename durable

so a reader or a crash sees the old file or the new one, never half of one.  (A trial's
commit into an existing participant file is made in place under an undo journal,
:mod:`softnash_study.storage.journal`.)  Writers of one participant file are serialised
by ``<file>.lock`` (``fcntl.flock``).
"""

from __future__ import annotations

import errno
import fcntl
import os
import tempfile
import threading
import time as _time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Optional, Union

from softnash_study.errors import StorageError


PathLike = Union[str, "os.PathLike[str]"]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def tmp_path(path: PathLike) -> Path:
    """The ``<file>.tmp`` a commit writes before renaming it over ``<file>``."""
    p = Path(path)
    return p.with_name(p.name + ".tmp")


def lock_path(path: PathLike) -> Path:
    """The ``<file>.lock`` that serialises writers of ``<file>``."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
    fd = os.open(folder, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _unlink_quiet(path: Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


class FolderSyncError(OSError):
    """The new file is in place, but its folder could not be fsynced (the rename may not survive a power cut)."""


def _umask() -> int:
    """The process's umask (read from /proc where it can be, without changing it; else set and restored)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _new_tmp(path: Path) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(name)


def _link_new(tmp: Path, path: Path) -> None:
    """Put ``tmp`` at ``path`` only if ``path`` does not exist (FileExistsError otherwise)."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise
    except OSError:  # no hard links on this file system: check, then rename
        if path.exists():
            raise FileExistsError(errno.EEXIST, "File exists", str(path)) from None
        os.replace(tmp, path)
    else:
        _unlink_quiet(tmp)


def atomic_write(path: PathLike, write: Callable[[Path], None], *, tmp: Optional[PathLike] = None,
                 overwrite: bool = True, mode: Optional[int] = None) -> Path:
    """Put a complete new ``path`` in place, or leave ``path`` as it was; returns ``path``.

    ``write(tmp)`` writes the whole content to the temporary file ``tmp`` and closes it:
    by default a new unique ``.<name>.<8 random characters>.tmp`` beside ``path``, which gets a normal new file's
    mode (``0666`` less the umask; ``mode`` sets other permission bits); a caller that holds the
    file's lock may name its own (storage: ``<file>.tmp``, replaced if stale; the display:
    a name ending in ``.png``).  Then ``tmp`` is fsynced and renamed over ``path``
    (``overwrite``) or hard-linked to it, which fails with :class:`FileExistsError` rather
    than replace a file created meanwhile; then the folder is fsynced.

    Any exception before the rename removes ``tmp`` and propagates, ``path`` untouched.
    A failed fsync of the folder raises :class:`FolderSyncError` (``path`` is new).
    """
    path = Path(path)
    if tmp is None:
        tmp = _new_tmp(path)
        if mode is None:
            mode = 0o666 & ~_umask()  # mkstemp makes 0600
    else:
        tmp = Path(tmp)
        _unlink_quiet(tmp)
    try:
        write(tmp)
        if mode is not None:
            os.chmod(tmp, mode)
        _fsync_file(tmp)
        if overwrite:
            os.replace(tmp, path)
        else:
            _link_new(tmp, path)
    except BaseException:
        _unlink_quiet(tmp)
        raise
    try:
        _fsync_dir(path.parent)
    except OSError as exc:
        raise FolderSyncError(exc.errno, f"cannot sync the folder {path.parent} ({_one_line(exc)})") from None
    return path


def atomic_write_text(path: PathLike, text: str) -> Path:
    """:func:`atomic_write` of ``text`` (UTF-8, newlines as given), creating the folder if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: Path) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)

    return atomic_write(path, write)


def atomic_write_figure(fig, path: PathLike, **savefig_kw) -> Path:
    """:func:`atomic_write` of a matplotlib figure, in the format its suffix names (``.png``, ``.pdf``, ``.svg``)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, **savefig_kw))


_HELD: dict[tuple[str, int], list] = {}
_HELD_GUARD = threading.Lock()


@contextmanager
def participant_lock(path: PathLike, *, timeout_s: float = 0.0) -> Iterator[None]:
    """Hold the writer lock of a participant file (``<file>.lock``, ``fcntl.flock``).

    Every commit takes it; a session runner may hold it for a whole session so that a
    second session of the same participant is refused at once.  Re-entrant within
    one thread.  Raises :class:`StorageError` when another process (or thread) holds
    it for longer than ``timeout_s``.  The kernel releases it when the holder dies,
    so a crash never leaves the file locked; the lock file is removed on release.  The
    lock file names its holder (:func:`lock_holder`).
    """
    path = Path(path)
    ident = (os.path.abspath(path), threading.get_ident())
    with _HELD_GUARD:
        held = _HELD.get(ident)
        if held is not None:
            held[1] += 1
    if held is not None:
        try:
            yield
        finally:
            with _HELD_GUARD:
                held[1] -= 1
        return
    lp = lock_path(path)
    deadline = _time.monotonic() + timeout_s
    while True:
        try:
            fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StorageError(f"{path}: cannot create the lock file {lp.name} ({_one_line(exc)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            if _time.monotonic() >= deadline:
                raise StorageError(f"{path}: another process is writing this participant file") from None
            _time.sleep(0.02)
            continue
        # the holder before us may have unlinked the lock file: lock the file the path names
        st = os.fstat(fd)
        try:
            st2 = os.stat(lp)
        except FileNotFoundError:
            os.close(fd)
            continue
        if (st.st_dev, st.st_ino) != (st2.st_dev, st2.st_ino):
            os.close(fd)
            continue
        break
    _write_holder(fd)
    entry = [fd, 1]
    with _HELD_GUARD:
        _HELD[ident] = entry
    try:
        yield
    finally:
        with _HELD_GUARD:
            entry[1] -= 1
            if entry[1] == 0:
                del _HELD[ident]
                _unlink_quiet(lp)
                os.close(fd)


def _write_holder(fd: int) -> None:
    """Record who holds the lock (``<pid> <ISO time>``) in the lock file, for :func:`lock_holder`."""
    from softnash_study.clock import now_iso

    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {now_iso()}\n".encode(), 0)
    except OSError:  # a full disk: the lock holds all the same, only its holder is not named
        pass


def lock_holder(path: PathLike) -> "tuple[int, str] | None":
    """``(pid, 'HH:MM')`` of the process holding ``path``'s writer lock, from its lock
    file; None when there is no lock file or it names nobody.  (The lock itself, not
    this record, decides who may write: a stale record of a dead process may remain.)"""
    try:
        text = lock_path(path).read_text().split()
        return int(text[0]), text[1][11:16]
    except (OSError, ValueError, IndexError):
        return None
