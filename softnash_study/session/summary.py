"""What the experimenter sees before and after a session: the questionnaires' time for its
estimated length (:func:`softnash_study.config.duration.session_duration`) and the table of
every trial in the participant's file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence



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
    (``duration_s`` of the answers typed so far), else the estimate of
    :func:`softnash_study.config.duration.questionnaire_time_s`."""
    from softnash_study import storage
    from softnash_study.config.duration import questionnaire_time_s

    if path is not None and path.exists():
        times = {}
        for t in storage.read_participant(path).trials:
            for name, q in t.questionnaires.items():
                d = q.attrs.get("duration_s")
                if d is not None and not q.scripted and math.isfinite(float(d)):
                    times.setdefault(name, []).append(float(d))
        if times and all(q.name in times for q in questionnaires):
            return sum(sum(v) / len(v) for v in times.values())
    return questionnaire_time_s({q.name: q.n_items for q in questionnaires})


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
