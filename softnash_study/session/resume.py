"""Which file and which trials a session works on: the participant's path, the planned
schedule, and the checks that a resume continues what the file started.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from softnash_study.config.protocol import LoadedProtocol
from softnash_study.errors import InputError
from softnash_study.ids import check_participant_id


def participant_path(data_dir: Path, pid: str) -> Path:
    """``DATA/<ID>.h5``, refusing anything that would land outside ``data_dir``."""
    check_participant_id(pid, what="--participant")
    base = Path(data_dir).resolve()
    path = (base / f"{pid}.h5").resolve()
    if path.parent != base:
        raise InputError(f"--participant: {pid!r} would write outside {data_dir}")
    return path


def check_resume(path: Path, pid: str, loaded: LoadedProtocol, schedule_path: Optional[Path], backend: str,
                 planned: list[tuple[str, int]]) -> None:
    """A resume continues what the file started: the same device backend (the file's
    ``simulated`` flag and its trials must agree) and, when ``--schedule`` is given
    again, the same planned order and seeds as stored in ``/schedule``."""
    from softnash_study import storage
    from softnash_study.config import schedule as sch

    started_on = storage.read_participant(path).device.get("backend")
    if started_on is not None and started_on != backend:
        raise InputError(f"--device: {path} was started on device {started_on}; resume it with --device {started_on}")
    if schedule_path is not None:
        s = sch.load_schedule(schedule_path)
        sch.check_schedule_matches(s, loaded)
        row = sch.participant_row(s, pid)
        if row is None or [(t.mode, int(t.seed)) for t in row.trials] != planned:
            raise InputError(f"--schedule: {schedule_path} plans a different order or seeds for {pid} than {path} "
                             "(its /schedule is used on resume; leave out --schedule)")
