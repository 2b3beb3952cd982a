"""Counterbalanced schedules: which participant runs which modes in which order, with which trial seeds.

A schedule is fixed before the first session and stored as YAML next to the
protocol (``schedules/*.yaml``); ``softnash run`` reads a participant's row from it.

Designs
-------
``williams``
    Balanced Latin square (Williams 1949).  For ``n`` modes the first row is
    ``c = (0, 1, n-1, 2, n-2, 3, ...)``, i.e. ``c_0 = 0`` and for ``j >= 1``
    ``c_j = (j+1)//2`` (``j`` odd) or ``n - j//2`` (``j`` even); row ``i`` is
    ``r_ij = (c_j + i) mod n``.  Even ``n`` gives ``n`` rows, odd ``n`` the ``n`` rows
    followed by their mirror images (``2n`` rows).  Within the full block each mode
    appears equally often at each position and each ordered pair ``(a, b)``, ``a != b``,
    is adjacent (``a`` directly followed by ``b``) equally often: once (even ``n``) or
    twice (odd ``n``).
``latin``
    Cyclic Latin square ``r_ij = (i + j) mod n``: positions balanced, carryover not
    (mode ``s`` is always followed by ``s + 1``).
``random``
    An independent seeded random permutation per participant (no balance).

Which mode label stands for which design symbol, and the order of the design's
rows, are drawn from the seed.  Participant ``k`` (0-based) gets row ``k mod R`` of
the shuffled design (``R`` rows), so the first ``R`` participants form one complete
block, the next ``R`` the second, and so on.  A schedule for more participants
extends one for fewer: ``P01..P12`` are the same in the 12- and the 16-participant
schedule of the same protocol and seed (orders and trial seeds).

Trial seeds
-----------
One seed per (participant, trial), ``0 <= seed < 2**31``, drawn in participant-major
order from ``SeedSequence(seed, spawn_key=(_KEY_TRIAL_SEEDS,))`` (each 32-bit word
shifted right by one bit), skipping values already drawn, so all seeds of a schedule
are distinct and the draw is prefix-stable.

Modules
-------
``design``  the designs, the trial seeds, :func:`make_schedule`, :func:`pilot_schedule`, balance notes
``files``   YAML out (:func:`write_schedule`, atomic) and in (:func:`load_schedule`), matching a
            schedule to its protocol (:func:`check_schedule_matches`, :func:`find_default_schedule`)
"""

from softnash_study.config.schedule.design import (  # noqa: F401  (re-exported)
    BalanceCounts,
    DESIGNS,
    MAX_PARTICIPANTS,
    ParticipantSchedule,
    SEED_LIMIT,
    Schedule,
    ScheduledTrial,
    balance_counts,
    balance_notes,
    distinct_seeds,
    latin_design,
    make_schedule,
    participant_id,
    pilot_schedule,
    random_orders,
    williams_design,
)
from softnash_study.config.schedule.files import (  # noqa: F401
    check_schedule_matches,
    default_schedule_path,
    find_default_schedule,
    load_schedule,
    parse_schedule,
    participant_row,
    schedule_to_yaml,
    write_schedule,
)

__all__ = [
    "BalanceCounts", "DESIGNS", "MAX_PARTICIPANTS", "ParticipantSchedule", "SEED_LIMIT", "Schedule",
    "ScheduledTrial", "balance_counts", "balance_notes", "check_schedule_matches", "default_schedule_path",
    "distinct_seeds", "find_default_schedule", "latin_design", "load_schedule", "make_schedule",
    "parse_schedule", "participant_id", "participant_row", "pilot_schedule", "random_orders",
    "schedule_to_yaml", "williams_design", "write_schedule",
]
