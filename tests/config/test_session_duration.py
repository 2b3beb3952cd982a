"""The planned session length: each part recomputed from the protocol's settings."""

from __future__ import annotations

from types import SimpleNamespace

from softnash_study.config.duration import CONFIRM_S, INFO_FIELD_S, ITEM_S, format_duration, session_duration
from softnash_study.config.procedure import Breaks, Familiarization


def protocol(**kw):
    trial = SimpleNamespace(duration_s=60.0, countdown_s=3.0)
    return SimpleNamespace(modes=[object()] * 8, trial=trial, **kw)


def test_trials_and_questionnaires_only():
    d = session_duration(protocol(), questionnaire_items={"soas": 10, "tlx": 6})
    assert d.trials_s == 8 * 63
    assert d.questionnaires_s == 8 * ((10 + 6) * ITEM_S + 2 * CONFIRM_S)
    assert d.total_s == d.trials_s + d.questionnaires_s
    assert d.familiarization_s == d.breaks_s == d.info_s == 0


def test_every_part_adds_up():
    fam = Familiarization.model_validate({"trials": [{"mode": "NONE", "duration_s": 60},
                                                     {"mode": "first_scheduled", "duration_s": 30}]})
    br = Breaks(after_each_trial_s=30, every_n_trials=4, duration_s=120)
    form = SimpleNamespace(fields=[1, 2, 3])
    p = protocol(familiarization=fam, breaks=br, participant_info=form)
    d = session_duration(p, questionnaire_items={"soas": 10}, n_trials=8)
    assert d.familiarization_s == (3 + 60) + (3 + 30)
    assert d.breaks_s == 6 * 30 + 120  # after trials 1-3, 5-7: 30 s; after 4: 120 s; none after 8
    assert d.info_s == 3 * INFO_FIELD_S
    assert abs(d.total_s - (d.info_s + d.familiarization_s + d.trials_s + d.questionnaires_s + d.breaks_s)) < 1e-9
    skipped = session_duration(p, questionnaire_items={"soas": 10}, n_trials=8, familiarization=False, info=False)
    assert skipped.total_s == d.total_s - d.familiarization_s - d.info_s
    text = "\n".join(d.lines())
    assert "familiarization (2 practice trials)" in text and "total" in text and format_duration(d.total_s) in text


def test_practice_questionnaires_count_when_the_block_asks_them():
    fam = Familiarization.model_validate({"questionnaires": True, "trials": [{"mode": "NONE", "duration_s": 10}]})
    d = session_duration(protocol(familiarization=fam), questionnaire_items={"tlx": 6})
    assert d.familiarization_s == 13 + 6 * ITEM_S + CONFIRM_S


def test_format_duration():
    assert [format_duration(s) for s in (45, 750, 3900, 59.6)] == ["45 s", "12 min 30 s", "1 h 05 min", "1 min 00 s"]
