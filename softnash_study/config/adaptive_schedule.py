"""The schedule of an adaptive protocol (one with a ``tuning:`` block; docs/tuning.md).

Each participant runs ``tuning_trials`` TUNE trials, whose tau the optimiser chooses during
the session, then the comparison block of :func:`~softnash_study.config.tuning.adaptive_order`
(the comparison mode and RECOMMENDED, ABBA for even and BAAB for odd participants).  The trial
seeds come from the same seed stream as a fixed design's (:func:`~softnash_study.config.schedule.make_schedule`).
"""

from __future__ import annotations

import numpy as np

from softnash_study import __version__
from softnash_study.config.protocol import LoadedProtocol
from softnash_study.config.schedule.design import (
    _KEY_TRIAL_SEEDS, ParticipantSchedule, Schedule, ScheduledTrial, distinct_seeds, participant_id,
)
from softnash_study.config.tuning import adaptive_order, schedule_mode_names


def adaptive_schedule(loaded_protocol: LoadedProtocol, *, participants: int, seed: int) -> Schedule:
    """An adaptive protocol's schedule: the tuning trials, then the counterbalanced comparison
    (:func:`~softnash_study.config.tuning.adaptive_order`); trial seeds as for a fixed design."""
    p = loaded_protocol.protocol
    orders = [adaptive_order(p.tuning, k) for k in range(participants)]
    n = len(orders[0])
    seeds = distinct_seeds(np.random.SeedSequence(seed, spawn_key=(_KEY_TRIAL_SEEDS,)), participants * n)
    width = max(2, len(str(participants)))
    rows = [ParticipantSchedule(participant_id(k, width=width), k % 2 + 1,
                                [ScheduledTrial(m, seeds[k * n + j]) for j, m in enumerate(order)])
            for k, order in enumerate(orders)]
    used = [m for m in schedule_mode_names(p) if any(m in o for o in orders)]
    notes = [f"{participants} participants: the comparison order is balanced over each 2 participants, "
             "one left unpaired"] if participants % 2 else []
    return Schedule(study=p.study.name, protocol_sha256=loaded_protocol.sha256, design="adaptive", seed=seed,
                    modes=used, participants=rows, balance_notes=notes, sequences=2,
                    generated_by=f"softnash-study {__version__}")
