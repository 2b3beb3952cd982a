"""What the experimenter sees before and after a session: its estimated length and
the table of every trial in the participant's file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

#: assumed seconds per questionnaire item when the file has no answer times yet
SECONDS_PER_ITEM = 6.0


@dataclass
class TrialSummary:
    trial_index: int
    mode: str
    complete: bool
    rms_mm: float
    conflict_J: float
    timing: str
    soas: float = float("nan")
    tlx: float = float("nan")


def timing_text(attrs: dict) -> str:
    """``p50/p99/max us, late k`` from a trial's timing attributes."""
    nan = float("nan")
    return (f"{attrs.get('timing_period_p50_us', nan):.0f}/{attrs.get('timing_period_p99_us', nan):.0f}/"
            f"{attrs.get('timing_period_max_us', nan):.0f} us, late {attrs.get('timing_late_count', 0)}")


def questionnaire_seconds(questionnaires: Sequence, path: Optional[Path]) -> float:
    """Seconds for one trial's questionnaires: the mean answering time stored in the file
    (``duration_s`` of the answers typed so far), else :data:`SECONDS_PER_ITEM` per item."""
    from softnash_study import storage

    if path is not None and path.exists():
        times = {}
        for t in storage.read_participant(path).trials:
            for name, q in t.questionnaires.items():
                d = q.attrs.get("duration_s")
                if d is not None and not q.scripted and math.isfinite(float(d)):
                    times.setdefault(name, []).append(float(d))
        if times and all(q.name in times for q in questionnaires):
            return sum(sum(v) / len(v) for v in times.values())
    return SECONDS_PER_ITEM * sum(q.n_items for q in questionnaires)


def estimate_text(n_trials: int, *, countdown_s: float, trial_s: float, questionnaire_s: float) -> str:
    """``trials x (countdown + trial + questionnaires)``, with the total in minutes."""
    total = n_trials * (countdown_s + trial_s + questionnaire_s)
    return (f"estimated session length: {n_trials} trial(s) x ({countdown_s:g} s countdown + {trial_s:g} s trial + "
            f"~{questionnaire_s:.0f} s questionnaires) = about {total / 60:.0f} min" if total >= 90 else
            f"estimated session length: {n_trials} trial(s) x ({countdown_s:g} s countdown + {trial_s:g} s trial + "
            f"~{questionnaire_s:.0f} s questionnaires) = about {total:.0f} s")


def file_table(path: Path) -> list[TrialSummary]:
    """One row per trial stored in ``/trials`` (all runs of the command), in schedule order:
    RMS error and conflict energy recomputed from the samples, scores, timing."""
    from softnash_study import storage
    from softnash_study.analysis.metrics import trial_metrics

    rows = []
    for t in storage.read_participant(path).trials:
        rms = conf = float("nan")
        if t.n_samples > 0:
            m = trial_metrics(t.load_samples(), dt=1.0 / float(t.attrs["sample_rate_hz"]))
            rms, conf = float(m.rms_mm), float(m.conflict_J)
        qs = t.questionnaires
        rows.append(TrialSummary(t.trial_index, t.mode, t.complete, rms, conf, timing_text(t.attrs),
                                 soas=qs["soas"].score if "soas" in qs else float("nan"),
                                 tlx=qs["tlx"].score if "tlx" in qs else float("nan")))
    return rows
