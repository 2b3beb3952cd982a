"""Rescue files: a trial whose commit failed (a full disk, a lock timeout) is kept, not lost.

When a commit fails nothing committed changes (``journal``), and the session writes
what the commit would have added, the trial's samples and the answers known so far,
to a *rescue file* in another folder (``--rescue-dir``, default the system's temporary
folder)::

    <rescue-dir>/<participant>-<NN>_<MODE>-<YYYYmmddTHHMMSS>-<id8>.rescue.h5

It has the participant file's layout (root attributes, ``/protocol``, ``/schedule``,
``/events``) with one trial under ``/trials`` and the events the failed commit would
have logged, plus ``rescue_id``, ``rescue_of`` and ``rescue_reason`` on the root, so
``softnash verify`` and every reader open it.  :func:`import_rescue` (``softnash
recover RESCUE_FILE --data DIR``) commits it into ``DIR/<participant>.h5`` exactly as
the failed commit would have: the trial with its questionnaires and events in one
commit, or, when the trial itself is already stored, the questionnaires it lacks.  A
rescue imported before, a complete trial stored since, or a file of another protocol
or schedule is refused.
"""

from __future__ import annotations

import tempfile
import uuid
from pathlib import Path
from types import SimpleNamespace
from typing import Optional

import h5py

from softnash_study.clock import now_iso
from softnash_study.errors import InputError, StorageError
from softnash_study.records import QuestionnaireResult, TrialRecord
from softnash_study.storage.atomic import _one_line, atomic_write
from softnash_study.storage.chunks import PreparedSamples
from softnash_study.storage.checks import _check_events, _check_questionnaires, _check_record
from softnash_study.storage.layout import Event, _filters
from softnash_study.storage.read import ParticipantData, read_participant

RESCUE_SUFFIX = ".rescue.h5"


def default_rescue_dir() -> Path:
    return Path(tempfile.gettempdir())


def _as_loaded(data: ParticipantData) -> SimpleNamespace:
    """What the root writer needs of a LoadedProtocol, from a stored file."""
    return SimpleNamespace(sha256=data.protocol_sha256, text=data.protocol_text, path=None,
                           protocol=SimpleNamespace(study=SimpleNamespace(name=str(data.attrs.get("study", "")))))


def write_rescue(data_path: Path, folder: Optional[Path], *, record: TrialRecord,
                 questionnaires: Optional[dict[str, QuestionnaireResult]] = None,
                 events: Optional[list[Event]] = None, reason: str,
                 prepared: Optional[PreparedSamples] = None) -> Path:
    """Write a rescue file for ``record`` (+ answers, events) of the participant file
    ``data_path``; returns its path (``prepared``: the record's chunks filtered for the failed
    commit, used if they fit).  Raises :class:`StorageError` if it cannot be written."""
    from softnash_study.storage.write import _append_events, _store_trial, _write_root

    data_path = Path(data_path)
    folder = Path(folder) if folder is not None else default_rescue_dir()
    arrays = _check_record(record)
    qs = _check_questionnaires(questionnaires, what="questionnaires")
    evs = _check_events(events or [])
    data = read_participant(data_path)
    rid = uuid.uuid4().hex
    stamp = now_iso()[:19].replace("-", "").replace(":", "")
    path = folder / f"{data.participant}-{record.key}-{stamp}-{rid[:8]}{RESCUE_SUFFIX}"

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            _write_root(f, participant=data.participant, loaded_protocol=_as_loaded(data), schedule=data.schedule,
                        schedule_meta=data.schedule_meta, simulated=data.simulated, device=data.device,
                        compression="gzip", level=None)
            for k in ("created", "blind"):
                if k in data.attrs:
                    f.attrs[k] = data.attrs[k]
            f.attrs.update({"rescue_id": rid, "rescue_of": str(data_path), "rescue_reason": reason,
                            "rescue_created": now_iso()})
            _store_trial(f, record, arrays, qs, keep_previous_attempt=True, filters=_filters("gzip", None), path=path,
                         prepared=prepared)
            _append_events(f, evs)

    try:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(path, write, tmp=path.with_name(path.name + ".tmp"), overwrite=False)
    except (OSError, ValueError, RuntimeError, KeyError, TypeError, InputError) as exc:
        raise StorageError(f"cannot write a rescue file in {folder} ({_one_line(exc)})") from None
    return path


def _imported(data: ParticipantData, rid: str) -> bool:
    groups = data.trials + data.aborted
    return any(t.attrs.get("rescue_id") == rid or any(q.attrs.get("rescue_id") == rid
                                                      for q in t.questionnaires.values()) for t in groups)


def import_rescue(rescue: Path, data_dir: Path) -> str:
    """Commit a rescue file into its participant file in ``data_dir``; returns what was imported."""
    from softnash_study import storage

    rescue = Path(rescue)
    r = read_participant(rescue)
    rid = str(r.attrs.get("rescue_id", ""))
    if not rid or len(r.trials) != 1:
        raise InputError(f"{rescue}: not a rescue file (no rescue_id or not exactly one trial)")
    target = Path(data_dir) / f"{r.participant}.h5"
    if not target.exists():
        raise InputError(f"--data: {target} does not exist (the rescue is of {r.attrs.get('rescue_of', '?')})")
    d = read_participant(target)
    if d.protocol_sha256 != r.protocol_sha256 or d.schedule != r.schedule:
        raise InputError(f"{rescue}: made for another protocol or schedule than {target}; nothing imported")
    if _imported(d, rid):
        raise InputError(f"{rescue}: already imported into {target}; nothing imported")
    (t,) = r.trials
    note = Event(now_iso(), "recover", t.trial_index, f"imported {rescue.name}")
    stored = d.trial(t.trial_index)
    if stored is not None and stored.complete:
        if stored.attrs.get("started") != t.attrs.get("started") or not t.complete:
            raise InputError(f"{rescue}: trial {t.key} of {target} is already stored complete from another run; "
                             "nothing imported")
        lack = {n: q for n, q in t.questionnaires.items()
                if n not in stored.questionnaires or not stored.questionnaires[n].complete}
        if not lack:
            raise InputError(f"{rescue}: trial {t.key} and its answers are already in {target}; nothing imported")
        for q in lack.values():
            q.attrs = {**q.attrs, "rescue_id": rid}
        storage.commit_questionnaires(target, t.key, lack, events=list(r.events) + [note])
        return f"{', '.join(lack)} of trial {t.key} imported into {target}"
    rec = t.to_record()
    rec.attrs = {**rec.attrs, "rescue_id": rid}
    storage.commit_trial(target, rec, questionnaires=t.questionnaires or None, events=list(r.events) + [note])
    what = "complete" if t.complete else "incomplete"
    with_q = f" with {', '.join(t.questionnaires)}" if t.questionnaires else ""
    return f"trial {t.key} ({what}{with_q}) imported into {target}"
