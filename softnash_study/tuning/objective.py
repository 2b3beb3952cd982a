"""The tuning objective: a weighted sum of normalised per-trial metrics and ratings (a cost).

    J_i = sum_k  w_k * m_{k,i} / s_k

for trial i, with ``m_k`` one of rms_mm, conflict_J, nfi (per-trial metrics,
docs/metrics.md) or soas, tlx (questionnaire scores) and ``s_k`` the term's ``scale``
(``normalise: scale``) or the mean |m_k| over the participant's first ``baseline_trials``
tuning trials (``normalise: baseline``; while fewer trials exist, over those there are, so
every cost is a function of the history alone).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from softnash_study.config.tuning import Tuning
from softnash_study.errors import InputError


def scales(tuning: Tuning, rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """The normalising scale s_k of every objective term, given the participant's tuning trials."""
    out = {}
    for name, term in tuning.objective.items():
        if term.normalise == "scale":
            out[name] = float(term.scale)
            continue
        first = [abs(float(r[name])) for r in rows[: tuning.baseline_trials]]
        s = float(np.mean(first)) if first else float("nan")
        if not (math.isfinite(s) and s > 0):
            raise InputError(f"tuning.objective.{name}: the baseline (mean |{name}| over the first "
                             f"{len(first)} trials) is {s:g}; use normalise: scale")
        out[name] = s
    return out


def costs(tuning: Tuning, rows: Sequence[Mapping[str, float]]) -> np.ndarray:
    """The objective J_i of every row (one row per tuning trial, in trial order)."""
    if not rows:
        return np.zeros(0)
    for i, r in enumerate(rows):
        for name in tuning.objective:
            if name not in r or not math.isfinite(float(r[name])):
                raise InputError(f"tuning trial {i}: {name} is missing or not finite, got {r.get(name)!r}")
    s = scales(tuning, rows)
    return np.array([sum(t.weight * float(r[n]) / s[n] for n, t in tuning.objective.items()) for r in rows])
