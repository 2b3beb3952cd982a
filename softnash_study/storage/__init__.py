"""Per-participant HDF5 files: crash-safe commits, reading, verification and resume state.

One file per participant (``data/P03.h5``) holds the protocol text as run, the planned
schedule, one group per trial with its samples and questionnaires, the earlier attempts
of re-run trials and the experimenter's event log (``docs/data-format.md``).

Modules, by job (each imports only those above it)::

    atomic   the one atomic write (atomic_write, atomic_write_text), fsync, the writer lock
    journal  the undo journal of a commit in place
    rewrite  a commit that drops objects: the file rewritten without them
    layout   names, required attributes, compression, attribute values; Event, PlannedTrial
    checks   validation of what a caller asks to write
    verify   opening for reading, structure checks (verify_file)
    chunks   a trial's sample chunks filtered (shuffle, gzip, fletcher32) ahead of its commit
    procedure  practice trials (/practice) and participant information (/participant)
    read     read_participant, session_state (the resume rules)
    tuning   the adaptive protocol's per-trial tuning record and /tuning (the recommendation)
    write    create_participant_file, commit_trial, commit_questionnaires, append_events,
             retire_trial, write_participant

This package re-exports the public names; callers use ``storage.commit_trial`` etc.
"""

from softnash_study.storage.atomic import (
    atomic_write,
    atomic_write_figure,
    atomic_write_text,
    lock_holder,
    lock_path,
    participant_lock,
    tmp_path,
)
from softnash_study.storage.chunks import PreparedSamples, prepare_commit
from softnash_study.storage.journal import journal_path
from softnash_study.storage.layout import ABORTED_NAME, EVENT_KINDS, Event, PlannedTrial
from softnash_study.storage.procedure import (
    ParticipantInfo, PracticeSlot, PracticeState, commit_practice, commit_practice_questionnaires, practice_state,
)
from softnash_study.storage.read import ParticipantData, SessionState, StoredTrial, read_participant, session_state
from softnash_study.storage.tuning import commit_recommendation
from softnash_study.storage.verify import is_hdf5, verify_file
from softnash_study.storage.write import (
    append_events,
    commit_questionnaires,
    commit_trial,
    create_participant_file,
    retire_trial,
    write_participant,
)

__all__ = [
    "ABORTED_NAME", "EVENT_KINDS", "Event", "ParticipantData", "ParticipantInfo", "PlannedTrial", "PracticeSlot",
    "PracticeState", "PreparedSamples", "SessionState", "StoredTrial", "append_events", "atomic_write",
    "atomic_write_figure", "atomic_write_text", "commit_practice", "commit_practice_questionnaires",
    "commit_questionnaires", "commit_recommendation", "commit_trial", "create_participant_file", "is_hdf5",
    "journal_path", "lock_holder", "lock_path", "participant_lock", "practice_state", "prepare_commit",
    "read_participant", "retire_trial", "session_state", "tmp_path", "verify_file", "write_participant",
]
