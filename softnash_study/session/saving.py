"""The session's commits, with a rescue file when one fails.

A failed commit (a full disk, a lock timeout) changes nothing committed; the trial's
samples and the answers known so far then go to a rescue file
(:mod:`softnash_study.storage.rescue`) and the session stops with exit 6 and one
line naming the file and the command that imports it once space is freed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from softnash_study.errors import StorageError
from softnash_study.records import QuestionnaireResult, TrialRecord


def _rescued(exc: StorageError, path: Path, what: str, rescue_dir: Optional[Path], **kw) -> StorageError:
    from softnash_study.storage.rescue import write_rescue

    try:
        rescue = write_rescue(path, rescue_dir, reason=str(exc), **kw)
    except StorageError as exc2:
        return StorageError(f"{exc}; {what} could not be kept either: {exc2}")
    return StorageError(f"{exc}; {what} is kept in {rescue}: free space, then run `softnash recover {rescue} "
                        f"--data {path.parent}` and the same command to resume")


def save_trial(path: Path, record: TrialRecord, *, questionnaires: Optional[dict[str, QuestionnaireResult]] = None,
               events: Optional[list] = None, rescue_dir: Optional[Path] = None, prepared=None) -> None:
    """Commit a trial (with its scripted answers and events), or keep it in a rescue file;
    ``prepared``: its chunks filtered since the trial ended (``storage.prepare_commit``)."""
    from softnash_study import storage

    try:
        storage.commit_trial(path, record, questionnaires=questionnaires, events=events, prepared=prepared)
    except StorageError as exc:
        raise _rescued(exc, path, f"trial {record.trial_index}", rescue_dir, record=record,
                       questionnaires=questionnaires, events=events, prepared=prepared) from None


def save_answers(path: Path, trial_index: int, key: str, results: dict[str, QuestionnaireResult], *,
                 rescue_dir: Optional[Path] = None) -> None:
    """Commit questionnaires of a stored trial, or keep them (with the trial) in a rescue file."""
    from softnash_study import storage

    try:
        storage.commit_questionnaires(path, key, results)
    except StorageError as exc:
        stored = storage.read_participant(path).trial(trial_index)
        if stored is None:
            raise
        raise _rescued(exc, path, f"the answers of trial {trial_index}", rescue_dir, record=stored.to_record(),
                       questionnaires={**{n: q for n, q in stored.questionnaires.items() if q.complete},
                                       **results}) from None
