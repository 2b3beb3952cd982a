"""Reading a participant file: its trials, questionnaires and events, and what a resumed session has to do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import h5py
import numpy as np

from softnash_study.errors import InputError, StorageError
from softnash_study.records import ExternalStream, QuestionnaireResult, TrialRecord, trial_key
from softnash_study.storage.atomic import PathLike, _one_line
from softnash_study.storage.external import GROUP as EXTERNAL_GROUP, read_external
from softnash_study.storage.layout import (
    ABORTED_ATTRS, ABORTED_NAME, ALL_FIELDS, Event, NO_TRIAL, PlannedTrial, QUESTIONNAIRE_ATTRS, TRIAL_ATTRS,
    _attrs_dict,
)
from softnash_study.storage.procedure import (
    PRACTICE_ABORTED, PRACTICE_GROUP, ParticipantInfo, PracticeSlot, read_participant_info, read_practice_plan,
)
from softnash_study.storage.tuning import read_recommendation
from softnash_study.storage.verify import _check_structure, _open_read


@dataclass
class SessionState:
    """What a resumed session has to do, from :func:`session_state`.

    ``next_trial`` is the first planned trial (in schedule order) that is neither
    complete nor skipped; ``finished`` is true when there is none and no complete
    trial lacks a questionnaire.  ``incomplete_attempts`` counts, per trial index,
    the stored attempts that did not finish (in ``/trials`` or ``/aborted``);
    ``repeats`` counts complete trials retired by a repeat.
    """

    path: Path
    participant: str
    protocol_sha256: str
    planned: list[PlannedTrial]
    complete: list[int]
    missing_questionnaires: dict[int, list[str]]
    incomplete_attempts: dict[int, int]
    repeats: dict[int, int]
    skipped: list[int]
    next_trial: Optional[PlannedTrial]
    finished: bool
    #: finished, and closed by a ``finish`` event after the last repeat or undone skip
    #: (the experimenter declined to repeat a trial, or a scripted run ended)
    closed: bool = False


@dataclass
class StoredTrial:
    """A trial as stored; samples are read from the file only by :meth:`load_samples`.

    ``attrs`` holds every attribute of the trial group (the contract ones and the
    record's own, e.g. the timing summary).  ``group`` is the HDF5 path of the group
    (``/trials/03_NASH_1`` or ``/aborted/03_NASH_1_a1``).
    """

    key: str
    trial_index: int
    mode: str
    kind: str
    tau: float
    seed: int
    complete: bool
    attrs: dict[str, Any]
    questionnaires: dict[str, QuestionnaireResult]
    path: Path
    group: str
    n_samples: int
    fields: list[str]
    external: list[str] = field(default_factory=list)  # names of the LSL streams recorded with the trial

    def load_samples(self, fields: Optional[Sequence[str]] = None) -> dict[str, np.ndarray]:
        """Read sample datasets (all of them when ``fields`` is None) in their stored dtype."""
        names = list(self.fields) if fields is None else list(fields)
        for name in names:
            if name not in self.fields:
                raise InputError(f"{self.path}: trial {self.key} has no sample field {name!r} "
                                 f"(available: {', '.join(self.fields)})")
        try:
            with _open_read(self.path) as f:
                if self.group not in f:
                    raise StorageError(f"{self.path}: trial group {self.group} is no longer in the file "
                                       "(moved by a later commit)")
                g = f[self.group]
                return {name: g[name][()] for name in names}
        except StorageError:
            raise
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise StorageError(f"{self.path}: damaged: cannot read samples of {self.group} ({_one_line(exc)})") from None

    def load_external(self) -> dict[str, ExternalStream]:
        """The external (LSL) streams recorded with this trial (docs/lsl.md); empty when none."""
        if not self.external:
            return {}
        try:
            with h5py.File(self.path, "r") as f:
                if self.group not in f:
                    raise StorageError(f"{self.path}: trial group {self.group} is no longer in the file "
                                       "(moved by a later commit)")
                return read_external(f[self.group])
        except StorageError:
            raise
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise StorageError(f"{self.path}: damaged: cannot read external streams of {self.group} "
                               f"({_one_line(exc)})") from None

    def to_record(self) -> TrialRecord:
        """The stored trial as a :class:`TrialRecord` (samples loaded, extra attributes in ``attrs``)."""
        a = self.attrs
        extra = {k: v for k, v in a.items() if k not in TRIAL_ATTRS and k not in ABORTED_ATTRS}
        return TrialRecord(trial_index=self.trial_index, mode=self.mode, kind=self.kind, tau=self.tau,
                           seed=self.seed, complete=self.complete, started=str(a["started"]), ended=str(a["ended"]),
                           sample_rate_hz=float(a["sample_rate_hz"]), samples=self.load_samples(), attrs=extra,
                           external=self.load_external())


@dataclass
class ParticipantData:
    """Everything in a participant file except the samples (see :meth:`StoredTrial.load_samples`).

    ``trials`` are the groups of ``/trials`` sorted by trial index; ``aborted`` the
    earlier attempts kept in ``/aborted`` (sorted by index, then attempt).  ``practice``,
    ``practice_aborted`` and ``practice_plan`` are the familiarization (``/practice``),
    ``info`` the participant information (``/participant``, None when the file has none).
    """

    path: Path
    participant: str
    attrs: dict[str, Any]
    protocol_text: str
    protocol_sha256: str
    software_version: str
    simulated: bool
    schedule: list[tuple[str, int]]
    schedule_meta: dict[str, Any]
    device: dict[str, Any]
    events: list[Event]
    trials: list[StoredTrial]
    aborted: list[StoredTrial] = field(default_factory=list)
    practice: list[StoredTrial] = field(default_factory=list)
    practice_aborted: list[StoredTrial] = field(default_factory=list)
    practice_plan: list[PracticeSlot] = field(default_factory=list)
    info: Optional[ParticipantInfo] = None
    tuning: Optional[dict[str, Any]] = None  #: ``/tuning``, the adaptive protocol's recommendation

    @property
    def adaptive(self) -> bool:
        """The schedule holds tuning trials (an adaptive protocol)."""
        from softnash_study.config.tuning import TUNE_MODE

        return any(m == TUNE_MODE for m, _ in self.schedule)

    def trial(self, trial_index: int) -> Optional[StoredTrial]:
        """The stored trial at a schedule position, or None."""
        for t in self.trials:
            if t.trial_index == trial_index:
                return t
        return None


def _schedule(f: h5py.File) -> list[PlannedTrial]:
    modes = f["schedule/mode"].asstr()[()]
    seeds = f["schedule/seed"][()]
    return [PlannedTrial(i + 1, str(m), int(s)) for i, (m, s) in enumerate(zip(modes, seeds))]


def _read_trial(g: h5py.Group, *, path: Path) -> StoredTrial:
    attrs = _attrs_dict(g)
    qs: dict[str, QuestionnaireResult] = {}
    if "questionnaires" in g:
        for name, d in g["questionnaires"].items():
            qa = _attrs_dict(d)
            extra = {k: v for k, v in qa.items() if k not in QUESTIONNAIRE_ATTRS and k not in ("unit", "description")}
            qs[name] = QuestionnaireResult(
                name=name, item_ids=[str(x) for x in qa["item_ids"]], values=[int(v) for v in d[()]],
                response_times_s=[float(x) for x in qa["response_times_s"]], score=float(qa["score"]),
                scripted=bool(qa["scripted"]), complete=bool(qa["complete"]),
                reverse_scored=[bool(x) for x in qa["reverse_scored"]], attrs=extra)
    fields = [k for k in ALL_FIELDS if k in g] + sorted(k for k in g if k not in ALL_FIELDS
                                                        and k not in ("questionnaires", EXTERNAL_GROUP))
    external = sorted(g[EXTERNAL_GROUP].keys()) if EXTERNAL_GROUP in g else []
    return StoredTrial(key=trial_key(int(attrs["trial_index"]), str(attrs["mode"])),
                       trial_index=int(attrs["trial_index"]), mode=str(attrs["mode"]), kind=str(attrs["kind"]),
                       tau=float(attrs["tau"]), seed=int(attrs["seed"]), complete=bool(attrs["complete"]),
                       attrs=attrs, questionnaires=qs, path=path, group=g.name, n_samples=int(attrs["n_samples"]),
                       fields=fields, external=external)


def _read_events(f: h5py.File) -> list[Event]:
    g = f["events"]
    times = g["time"].asstr()[()]
    kinds = g["kind"].asstr()[()]
    idx = g["trial_index"][()]
    texts = g["text"].asstr()[()]
    return [Event(str(t), str(k), None if int(i) == NO_TRIAL else int(i), str(x))
            for t, k, i, x in zip(times, kinds, idx, texts)]


def _read_attempts(f: h5py.File, group: str, path: Path) -> list[StoredTrial]:
    """The earlier attempts under ``/aborted`` (or ``/practice_aborted``), sorted by index, then attempt."""
    out = []
    for name, g in (f[group].items() if group in f else []):
        t = _read_trial(g, path=path)
        t.key = name
        out.append((t.trial_index, int(ABORTED_NAME.match(name).group("k")), t))
    return [t for _, _, t in sorted(out, key=lambda x: x[:2])]


def read_participant(path: PathLike) -> ParticipantData:
    """Read a participant file (everything but the samples, which load lazily).

    Raises :class:`StorageError` naming the file for a missing, foreign, damaged or
    newer-schema file.
    """
    path = Path(path)
    with _open_read(path) as f:
        _check_structure(f, path)
        try:
            attrs = _attrs_dict(f)
            trials = sorted((_read_trial(g, path=path) for g in f["trials"].values()), key=lambda t: t.trial_index)
            aborted = _read_attempts(f, "aborted", path)
            prot = f["protocol"]
            return ParticipantData(
                path=path, participant=str(attrs["participant"]), attrs=attrs,
                protocol_text=prot.asstr()[()], protocol_sha256=str(attrs["protocol_sha256"]),
                software_version=str(attrs["software_version"]), simulated=bool(attrs.get("simulated", False)),
                schedule=[(p.mode, p.seed) for p in _schedule(f)], schedule_meta=_attrs_dict(f["schedule"]),
                device={k[len("device_"):]: v for k, v in attrs.items() if k.startswith("device_")},
                events=_read_events(f), trials=trials, aborted=aborted,
                practice=sorted((_read_trial(g, path=path) for g in f.get(PRACTICE_GROUP, {}).values()),
                                key=lambda t: t.trial_index),
                practice_aborted=_read_attempts(f, PRACTICE_ABORTED, path), practice_plan=read_practice_plan(f),
                info=read_participant_info(f), tuning=read_recommendation(f))
        except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
            raise StorageError(f"{path}: damaged ({_one_line(exc)})") from None


def session_state(path: PathLike, *, questionnaire_names: list[str]) -> SessionState:
    """What remains to do for a participant: see :class:`SessionState`.

    Skips: the last ``skip``, ``unskip`` or ``repeat`` event of a trial decides whether
    it is skipped (a ``repeat`` or an ``unskip`` after a ``skip`` makes it due again).
    ``closed``: finished, and a ``finish`` event comes after every ``repeat`` and
    ``unskip``.
    """
    data = read_participant(path)
    names = list(questionnaire_names)
    planned = [PlannedTrial(i + 1, m, s) for i, (m, s) in enumerate(data.schedule)]
    complete = [t.trial_index for t in data.trials if t.complete]
    missing: dict[int, list[str]] = {}
    for t in data.trials:
        if t.complete:
            lack = [n for n in names if n not in t.questionnaires or not t.questionnaires[n].complete]
            if lack:
                missing[t.trial_index] = lack
    incomplete: dict[int, int] = {}
    repeats: dict[int, int] = {}
    for t in data.trials:
        if not t.complete:
            incomplete[t.trial_index] = incomplete.get(t.trial_index, 0) + 1
    for t in data.aborted:
        if t.complete:
            repeats[t.trial_index] = repeats.get(t.trial_index, 0) + 1
        else:
            incomplete[t.trial_index] = incomplete.get(t.trial_index, 0) + 1
    last: dict[int, str] = {}
    closed = False
    for ev in data.events:
        if ev.kind in ("skip", "repeat", "unskip") and ev.trial_index is not None:
            last[ev.trial_index] = ev.kind
        if ev.kind in ("repeat", "unskip", "finish"):
            closed = ev.kind == "finish"
    done = set(complete)
    skipped = sorted(i for i, k in last.items() if k == "skip" and i not in done and 1 <= i <= len(planned))
    nxt = next((p for p in planned if p.index not in done and p.index not in skipped), None)
    return SessionState(path=data.path, participant=data.participant, protocol_sha256=data.protocol_sha256,
                        planned=planned, complete=sorted(complete), missing_questionnaires=missing,
                        incomplete_attempts=incomplete, repeats=repeats, skipped=skipped, next_trial=nxt,
                        finished=nxt is None and not missing, closed=closed and nxt is None and not missing)
