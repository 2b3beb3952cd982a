"""``softnash status``: where every participant of a data folder stands.

One :class:`ParticipantStatus` per ``*.h5`` file (and, with no file yet, per session
starting now and, given the protocol, per participant its schedules plan): trials complete, skipped, with an
incomplete attempt only, and left; what comes next; whether the session is finished
(closed by the experimenter, or by a scripted run); the last activity; the
experimenter's repeats, skips and undos; and the process running it now, if any.
The file is only read.  A file recorded blind shows no mode names.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

from softnash_study.errors import SoftNashError


@dataclass
class ParticipantStatus:
    participant: str
    path: str
    planned: int
    complete: list[int]
    skipped: list[int]
    incomplete: list[int]
    left: list[int]
    next: str
    finished: bool
    last_activity: str
    repeats: int = 0
    skips: int = 0
    undone_skips: int = 0
    running: str = ""
    blind: bool = False
    started: bool = True  # False: no file yet (planned by a schedule, or starting now)
    problem: str = ""
    events: list[str] = field(default_factory=list)
    #: adaptive protocol: the stored recommendation ``/tuning`` (None: none yet, not adaptive, or blind)
    recommended_tau: Optional[float] = None
    recommended_range: Optional[list[float]] = None  #: 95 % range of the optimum over posterior samples
    tuning_done: Optional[int] = None  #: adaptive protocol: complete tuning trials so far

    def as_dict(self) -> dict:
        return asdict(self)


def _questionnaire_names(protocol_text: str, source: str) -> list[str]:
    from softnash_study.config.protocol import parse_protocol

    return [q.name for q in parse_protocol(protocol_text, source=source).questionnaires]


def running_by(path: Path) -> str:
    """'process 1234 since 10:02' when a live session holds the participant's lock, else ''."""
    from softnash_study import storage

    holder = storage.lock_holder(path)
    if holder is None:
        return ""
    pid, since = holder
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return ""
    except PermissionError:
        pass
    return f"process {pid} since {since}"


def participant_status(path: Path) -> ParticipantStatus:
    """The status of one participant file (a damaged file is reported, not raised)."""
    from softnash_study import storage

    path = Path(path)
    try:
        data = storage.read_participant(path)
        qnames = _questionnaire_names(data.protocol_text, f"{path}:/protocol")
        st = storage.session_state(path, questionnaire_names=qnames)
    except SoftNashError as exc:
        return ParticipantStatus(participant=path.stem, path=str(path), planned=0, complete=[], skipped=[],
                                 incomplete=[], left=[], next="", finished=False, last_activity="",
                                 running=running_by(path), problem=str(exc))
    blind = bool(data.attrs.get("blind", False))
    done = set(st.complete) | set(st.skipped)
    incomplete = sorted(i for i in st.incomplete_attempts if i not in done and data.trial(i) is not None)
    left = [p.index for p in st.planned if p.index not in done]
    if st.missing_questionnaires:
        i = min(st.missing_questionnaires)
        nxt = f"questionnaires of trial {i} ({', '.join(st.missing_questionnaires[i])})"
    elif st.next_trial is not None:
        nxt = f"trial {st.next_trial.index}" + ("" if blind else f" ({st.next_trial.mode})")
    elif st.closed:
        nxt = "nothing: finished"
    else:
        nxt = "finish (all trials done; the experimenter may still repeat one)"
    tuning = {} if blind or not data.tuning else data.tuning  # blind: no tau at all
    times = [str(data.attrs.get("modified", data.attrs.get("created", "")))] + [e.time for e in data.events]
    kinds = [e.kind for e in data.events]
    return ParticipantStatus(
        participant=data.participant, path=str(path), planned=len(st.planned), complete=st.complete,
        skipped=st.skipped, incomplete=incomplete, left=left, next=nxt, finished=st.closed,
        last_activity=max(t for t in times if t) if any(times) else "", repeats=kinds.count("repeat"),
        skips=kinds.count("skip"), undone_skips=kinds.count("unskip"), running=running_by(path), blind=blind,
        recommended_tau=tuning.get("recommended_tau"),
        recommended_range=[tuning["tau_low"], tuning["tau_high"]] if "tau_low" in tuning else None,
        tuning_done=sum(1 for t in data.trials if t.mode == "TUNE" and t.complete) if data.adaptive else None,
        events=[f"{e.time} {e.kind}" + (f" trial {e.trial_index}" if e.trial_index else "") + (f": {e.text}" if e.text else "")
                for e in data.events])


def _not_started(pid: str, path: Path, planned: int, running: str) -> ParticipantStatus:
    """A participant without a file: planned by a schedule, or starting now (a lock, no trial yet)."""
    return ParticipantStatus(participant=pid, path=str(path), planned=planned, complete=[], skipped=[], incomplete=[],
                             left=list(range(1, planned + 1)), next="trial 1", finished=False, last_activity="",
                             running=running, started=False)


def study_status(folder: Path, scheduled: Optional[dict[str, int]] = None) -> list[ParticipantStatus]:
    """Every participant file of a data folder, in participant order; also a session starting
    now (its lock, no file yet) and the ``scheduled`` participants (ID -> trials) without a file."""
    from softnash_study.errors import InputError

    folder = Path(folder)
    if not folder.is_dir() and scheduled is None:
        raise InputError(f"DATA: {folder} is not a folder of participant files")
    rows = {p.stem: participant_status(p) for p in folder.glob("*.h5") if p.is_file()} if folder.is_dir() else {}
    for lock in folder.glob("*.h5.lock") if folder.is_dir() else []:
        path = lock.with_suffix("")
        running = running_by(path)
        if path.stem not in rows and running:
            rows[path.stem] = _not_started(path.stem, path, (scheduled or {}).get(path.stem, 0), running)
    for pid, n in (scheduled or {}).items():
        if pid not in rows:
            rows[pid] = _not_started(pid, folder / f"{pid}.h5", n, "")
    return [rows[k] for k in sorted(rows)]


def _scheduled(loaded, folder: Path) -> dict[str, int]:
    """ID -> number of trials of every participant that a schedule in ``folder`` plans for this protocol."""
    from softnash_study.config import schedule as sch
    from softnash_study.errors import ScheduleError

    out: dict[str, int] = {}
    for f in sorted(list(folder.glob("*.yaml")) + list(folder.glob("*.yml"))) if folder.is_dir() else []:
        try:
            s = sch.load_schedule(f)
            sch.check_schedule_matches(s, loaded)
        except ScheduleError:
            continue
        out.update({r.id: len(r.trials) for r in s.participants})
    return out


def status_of(target: Path) -> tuple[Path, list[ParticipantStatus]]:
    """``softnash status TARGET``: a data folder, or a protocol file (its study's data folder,
    with the participants its schedules plan who have not started yet)."""
    target = Path(target)
    if target.is_file() and target.suffix in (".yaml", ".yml"):
        from softnash_study.config.protocol import load_protocol
        from softnash_study.session.study import study_folders

        loaded = load_protocol(target)
        folders = study_folders(loaded)
        return folders.data, study_status(folders.data, _scheduled(loaded, folders.schedules))
    return target, study_status(target)
