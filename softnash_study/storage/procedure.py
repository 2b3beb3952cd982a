"""Practice trials and participant information in a participant file.

Layout (``docs/data-format.md``)::

    /practice                              attrs planned_mode, planned_seed, planned_duration_s (one per practice trial)
    /practice/<NN>_<MODE>/                 a practice trial: the attributes and datasets of a trial group, with
                                           trial_index = its position in the familiarization block and practice = true
    /practice_aborted/<NN>_<MODE>_a<k>/    an earlier incomplete attempt of a practice trial (moved_reason, moved_at)
    /participant                           attrs: one per answered field of the information form, and
                                           fields, identifying, source, recorded, simulated

Practice trials are committed like trials (:func:`commit_practice`: atomic, a complete
one never twice, an incomplete one kept when it is run again).  Exports and analyses
read ``/trials`` only; ``export --include-practice`` adds ``/practice``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import h5py
import numpy as np

from softnash_study.clock import now_iso
from softnash_study.errors import InputError, StorageError
from softnash_study.records import QuestionnaireResult, TrialRecord, trial_key
from softnash_study.storage.atomic import PathLike, participant_lock
from softnash_study.storage.chunks import PreparedSamples
from softnash_study.storage.checks import _check_iso, _check_questionnaires
from softnash_study.storage.layout import (
    ABORTED_NAME, AUTO, Event, _attrs_dict, _file_filters, _py, _set_attrs,
)

__all__ = ["INFO_GROUP", "PRACTICE_ABORTED", "PRACTICE_GROUP", "ParticipantInfo", "PracticeState", "PracticeSlot",
           "commit_practice", "commit_practice_questionnaires", "practice_state", "read_participant_info",
           "read_practice_plan"]

PRACTICE_GROUP = "practice"
PRACTICE_ABORTED = "practice_aborted"
INFO_GROUP = "participant"
#: attributes of /participant that describe the answers (the form's field names may not take them)
INFO_META = ("fields", "identifying", "source", "recorded", "simulated")
INFO_SOURCES = ("terminal", "file", "simulated")


class PracticeSlot(NamedTuple):
    """One planned practice trial as stored in ``/practice``: 1-based index, mode, seed, duration."""

    index: int
    mode: str
    seed: int
    duration_s: float

    @property
    def key(self) -> str:
        return trial_key(self.index, self.mode)


class ParticipantInfo(NamedTuple):
    """The answers of the information form and where they came from.

    ``values`` maps field names to int, str or bool (optional fields left empty are
    absent); ``fields`` lists every field of the form in order; ``identifying`` those
    never exported; ``source`` is terminal, file (``--info``) or simulated.
    """

    values: dict[str, Any]
    fields: list[str]
    identifying: list[str]
    source: str
    recorded: str
    simulated: bool = False


@dataclass
class PracticeState:
    """What is left of the familiarization: ``next`` is the first practice trial not complete,
    None when all are complete or the block was skipped (``skip_familiarization`` event)."""

    planned: list[PracticeSlot]
    complete: list[int]
    skipped: bool
    next: Optional[PracticeSlot]

    @property
    def done(self) -> bool:
        return self.next is None


# --------------------------------------------------------------------------- checks


def check_practice_plan(plan: Any) -> list[PracticeSlot]:
    """``[(mode, seed, duration_s), ...]`` as slots (index 1..k); InputError naming the bad entry."""
    if plan is None:
        return []
    if not isinstance(plan, (list, tuple)):
        raise InputError(f"practice_plan must be a list of (mode, seed, duration_s), got {type(plan).__name__}")
    out = []
    for i, item in enumerate(plan):
        ok = isinstance(item, (list, tuple)) and len(item) == 3 and isinstance(item[0], str) and item[0] \
            and isinstance(item[1], (int, np.integer)) and not isinstance(item[1], bool) \
            and isinstance(item[2], (int, float)) and not isinstance(item[2], bool) and item[2] > 0
        if not ok:
            raise InputError(f"practice_plan[{i}] must be (mode, seed, duration_s > 0), got {item!r}")
        out.append(PracticeSlot(i + 1, item[0], int(item[1]), float(item[2])))
    return out


def check_participant_info(info: Any) -> Optional[ParticipantInfo]:
    if info is None:
        return None
    if not isinstance(info, ParticipantInfo):
        raise InputError(f"participant_info must be a ParticipantInfo, got {type(info).__name__}")
    if info.source not in INFO_SOURCES:
        raise InputError(f"participant_info.source must be one of {', '.join(INFO_SOURCES)}, got {info.source!r}")
    _check_iso(info.recorded, what="participant_info.recorded")
    for name, value in info.values.items():
        if name not in info.fields or name in INFO_META:
            raise InputError(f"participant_info.values: {name!r} is not a field of the form ({', '.join(info.fields)})")
        if not isinstance(value, (bool, int, str, np.integer, np.bool_)):
            raise InputError(f"participant_info.values[{name!r}] must be an integer, text or true/false, got {value!r}")
    if not set(info.identifying) <= set(info.fields):
        raise InputError("participant_info.identifying must name fields of the form")
    return info


# --------------------------------------------------------------------------- writing (inside an open file)


def write_procedure(f: h5py.File, *, practice_plan: Sequence[PracticeSlot],
                    participant_info: Optional[ParticipantInfo]) -> None:
    """At creation: ``/practice`` with its plan (when there is one) and ``/participant`` (when given)."""
    if practice_plan:
        g = f.create_group(PRACTICE_GROUP)
        g.attrs["planned_mode"] = np.array([s.mode for s in practice_plan], dtype=h5py.string_dtype())
        g.attrs["planned_seed"] = np.array([s.seed for s in practice_plan], dtype=np.int64)
        g.attrs["planned_duration_s"] = np.array([s.duration_s for s in practice_plan], dtype=np.float64)
        f.create_group(PRACTICE_ABORTED)
    if participant_info is not None:
        g = f.create_group(INFO_GROUP)
        _set_attrs(g, dict(participant_info.values), what="participant_info")
        g.attrs["fields"] = np.array(list(participant_info.fields), dtype=h5py.string_dtype())
        g.attrs["identifying"] = np.array(list(participant_info.identifying), dtype=h5py.string_dtype())
        g.attrs["source"] = participant_info.source
        g.attrs["recorded"] = participant_info.recorded
        g.attrs["simulated"] = np.bool_(participant_info.simulated)


def _plan(f: h5py.File) -> list[PracticeSlot]:
    g = f.get(PRACTICE_GROUP)
    if g is None or "planned_mode" not in g.attrs:
        return []
    modes, seeds, durs = (_py(g.attrs[k]) for k in ("planned_mode", "planned_seed", "planned_duration_s"))
    return [PracticeSlot(i + 1, str(m), int(s), float(d)) for i, (m, s, d) in enumerate(zip(modes, seeds, durs))]


def store_practice(f: h5py.File, record: TrialRecord, arrays: dict[str, np.ndarray],
                   questionnaires: dict[str, QuestionnaireResult], *, filters: dict[str, Any], path: Path,
                   prepared: Optional[PreparedSamples] = None) -> None:
    """Write one practice trial ``/practice/<NN>_<MODE>`` (an incomplete earlier attempt moves to
    ``/practice_aborted``); the record must match its planned slot (index, mode, seed).  ``prepared``:
    its chunks filtered ahead (:mod:`~softnash_study.storage.chunks`)."""
    from softnash_study.storage.write import _write_trial_group

    plan = _plan(f)
    if not 1 <= record.trial_index <= len(plan):
        raise InputError(f"{path}: practice trial {record.trial_index} is outside the familiarization plan "
                         f"(1..{len(plan)})")
    slot = plan[record.trial_index - 1]
    if (slot.mode, slot.seed) != (record.mode, int(record.seed)):
        raise InputError(f"{path}: practice trial {slot.index} is planned as {slot.mode} with seed {slot.seed}, "
                         f"got {record.mode} with seed {record.seed}")
    g = f[PRACTICE_GROUP]
    key = record.key
    if key in g:
        if bool(g[key].attrs.get("complete", False)):
            raise StorageError(f"{path}: practice trial {key} is already stored as complete; it is never stored twice")
        ab = f.require_group(PRACTICE_ABORTED)
        ks = [int(m.group("k")) for m in map(ABORTED_NAME.match, ab.keys()) if m and m.group("key") == key]
        name = f"{key}_a{max(ks, default=0) + 1}"
        f.move(f"{PRACTICE_GROUP}/{key}", f"{PRACTICE_ABORTED}/{name}")
        ab[name].attrs["moved_reason"] = "incomplete attempt, run again"
        ab[name].attrs["moved_at"] = now_iso()
    new = _write_trial_group(g, record, arrays, questionnaires, filters=filters, prepared=prepared)
    new.attrs["practice"] = np.bool_(True)


# --------------------------------------------------------------------------- commits


def commit_practice(path: PathLike, record: TrialRecord, *,
                    questionnaires: Optional[dict[str, QuestionnaireResult]] = None,
                    compression: Optional[str] = AUTO, compression_level: Optional[int] = None,
                    events: Optional[list[Event]] = None, prepared: Optional[PreparedSamples] = None) -> None:
    """Commit one practice trial (and optionally its questionnaires and events) in one commit, with the
    rules of :func:`~softnash_study.storage.commit_trial`: in place with the undo journal, a complete
    practice trial never stored twice, an incomplete earlier attempt moved to ``/practice_aborted``;
    ``prepared`` as there (:func:`~softnash_study.storage.chunks.prepare_commit`)."""
    from softnash_study.storage.write import _append_events, _checked_commit, _commit

    path = Path(path)
    arrays, qs, evs = _checked_commit(path, record, questionnaires, events, compression, compression_level)
    if prepared is not None:
        prepared.wait()  # before the lock, as commit_trial
    with participant_lock(path, timeout_s=5.0):

        def mutate(f: h5py.File) -> None:
            if PRACTICE_GROUP not in f:
                raise InputError(f"{path}: has no familiarization plan (/practice); it was created without one")
            store_practice(f, record, arrays, qs, filters=_file_filters(f, compression, compression_level), path=path,
                           prepared=prepared)
            _append_events(f, evs)

        _commit(path, mutate)


def commit_practice_questionnaires(path: PathLike, key: str, results: dict[str, QuestionnaireResult]) -> None:
    """Add questionnaires to a stored practice trial ``/practice/<key>`` atomically."""
    from softnash_study.storage.write import _commit, _require_file, _write_questionnaire

    path = Path(path)
    qs = _check_questionnaires(results, what="results")
    if not qs:
        raise InputError("results must hold at least one questionnaire")
    _require_file(path)
    with participant_lock(path, timeout_s=5.0):

        def mutate(f: h5py.File) -> None:
            g = f.get(PRACTICE_GROUP)
            if g is None or key not in g:
                raise InputError(f"{path}: no practice trial {key} to add questionnaires to")
            for q in qs.values():
                _write_questionnaire(g[key], q)

        _commit(path, mutate)


# --------------------------------------------------------------------------- reading


def read_practice_plan(f: h5py.File) -> list[PracticeSlot]:
    """The planned practice trials of an open file ([] for a file without a familiarization)."""
    return _plan(f)


def read_participant_info(f: h5py.File) -> Optional[ParticipantInfo]:
    """``/participant`` of an open file, or None when the file has none."""
    g = f.get(INFO_GROUP)
    if g is None:
        return None
    a = _attrs_dict(g)
    fields = [str(x) for x in a.get("fields", [])]
    values = {k: v for k, v in a.items() if k not in INFO_META}
    return ParticipantInfo(values=values, fields=fields, identifying=[str(x) for x in a.get("identifying", [])],
                           source=str(a.get("source", "")), recorded=str(a.get("recorded", "")),
                           simulated=bool(a.get("simulated", False)))


def practice_problems(f: h5py.File, trial_problems) -> list[str]:
    """Layout problems of ``/practice`` and ``/practice_aborted`` (``trial_problems`` checks one group)."""
    out: list[str] = []
    g = f.get(PRACTICE_GROUP)
    if g is None:
        return out
    if not isinstance(g, h5py.Group):
        return [f"damaged: /{PRACTICE_GROUP} is not a group"]
    keys = {s.key for s in _plan(f)}
    for key, t in g.items():
        if not isinstance(t, h5py.Group) or key not in keys:
            out.append(f"damaged: unexpected /{PRACTICE_GROUP}/{key} (not in the familiarization plan)")
            continue
        out += trial_problems(t, where=f"/{PRACTICE_GROUP}/{key}", expect_key=key)
    ab = f.get(PRACTICE_ABORTED)
    for name, t in (ab.items() if isinstance(ab, h5py.Group) else []):
        m = ABORTED_NAME.match(name)
        if not isinstance(t, h5py.Group) or m is None:
            out.append(f"damaged: unexpected /{PRACTICE_ABORTED}/{name}")
            continue
        out += trial_problems(t, where=f"/{PRACTICE_ABORTED}/{name}", expect_key=m.group("key"))
    return out


def practice_state(data) -> PracticeState:
    """What is left of the familiarization of a read file (:class:`~softnash_study.storage.ParticipantData`)."""
    planned = list(data.practice_plan)
    complete = sorted(t.trial_index for t in data.practice if t.complete)
    skipped = any(ev.kind == "skip_familiarization" for ev in data.events)
    nxt = None if skipped else next((s for s in planned if s.index not in complete), None)
    return PracticeState(planned=planned, complete=complete, skipped=skipped, next=nxt)
