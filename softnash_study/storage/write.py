"""Writing per-participant HDF5 files: creation, crash-safe commits of trials, questionnaires and events.

One file per participant (``data/P03.h5``) holds the protocol text as run, the
planned schedule, one group per trial with its samples and questionnaires, the
earlier attempts of re-run trials and the experimenter's event log.  The layout,
with every attribute and unit, is documented in ``docs/data-format.md``.

Commit scheme
-------------
Writers of a file are serialised by ``<file>.lock`` (``fcntl.flock``; a session holds
it for its whole length).  A commit changes the file in place with an undo journal
(:mod:`~softnash_study.storage.journal`): what it adds goes after the committed end of
the file, the few pages it changes below that end are journaled (``<file>.journal``,
fsynced) before they are overwritten, and deleting the journal is the commit point.
Its cost is what it adds, whatever the file's size.  A reader (under the file's
shared lock) or a crash therefore sees either the file before the commit or after it,
never half a trial; the next writer rolls back what a crashed commit left.  New files
are written to ``<file>.tmp`` and renamed into place (:func:`~softnash_study.storage.atomic.atomic_write`).

Errors: damaged, unreadable or foreign files raise
:class:`~softnash_study.errors.StorageError` with a one-line message naming the
file; misuse (bad arguments, overwriting an existing file, a record that does not
match the schedule) raises :class:`~softnash_study.errors.InputError`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Optional

import h5py
import numpy as np

from softnash_study import __version__
from softnash_study.clock import now_iso
from softnash_study.errors import InputError, StorageError
from softnash_study.records import SCHEMA_VERSION, QuestionnaireResult, TrialRecord
from softnash_study.storage.atomic import (
    FolderSyncError, PathLike, _one_line, _unlink_quiet, atomic_write, participant_lock, tmp_path,
)
from softnash_study.storage.checks import (
    _check_common, _check_events, _check_iso, _check_questionnaires, _check_record,
)
from softnash_study.storage.layout import (
    ABORTED_NAME, ALL_FIELDS, AUTO, DEFAULT_GZIP_LEVEL, EVENT_KINDS, REQUIRED_ROOT_ATTRS, Event, NO_TRIAL,
    _chunk_rows, _file_filters, _filters, _set_attrs, _validate_attrs,
)
from softnash_study.storage.chunks import PreparedSamples, write_chunks
from softnash_study.storage.external import write_external
from softnash_study.storage.journal import commit_in_place, journal_path, roll_back
from softnash_study.storage.read import _schedule
from softnash_study.storage.rewrite import rewrite_without
from softnash_study.storage.verify import _check_structure, _open_read


def _write_root(f: h5py.File, *, participant: str, loaded_protocol: Any, schedule: list[tuple[str, int]],
                schedule_meta: dict[str, Any], simulated: bool, device: dict[str, Any],
                compression: Optional[str], level: Optional[int]) -> None:
    now = now_iso()
    a = f.attrs
    a["schema_version"] = np.int64(SCHEMA_VERSION)
    a["participant"] = participant
    a["protocol_sha256"] = str(loaded_protocol.sha256)
    a["software_version"] = str(__version__)
    a["created"] = now
    a["modified"] = now
    a["simulated"] = np.bool_(simulated)
    a["study"] = str(loaded_protocol.protocol.study.name)
    a["compression"] = compression if compression is not None else "none"
    if compression == "gzip":
        a["compression_level"] = np.int64(DEFAULT_GZIP_LEVEL if level is None else level)
    _set_attrs(f, {f"device_{k}": v for k, v in device.items()}, what="device")
    p = f.create_dataset("protocol", data=loaded_protocol.text, dtype=h5py.string_dtype())
    p.attrs["unit"] = ""
    p.attrs["description"] = "the protocol YAML text as run"
    p.attrs["sha256"] = str(loaded_protocol.sha256)
    p.attrs["source_path"] = str(loaded_protocol.path) if loaded_protocol.path is not None else ""
    s = f.create_group("schedule")
    _set_attrs(s, schedule_meta, what="schedule_meta")
    m = s.create_dataset("mode", data=np.array([r[0] for r in schedule], dtype=object), dtype=h5py.string_dtype())
    m.attrs["unit"] = ""
    m.attrs["description"] = "mode of the trial at each schedule position (row i = trial i+1)"
    sd = s.create_dataset("seed", data=np.array([r[1] for r in schedule], dtype=np.int64))
    sd.attrs["unit"] = ""
    sd.attrs["description"] = "trial seed (target path and simulated participant) at each schedule position"
    f.create_group("trials")
    f.create_group("aborted")
    ev = f.create_group("events")
    specs = {"time": (h5py.string_dtype(), "", "ISO 8601 time with timezone"),
             "kind": (h5py.string_dtype(), "", "one of " + ", ".join(EVENT_KINDS)),
             "trial_index": (np.int64, "", f"1-based schedule position concerned, {NO_TRIAL} for none"),
             "text": (h5py.string_dtype(), "", "free text (note, reason of a skip or repeat, ...)")}
    for name, (dt, unit, desc) in specs.items():
        d = ev.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(64,), dtype=dt)
        d.attrs["unit"] = unit
        d.attrs["description"] = desc


def _append_events(f: h5py.File, events: list[Event]) -> None:
    if not events:
        return
    g = f["events"]
    n0 = g["time"].shape[0]
    n1 = n0 + len(events)
    cols = {"time": [e.time for e in events], "kind": [e.kind for e in events],
            "trial_index": [NO_TRIAL if e.trial_index is None else int(e.trial_index) for e in events],
            "text": [e.text for e in events]}
    for name, values in cols.items():
        d = g[name]
        d.resize((n1,))
        d[n0:n1] = np.array(values, dtype=np.int64 if name == "trial_index" else object)


def _check_against_schedule(f: h5py.File, record: TrialRecord, path: Path) -> None:
    plan = _schedule(f)
    if not 1 <= record.trial_index <= len(plan):
        raise InputError(f"{path}: trial_index {record.trial_index} is outside the schedule (1..{len(plan)})")
    p = plan[record.trial_index - 1]
    if (p.mode, p.seed) != (record.mode, int(record.seed)):
        raise InputError(f"{path}: trial {record.trial_index} is planned as {p.mode} with seed {p.seed}, "
                         f"got {record.mode} with seed {record.seed}")


def _next_attempt_name(f: h5py.File, key: str) -> str:
    ks = [int(m.group("k")) for m in map(ABORTED_NAME.match, f["aborted"].keys()) if m and m.group("key") == key]
    return f"{key}_a{max(ks, default=0) + 1}"


def _move_to_aborted(f: h5py.File, key: str, *, reason: str) -> str:
    if "aborted" not in f:
        f.create_group("aborted")
    name = _next_attempt_name(f, key)
    f.move(f"trials/{key}", f"aborted/{name}")
    g = f[f"aborted/{name}"]
    g.attrs["moved_reason"] = reason
    g.attrs["moved_at"] = now_iso()
    return name


def _write_questionnaire(parent: h5py.Group, q: QuestionnaireResult) -> None:
    qg = parent.require_group("questionnaires")
    if q.name in qg:
        old = qg[q.name]
        if bool(old.attrs.get("complete", False)):
            raise StorageError(f"{parent.file.filename}: questionnaire {q.name} of {parent.name} is already "
                               "stored as complete; it is never stored twice")
        del qg[q.name]
    n = len(q.values)
    d = qg.create_dataset(q.name, data=np.asarray(q.values, dtype=np.int32).reshape(n), maxshape=(None,),
                          chunks=(max(n, 1),), fletcher32=True)
    d.attrs["unit"] = "1"
    d.attrs["description"] = f"raw item responses of {q.name}, in item order, before reversal"
    d.attrs["item_ids"] = np.array(list(q.item_ids), dtype=h5py.string_dtype())
    d.attrs["response_times_s"] = np.asarray(q.response_times_s, dtype=np.float64).reshape(n)
    d.attrs["score"] = np.float64(q.score)
    d.attrs["scripted"] = np.bool_(q.scripted)
    d.attrs["complete"] = np.bool_(q.complete)
    d.attrs["reverse_scored"] = np.asarray(list(q.reverse_scored) or [False] * len(q.item_ids), dtype=bool)
    _set_attrs(d, q.attrs, what=f"questionnaire {q.name}")


def _store_trial(f: h5py.File, record: TrialRecord, arrays: dict[str, np.ndarray],
                 questionnaires: dict[str, QuestionnaireResult], *, keep_previous_attempt: bool,
                 filters: dict[str, Any], path: Path, prepared: Optional[PreparedSamples] = None) -> None:
    """Write one trial group (``/trials/<NN>_<MODE>``) inside an open, writable file."""
    _check_against_schedule(f, record, path)
    key = record.key
    trials = f["trials"]
    if key in trials:
        if bool(trials[key].attrs.get("complete", False)):
            raise StorageError(f"{path}: trial {key} is already stored as complete; "
                               "a completed trial is never stored twice")
        if keep_previous_attempt:
            _move_to_aborted(f, key, reason="incomplete attempt, run again")
        else:
            del trials[key]
    _write_trial_group(trials, record, arrays, questionnaires, filters=filters, prepared=prepared)


def _write_trial_group(parent: h5py.Group, record: TrialRecord, arrays: dict[str, np.ndarray],
                       questionnaires: dict[str, QuestionnaireResult], *, filters: dict[str, Any],
                       prepared: Optional[PreparedSamples] = None) -> h5py.Group:
    """Create ``parent/<NN>_<MODE>`` with the record's attributes, sample datasets (chunks ``prepared``
    for them stored as they are) and questionnaires."""
    g = parent.create_group(record.key)
    n = int(arrays["time"].shape[0])
    g.attrs["mode"] = record.mode
    g.attrs["kind"] = record.kind
    g.attrs["tau"] = np.float64(record.tau)
    g.attrs["trial_index"] = np.int64(record.trial_index)
    g.attrs["seed"] = np.int64(record.seed)
    g.attrs["complete"] = np.bool_(record.complete)
    g.attrs["started"] = record.started
    g.attrs["ended"] = record.ended
    g.attrs["sample_rate_hz"] = np.float64(record.sample_rate_hz)
    g.attrs["n_samples"] = np.int64(n)
    _set_attrs(g, record.attrs, what="record.attrs")
    for name, arr in arrays.items():
        trailing, unit, desc = ALL_FIELDS[name]
        rows = _chunk_rows(n, arr.itemsize * int(np.prod(trailing, dtype=np.int64)))
        ready = prepared.chunks(name, arr, rows, filters) if prepared is not None else None
        d = g.create_dataset(name, shape=arr.shape, dtype=arr.dtype, data=None if ready else arr,
                             maxshape=(None,) + trailing, chunks=(rows,) + trailing, **filters)
        if ready:
            write_chunks(d, ready)
        d.attrs["unit"] = unit
        d.attrs["description"] = desc
    write_external(g, record.external, filters)
    for q in questionnaires.values():
        _write_questionnaire(g, q)
    return g


def _commit(path: Path, mutate: Callable[[h5py.File], None], *,
            drop: Optional[Callable[[h5py.File], list[str]]] = None) -> None:
    """Apply ``mutate`` to the participant file atomically.  The caller holds the lock.

    In place with an undo journal (:mod:`~softnash_study.storage.journal`): the cost is
    what the commit adds, not the file's size.  ``drop(f)`` may name HDF5 paths to
    leave out; the file is then rewritten object by object into ``<file>.tmp`` and
    renamed over it, so that the space of the dropped objects is really freed.
    """
    try:
        _unlink_quiet(tmp_path(path))  # a stale copy of a crashed rewrite or creation: never read
        roll_back(path)  # what a writer that died inside a commit left
        with _open_read(path) as f:
            _check_structure(f, path, deep=False)
            dropped = {"/" + d.lstrip("/") for d in drop(f)} if drop is not None else set()
    except OSError as exc:
        if isinstance(exc, StorageError):
            raise
        raise StorageError(f"{path}: cannot roll back an interrupted commit ({_one_line(exc)})") from None

    def apply(f: h5py.File) -> None:
        mutate(f)
        f.attrs["modified"] = now_iso()

    try:
        if dropped:
            rewrite_without(path, apply, dropped)
        else:
            commit_in_place(path, apply)
    except (InputError, StorageError):
        raise
    except (OSError, ValueError, RuntimeError, KeyError, TypeError) as exc:
        raise StorageError(f"{path}: commit failed, the file is unchanged ({_one_line(exc)})") from None


def _write_new(path: Path, fill: Callable[[h5py.File], None], *, overwrite: bool) -> None:
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"{path}: the folder {path.parent} does not exist")
    with participant_lock(path):
        if path.exists() and not overwrite:
            raise InputError(f"{path}: participant file already exists; it is never overwritten")

        def write(tmp: Path) -> None:
            with h5py.File(tmp, "w") as f:
                fill(f)
                f.flush()
            _unlink_quiet(journal_path(path))  # a journal of a file replaced (or deleted) must not touch this one

        try:
            atomic_write(path, write, tmp=tmp_path(path))
        except (InputError, StorageError):
            raise
        except FolderSyncError as exc:
            raise StorageError(f"{path}: written, but the folder could not be synced ({_one_line(exc)})") from None
        except (OSError, ValueError, RuntimeError, KeyError, TypeError) as exc:
            raise StorageError(f"{path}: cannot write the participant file ({_one_line(exc)})") from None


def create_participant_file(path: PathLike, *, participant: str, loaded_protocol: Any,
                            schedule_trials: list[tuple[str, int]], schedule_meta: dict[str, Any],
                            simulated: bool, device: dict[str, Any], compression: Optional[str] = "gzip",
                            compression_level: Optional[int] = None, attrs: Optional[dict[str, Any]] = None,
                            practice_plan=None, participant_info=None) -> None:
    """Create an empty participant file (root attributes, /protocol, /schedule, /events).

    ``attrs``: more root attributes (e.g. ``blind``), not the layout's own.
    ``compression`` (and ``compression_level``) are recorded in the file and used by
    later commits called with ``compression="auto"``.  ``practice_plan`` ``[(mode, seed,
    duration_s)]`` creates ``/practice``, ``participant_info`` (a
    :class:`~softnash_study.storage.procedure.ParticipantInfo`) ``/participant``.  Refuses
    to overwrite an existing file (:class:`InputError` naming it).
    """
    from softnash_study.storage.procedure import check_participant_info, check_practice_plan, write_procedure

    path = Path(path)
    schedule = _check_common(participant=participant, loaded_protocol=loaded_protocol, schedule_trials=schedule_trials,
                             schedule_meta=schedule_meta, simulated=simulated, device=device)
    _filters(compression, compression_level)
    extra = _validate_attrs(attrs, what="attrs", reserved=REQUIRED_ROOT_ATTRS + ("modified", "simulated", "study"))
    plan, info = check_practice_plan(practice_plan), check_participant_info(participant_info)

    def fill(f: h5py.File) -> None:
        _write_root(f, participant=participant, loaded_protocol=loaded_protocol, schedule=schedule,
                    schedule_meta=schedule_meta or {}, simulated=bool(simulated), device=device or {},
                    compression=compression, level=compression_level)
        _set_attrs(f, extra, what="attrs")
        write_procedure(f, practice_plan=plan, participant_info=info)

    _write_new(path, fill, overwrite=False)


def _require_file(path: Path) -> None:
    if not path.exists():
        raise InputError(f"{path}: no such participant file (create it with create_participant_file)")


def _checked_commit(path: Path, record, questionnaires, events, compression, compression_level):
    """The checks before a trial's commit (trial or practice): record, questionnaires, events and
    compression valid, the file there. Returns (arrays, questionnaires, events)."""
    arrays = _check_record(record)
    qs = _check_questionnaires(questionnaires, what="questionnaires")
    evs = _check_events(events or [])
    if compression != AUTO:
        _filters(compression, compression_level)
    _require_file(path)
    return arrays, qs, evs


def commit_trial(path: PathLike, record: TrialRecord, *,
                 questionnaires: Optional[dict[str, QuestionnaireResult]] = None,
                 keep_previous_attempt: bool = True, compression: Optional[str] = AUTO,
                 compression_level: Optional[int] = None, events: Optional[list[Event]] = None,
                 prepared: Optional[PreparedSamples] = None) -> None:
    """Commit one trial (and optionally its questionnaires and events) atomically.

    The record must match its schedule row (index, mode, seed).  A complete trial
    with the same key already stored raises :class:`StorageError` (a trial is never
    stored twice).  An incomplete one stored earlier is moved to
    ``/aborted/<key>_a<k>`` (``keep_previous_attempt=True``) or dropped and its space
    freed.  ``compression="auto"`` uses the file's compression.  ``prepared``: the record's chunks
    filtered since the trial ended (:func:`~softnash_study.storage.chunks.prepare_commit`), joined here.
    """
    path = Path(path)
    arrays, qs, evs = _checked_commit(path, record, questionnaires, events, compression, compression_level)
    if prepared is not None:
        prepared.wait()  # before the lock: a commit holds it to write only
    with participant_lock(path, timeout_s=5.0):

        def drop(f: h5py.File) -> list[str]:
            if keep_previous_attempt:
                return []
            g = f["trials"].get(record.key)
            return [] if g is None or bool(g.attrs.get("complete", False)) else [f"/trials/{record.key}"]

        def mutate(f: h5py.File) -> None:
            filters = _file_filters(f, compression, compression_level)
            _store_trial(f, record, arrays, qs, keep_previous_attempt=keep_previous_attempt, filters=filters,
                         path=path, prepared=prepared)
            _append_events(f, evs)

        _commit(path, mutate, drop=drop)


def commit_questionnaires(path: PathLike, trial_key: str, results: dict[str, QuestionnaireResult], *,
                          events: Optional[list[Event]] = None) -> None:
    """Add questionnaires (and optionally events) to a stored trial atomically (e.g. finished on resume).

    An incomplete questionnaire of the same name is replaced; a complete one raises
    :class:`StorageError`.
    """
    path = Path(path)
    qs = _check_questionnaires(results, what="results")
    evs = _check_events(events or [])
    if not qs:
        raise InputError("results must hold at least one questionnaire")
    if not isinstance(trial_key, str) or "/" in trial_key:
        raise InputError(f"trial_key must be a name like '03_NASH_1', got {trial_key!r}")
    _require_file(path)
    with participant_lock(path, timeout_s=5.0):

        def mutate(f: h5py.File) -> None:
            if trial_key not in f["trials"]:
                raise InputError(f"{path}: no trial {trial_key} to add questionnaires to")
            for q in qs.values():
                _write_questionnaire(f["trials"][trial_key], q)
            _append_events(f, evs)

        _commit(path, mutate)


def append_events(path: PathLike, events: list[Event]) -> None:
    """Append entries to the experimenter's log ``/events`` atomically."""
    path = Path(path)
    evs = _check_events(events)
    _require_file(path)
    if not evs:
        return
    with participant_lock(path, timeout_s=5.0):
        _commit(path, lambda f: _append_events(f, evs))


def retire_trial(path: PathLike, trial_index: int, *, reason: str, time: Optional[str] = None) -> str:
    """Repeat a trial: move its stored group to ``/aborted/<key>_a<k>`` and log a
    ``repeat`` event, in one atomic commit.  The trial becomes due again in
    :func:`session_state`.  Returns the new group name under ``/aborted``."""
    path = Path(path)
    if isinstance(trial_index, bool) or not isinstance(trial_index, (int, np.integer)) or trial_index < 1:
        raise InputError(f"trial_index must be an integer >= 1, got {trial_index!r}")
    if not isinstance(reason, str) or not reason.strip():
        raise InputError("reason must be a non-empty string")
    when = _check_iso(time, what="time") if time is not None else now_iso()
    _require_file(path)
    moved: list[str] = []
    with participant_lock(path, timeout_s=5.0):

        def mutate(f: h5py.File) -> None:
            plan = _schedule(f)
            if trial_index > len(plan):
                raise InputError(f"{path}: trial_index {trial_index} is outside the schedule (1..{len(plan)})")
            key = plan[trial_index - 1].key
            if key not in f["trials"]:
                raise InputError(f"{path}: trial {key} is not stored; nothing to repeat")
            moved.append(_move_to_aborted(f, key, reason=f"repeat: {reason}"))
            _append_events(f, [Event(when, "repeat", int(trial_index), reason)])

        _commit(path, mutate)
    return moved[0]


def write_participant(path: PathLike, *, participant: str, loaded_protocol: Any,
                      schedule_trials: list[tuple[str, int]], schedule_meta: dict[str, Any], simulated: bool,
                      device: dict[str, Any],
                      trials: list[tuple[TrialRecord, dict[str, QuestionnaireResult]]],
                      events: Optional[list[Event]] = None, compression: Optional[str] = "lzf",
                      compression_level: Optional[int] = None, overwrite: bool = False, practice_plan=None,
                      practice: Optional[list[TrialRecord]] = None, participant_info=None,
                      recommendation: Optional[dict[str, Any]] = None) -> None:
    """Write a whole participant (root, schedule and all trials) in one atomic write.

    Used by the study simulator.  Trials are stored in the given order with the
    rules of :func:`commit_trial`.  Refuses to replace an existing file unless
    ``overwrite=True`` (then the old file is replaced atomically).  ``practice_plan``,
    ``practice`` (its practice trials) and ``participant_info`` as in
    :func:`create_participant_file` and :func:`~softnash_study.storage.procedure.commit_practice`;
    ``recommendation`` the adaptive protocol's ``/tuning`` (:mod:`~softnash_study.storage.tuning`).
    """
    from softnash_study.storage.procedure import check_participant_info, check_practice_plan, store_practice, write_procedure

    path = Path(path)
    schedule = _check_common(participant=participant, loaded_protocol=loaded_protocol, schedule_trials=schedule_trials,
                             schedule_meta=schedule_meta, simulated=simulated, device=device)
    filters = _filters(compression, compression_level)
    if not isinstance(trials, (list, tuple)):
        raise InputError(f"trials must be a list of (TrialRecord, questionnaires), got {type(trials).__name__}")
    checked = []
    for i, item in enumerate(trials):
        if not isinstance(item, (list, tuple)) or len(item) != 2:
            raise InputError(f"trials[{i}] must be (TrialRecord, dict of QuestionnaireResult), got {item!r}")
        rec, qs = item
        checked.append((rec, _check_record(rec), _check_questionnaires(qs, what=f"trials[{i}] questionnaires")))
    evs = _check_events(events or [])
    plan, info = check_practice_plan(practice_plan), check_participant_info(participant_info)
    practice_arrays = [(rec, _check_record(rec)) for rec in practice or []]
    from softnash_study.storage.tuning import check_recommendation, write_recommendation
    tuned = check_recommendation(recommendation) if recommendation is not None else None

    def fill(f: h5py.File) -> None:
        _write_root(f, participant=participant, loaded_protocol=loaded_protocol, schedule=schedule,
                    schedule_meta=schedule_meta or {}, simulated=bool(simulated), device=device or {},
                    compression=compression, level=compression_level)
        for rec, arrays, qs in checked:
            _store_trial(f, rec, arrays, qs, keep_previous_attempt=True, filters=filters, path=path)
        write_procedure(f, practice_plan=plan, participant_info=info)
        for rec, arrays in practice_arrays:
            store_practice(f, rec, arrays, {}, filters=filters, path=path)
        if tuned is not None:
            write_recommendation(f, tuned, path=path)
        _append_events(f, evs)

    _write_new(path, fill, overwrite=overwrite)
