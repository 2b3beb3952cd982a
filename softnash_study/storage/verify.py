"""Opening a participant file for reading and checking its structure (``softnash verify`` and every read).
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Optional

import h5py

from softnash_study.errors import StorageError
from softnash_study.records import SAMPLE_FIELDS, SCHEMA_VERSION, trial_key
from softnash_study.storage.atomic import PathLike, _one_line, participant_lock
from softnash_study.storage.external import GROUP, external_problems
from softnash_study.storage.journal import journal_path, open_snapshot, roll_back
from softnash_study.storage.layout import (
    ABORTED_NAME, Event, HDF5_SIGNATURE, QUESTIONNAIRE_ATTRS, REQUIRED_ROOT_ATTRS, TRIAL_ATTRS, _py,
)


def is_hdf5(path: Path) -> bool:
    """True for a readable file that starts with the HDF5 signature."""
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == HDF5_SIGNATURE
    except OSError:
        return False


def _sniff_not_hdf5(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(8) != HDF5_SIGNATURE
    except OSError:
        return False


def _heal(path: Path) -> None:
    """Roll back a commit whose writer died inside it, when no writer holds the file now,
    so that other tools (HDFView, R) read the committed file too.  Without write access,
    or while a writer holds the lock (it rolls back itself), the file is read through the
    journal instead (:func:`journal.open_snapshot`) and nothing is written."""
    if not journal_path(path).exists():
        return
    try:
        with participant_lock(path, timeout_s=0.0):
            roll_back(path)
    except OSError:  # StorageError (a writer holds the lock), no permission, a read-only disk
        pass


@contextmanager
def _open_read(path: PathLike) -> Iterator[h5py.File]:
    """Open a participant file read-only, as last committed (:func:`journal.open_snapshot`:
    under its shared lock, never half a commit); any failure to open is a StorageError naming it."""
    path = Path(path)
    if not path.exists():
        raise StorageError(f"{path}: no such participant file")
    if path.is_dir():
        raise StorageError(f"{path}: is a folder, not a participant file")
    _heal(path)
    try:
        snapshot = open_snapshot(path)
        f = snapshot.__enter__()
    except TimeoutError as exc:
        raise StorageError(f"{path}: cannot be read now ({exc})") from None
    except (OSError, ValueError, RuntimeError) as exc:
        if _sniff_not_hdf5(path):
            raise StorageError(f"{path}: not a softnash participant file (not an HDF5 file)") from None
        raise StorageError(f"{path}: damaged HDF5 file ({_one_line(exc)})") from None
    try:
        yield f
    finally:
        try:
            snapshot.__exit__(None, None, None)
        except (OSError, RuntimeError):
            pass


def _trial_problems(g: h5py.Group, *, where: str, expect_key: Optional[str]) -> list[str]:
    """Layout problems of one trial group (attributes, sample datasets, units, lengths)."""
    keys = set(g.attrs.keys())
    missing = [a for a in TRIAL_ATTRS if a not in keys]
    if missing:
        return [f"damaged: {where} lacks attribute(s) {', '.join(missing)}"]
    out = []
    try:
        key = trial_key(int(g.attrs["trial_index"]), str(_py(g.attrs["mode"])))
        n = int(g.attrs["n_samples"])
    except (TypeError, ValueError):
        return [f"damaged: {where} has a malformed trial_index, mode or n_samples"]
    if expect_key is not None and key != expect_key:
        out.append(f"damaged: {where} holds trial {key}")
    present = set()
    for name, obj in g.items():
        if name == GROUP:
            out += external_problems(obj, where=where)
            continue
        if name == "questionnaires":
            if not isinstance(obj, h5py.Group):
                out.append(f"damaged: {where}/questionnaires is not a group")
                continue
            for qname, q in obj.items():
                if not isinstance(q, h5py.Dataset):
                    out.append(f"damaged: {where}/questionnaires/{qname} is not a dataset")
                    continue
                qkeys = set(q.attrs.keys())
                qmiss = [a for a in QUESTIONNAIRE_ATTRS if a not in qkeys]
                if qmiss:
                    out.append(f"damaged: {where}/questionnaires/{qname} lacks attribute(s) {', '.join(qmiss)}")
            continue
        if not isinstance(obj, h5py.Dataset):
            out.append(f"damaged: {where}/{name} is not a dataset")
            continue
        present.add(name)
        dkeys = set(obj.attrs.keys())
        if "unit" not in dkeys or "description" not in dkeys:
            out.append(f"damaged: {where}/{name} lacks its unit or description")
        shape = obj.shape
        if not shape or shape[0] != n:
            out.append(f"damaged: {where}/{name} has shape {shape}, expected {n} samples")
    out += [f"damaged: {where} lacks dataset {name}" for name in SAMPLE_FIELDS if name not in present]
    return out


def _structure_problems(f: h5py.File, *, deep: bool = True) -> list[str]:
    """Problems with the layout of an open file (names, attributes, shapes); empty when OK.

    ``deep=False`` checks the root, /protocol, /schedule, /events and that /trials is a
    group, not each trial (what a commit needs; cheap on large files).
    """
    a = f.attrs
    if "schema_version" not in a or "participant" not in a or "trials" not in f:
        return ["not a softnash participant file (no schema_version, participant or /trials)"]
    try:
        version = int(a["schema_version"])
    except (TypeError, ValueError):
        return ["damaged: schema_version is not an integer"]
    if version > SCHEMA_VERSION:
        return [f"written with schema_version {version}, newer than this software's {SCHEMA_VERSION}; "
                "update softnash-study"]
    out = [f"damaged: missing root attribute {k}" for k in REQUIRED_ROOT_ATTRS if k not in a]
    if "protocol" not in f or not isinstance(f["protocol"], h5py.Dataset):
        out.append("damaged: missing /protocol")
    sched = f.get("schedule")
    if not isinstance(sched, h5py.Group) or "mode" not in sched or "seed" not in sched:
        out.append("damaged: missing /schedule/mode or /schedule/seed")
    elif sched["mode"].shape != sched["seed"].shape:
        out.append("damaged: /schedule/mode and /schedule/seed differ in length")
    ev = f.get("events")
    if not isinstance(ev, h5py.Group) or any(k not in ev for k in Event._fields):
        out.append("damaged: missing /events datasets")
    elif len({ev[k].shape for k in Event._fields}) != 1:
        out.append("damaged: /events datasets differ in length")
    if not isinstance(f["trials"], h5py.Group):
        return out + ["damaged: /trials is not a group"]
    if not deep:
        return out
    for key, g in f["trials"].items():
        if not isinstance(g, h5py.Group):
            out.append(f"damaged: /trials/{key} is not a group")
            continue
        out += _trial_problems(g, where=f"/trials/{key}", expect_key=key)
    ab = f.get("aborted")
    if isinstance(ab, h5py.Group):
        for name, g in ab.items():
            m = ABORTED_NAME.match(name)
            if not isinstance(g, h5py.Group) or m is None:
                out.append(f"damaged: unexpected /aborted/{name}")
                continue
            out += _trial_problems(g, where=f"/aborted/{name}", expect_key=m.group("key"))
    from softnash_study.storage.procedure import practice_problems

    return out + practice_problems(f, _trial_problems)


def _check_structure(f: h5py.File, path: Path, *, deep: bool = True) -> None:
    problems = _structure_problems(f, deep=deep)
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise StorageError(f"{path}: {problems[0]}{more}")


def verify_file(path: PathLike) -> list[str]:
    """Check a participant file: its layout, and every dataset read in full so that
    the fletcher32 checksum of every chunk is verified.  Returns the problems found
    (one line each, naming the file); an empty list means the file is intact."""
    path = Path(path)
    try:
        with _open_read(path) as f:
            problems = [f"{path}: {p}" for p in _structure_problems(f)]
            bad: list[str] = []

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset):
                    try:
                        obj[()]
                    except (OSError, ValueError, RuntimeError) as exc:
                        bad.append(f"{path}: damaged: /{name} cannot be read ({_one_line(exc)})")
                try:
                    dict(obj.attrs)
                except (OSError, ValueError, RuntimeError) as exc:
                    bad.append(f"{path}: damaged: attributes of /{name} cannot be read ({_one_line(exc)})")

            try:
                f.visititems(visit)
            except (OSError, ValueError, RuntimeError) as exc:
                bad.append(f"{path}: damaged: cannot walk the file ({_one_line(exc)})")
            return problems + bad
    except StorageError as exc:
        return [str(exc)]


def verify_paths(paths: list[PathLike]) -> list[tuple[Path, list[str]]]:
    """:func:`verify_file` of each file of ``paths`` and of every ``*.h5`` in each folder (sorted),
    as (file, problems); a path that does not exist, or a folder without ``*.h5``, is an InputError."""
    from softnash_study.errors import InputError

    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.glob("*.h5") if q.is_file())
            if not found:
                raise InputError(f"{p}: no .h5 file in this folder")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    return [(f, verify_file(f)) for f in files]
