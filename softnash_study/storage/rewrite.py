"""A commit that frees space: the participant file rewritten object by object without some of them.

Used when a commit drops HDF5 objects (an incomplete attempt replaced without keeping it):
deleting them in place would leave their space unused in the file, so the file is copied
into ``<file>.tmp`` without them, the commit applied to the copy, and the copy renamed
over the file (:func:`~softnash_study.storage.atomic.atomic_write`).  Its cost grows with
the file; ordinary commits are in place (:mod:`~softnash_study.storage.journal`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import h5py

from softnash_study.errors import StorageError
from softnash_study.storage.atomic import FolderSyncError, _one_line, atomic_write, tmp_path


def _copy_except(src: h5py.Group, dst: h5py.Group, drop: set[str]) -> None:
    """Copy every object of ``src`` into ``dst`` except the HDF5 paths in ``drop`` (and what is below them)."""
    for name, obj in src.items():
        full = obj.name
        if full in drop:
            continue
        if isinstance(obj, h5py.Group) and any(d.startswith(full + "/") for d in drop):
            sub = dst.create_group(name)
            for k, v in obj.attrs.items():
                sub.attrs[k] = v
            _copy_except(obj, sub, drop)
        else:
            src.copy(obj, dst, name=name)


def rewrite_without(path: Path, apply: Callable[[h5py.File], None], dropped: set[str]) -> None:
    """Rewrite ``path`` without the HDF5 paths ``dropped``, ``apply`` the commit to the copy and rename
    it over the file; the caller holds the writer lock."""
    def write(tmp: Path) -> None:
        with h5py.File(path, "r") as src, h5py.File(tmp, "w") as dst:
            for k, v in src.attrs.items():
                dst.attrs[k] = v
            _copy_except(src, dst, dropped)
            apply(dst)
            dst.flush()

    try:  # a stale <file>.tmp of a crashed commit is replaced (we hold the lock: nobody else writes it)
        atomic_write(path, write, tmp=tmp_path(path))
    except FolderSyncError as exc:
        raise StorageError(f"{path}: committed, but the folder could not be synced ({_one_line(exc)})") from None
