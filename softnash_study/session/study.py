"""The study folder: where a protocol's schedules and participant files are.

They are found from the protocol file, never from the current folder, so a session
started from any folder uses the same schedule and the same data::

    <study>/protocols/softnash-omega6.yaml     the protocol
    <study>/schedules/*.yaml                   its schedules (softnash schedule)
    <study>/data/P03.h5                        participant files
    <study>/pilot/P03.h5                       pilot sessions (--pilot: a generated order)

The protocol's ``study:`` block may name other folders (``schedules_dir``,
``data_dir``, ``pilot_dir``), relative to the protocol file.  A session runs a
participant's row of the one schedule made for this protocol; when there is none it
refuses, naming every schedule file found and why it does not match, unless
``--pilot`` asks for a generated order (stored as ``design: pilot``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from softnash_study.config.protocol import LoadedProtocol
from softnash_study.errors import InputError, ScheduleError


@dataclass(frozen=True)
class StudyFolders:
    schedules: Path
    data: Path
    pilot: Path


@dataclass(frozen=True)
class PlannedSchedule:
    """A participant's planned trials ``[(mode, seed)]``, the metadata stored in
    ``/schedule`` and a line saying where they come from."""

    trials: list[tuple[str, int]]
    meta: dict[str, Any]
    source: str


def study_folders(loaded: LoadedProtocol) -> StudyFolders:
    """The protocol's schedules, data and pilot folders (absolute)."""
    if loaded.path is None:
        raise InputError("the protocol has no file, so it has no study folder; pass --data and --schedule")
    proto_dir = Path(loaded.path).resolve().parent
    study = proto_dir.parent
    s = loaded.protocol.study

    def folder(value: Optional[str], default: str) -> Path:
        return (proto_dir / value).resolve() if value else study / default

    return StudyFolders(schedules=folder(s.schedules_dir, "schedules"), data=folder(s.data_dir, "data"),
                        pilot=folder(s.pilot_dir, "pilot"))


def _why_not(path: Path, loaded: LoadedProtocol, pid: str) -> str:
    """Why a schedule file cannot give ``pid``'s order for this protocol ('' if it can)."""
    from softnash_study.config import schedule as sch

    try:
        s = sch.load_schedule(path)
    except ScheduleError as exc:
        return f"not a valid schedule ({str(exc).split(': ', 1)[-1]})"
    if s.study != loaded.protocol.study.name:
        return f"made for study {s.study}, not {loaded.protocol.study.name}"
    if s.protocol_sha256 != loaded.sha256:
        return (f"protocol hash differs: made for {s.protocol_sha256[:12]}, this protocol is {loaded.sha256[:12]} "
                "(the protocol was edited since the schedule was made)")
    try:
        sch.check_schedule_matches(s, loaded)
    except ScheduleError as exc:
        return str(exc).split(": ", 1)[-1]
    if sch.participant_row(s, pid) is None:
        ids = s.participant_ids
        return f"{pid} is not in it ({ids[0]}..{ids[-1]})"
    return ""


def _from_file(loaded: LoadedProtocol, pid: str, path: Path) -> PlannedSchedule:
    from softnash_study.config import schedule as sch

    s = sch.load_schedule(path)
    sch.check_schedule_matches(s, loaded)
    row = sch.participant_row(s, pid)
    if row is None:
        ids = s.participant_ids
        raise InputError(f"--participant: {pid} is not in {path} ({ids[0]}..{ids[-1]}); "
                         "add participants with softnash schedule or pass --schedule")
    position = s.participant_ids.index(pid) + 1
    meta = {"design": s.design, "sequence": int(row.sequence), "schedule_file": str(path),
            "schedule_row": position, "schedule_seed": int(s.seed), "pilot": False}
    return PlannedSchedule([(t.mode, int(t.seed)) for t in row.trials], meta,
                           f"schedule {path}, row {position} ({pid}, sequence {row.sequence})")


def plan_for(loaded: LoadedProtocol, pid: str, *, schedule: Optional[Path], folders: StudyFolders,
             pilot: bool) -> PlannedSchedule:
    """The planned trials of a new participant (see the module docstring)."""
    from softnash_study.config import schedule as sch

    if pilot:
        if schedule is not None:
            raise InputError("--pilot runs a generated order; leave out --schedule (or --pilot)")
        row = sch.pilot_schedule(loaded, pid)
        meta = {"design": "pilot", "sequence": 0, "schedule_file": "", "schedule_row": 0,
                "schedule_seed": int(loaded.protocol.study.seed), "pilot": True}
        return PlannedSchedule([(t.mode, int(t.seed)) for t in row.trials], meta, "a generated pilot order (--pilot)")
    if schedule is not None:
        return _from_file(loaded, pid, Path(schedule).resolve())
    folder = folders.schedules
    files = sorted(p for p in list(folder.glob("*.yaml")) + list(folder.glob("*.yml")) if p.is_file()) \
        if folder.is_dir() else []
    reasons = {p: _why_not(p, loaded, pid) for p in files}
    good = [p for p, why in reasons.items() if not why]
    if len(good) == 1:
        return _from_file(loaded, pid, good[0])
    if len(good) > 1:
        raise InputError(f"{len(good)} schedules in {folder} plan {pid}'s trials for this protocol: "
                         f"{', '.join(p.name for p in good)}; choose one with --schedule")
    found = "; ".join(f"{p.name}: {why}" for p, why in reasons.items()) if reasons else "none found"
    raise InputError(f"no schedule in {folder} plans {pid}'s trials for {loaded.path} ({found}); make one with "
                     f"`softnash schedule {loaded.path} -n N --out {folder}/NAME.yaml`, or pass --schedule, "
                     "or --pilot for a generated order")
