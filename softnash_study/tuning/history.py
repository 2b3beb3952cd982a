"""A participant's tuning history from the stored trials (docs/tuning.md, "In the file").

The optimiser is a pure function of the history, so a session that resumes, ``analyze`` and
the uninterrupted session all rebuild it the same way: from each TUNE trial's stored tau, the
metrics stored with it (``tuning_rms_mm``, ``tuning_conflict_J``, ``tuning_nfi``) and its
questionnaire scores (soas, tlx), in the order of ``tuning_index``.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from softnash_study.config.tuning import OBJECTIVE_METRICS, TUNE_MODE, Tuning
from softnash_study.errors import InputError


def tune_trials(trials: Sequence[Any]) -> list[Any]:
    """The complete TUNE trials (StoredTrial-like: mode, complete, attrs), in tuning order."""
    out = [t for t in trials if t.mode == TUNE_MODE and t.complete]
    return sorted(out, key=lambda t: int(t.attrs["tuning_index"]))


def history(tuning: Tuning, trials: Sequence[Any]) -> tuple[list[float], list[dict[str, float]]]:
    """(taus, objective rows) of the stored TUNE trials; the rows hold every term the objective needs."""
    taus, rows = [], []
    for k, t in enumerate(tune_trials(trials), start=1):
        if int(t.attrs["tuning_index"]) != k:
            raise InputError(f"{t.key}: tuning_index {t.attrs['tuning_index']}, expected {k} (a tuning trial is missing)")
        row = {m: float(t.attrs[f"tuning_{m}"]) for m in OBJECTIVE_METRICS}
        for name in tuning.ratings:
            q = t.questionnaires.get(name)
            row[name] = float(q.score) if q is not None and q.complete else math.nan
        taus.append(float(t.tau))
        rows.append(row)
    return taus, rows
