"""Counterbalanced schedules: which participant runs which modes in which order, with which trial seeds.

A schedule is fixed before the first session and stored as YAML next to the protocol
(``schedules/*.yaml``); ``softnash run`` reads a participant's row from it.

Modules: ``design`` (the designs, the trial seeds, :func:`make_schedule`, the pilot
order) and ``files`` (the YAML text, :func:`write_schedule`, :func:`load_schedule` and
the checks against the protocol).  This package re-exports their public names.
"""

from softnash_study.config.schedule.design import (
    DESIGNS,
    MAX_PARTICIPANTS,
    SEED_LIMIT,
    BalanceCounts,
    ParticipantSchedule,
    Schedule,
    ScheduledTrial,
    balance_counts,
    balance_notes,
    distinct_seeds,
    latin_design,
    make_schedule,
    participant_id,
    participant_row,
    pilot_schedule,
    random_orders,
    williams_design,
)
from softnash_study.config.schedule.files import (
    check_schedule_matches,
    default_schedule_path,
    find_default_schedule,
    load_schedule,
    parse_schedule,
    schedule_to_yaml,
    write_schedule,
)

__all__ = [
    "DESIGNS", "MAX_PARTICIPANTS", "SEED_LIMIT", "BalanceCounts", "ParticipantSchedule", "Schedule", "ScheduledTrial",
    "balance_counts", "balance_notes", "check_schedule_matches", "default_schedule_path", "distinct_seeds",
    "find_default_schedule", "latin_design", "load_schedule", "make_schedule", "parse_schedule", "participant_id",
    "participant_row", "pilot_schedule", "random_orders", "schedule_to_yaml", "williams_design", "write_schedule",
]
