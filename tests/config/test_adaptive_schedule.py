"""The schedule of an adaptive protocol: the tuning trials, then a counterbalanced comparison."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from softnash_study.config.protocol import load_protocol
from softnash_study.config.schedule import check_schedule_matches, make_schedule, parse_schedule, pilot_schedule
from softnash_study.config.schedule import schedule_to_yaml
from softnash_study.config.tuning import adaptive_order

ADAPTIVE = Path(__file__).resolve().parents[2] / "protocols" / "softnash-adaptive.yaml"


@pytest.mark.parametrize("pairs", [1, 2, 3])
def test_each_condition_holds_each_comparison_position_equally_often_over_two_participants(pairs):
    t = load_protocol(ADAPTIVE).protocol.tuning.model_copy(update={"comparison_trials": pairs})
    orders = [adaptive_order(t, k)[t.tuning_trials:] for k in range(2)]
    for pos in range(2 * pairs):
        assert Counter(o[pos] for o in orders) == Counter({"CLASSIC": 1, "RECOMMENDED": 1})
    for o in orders:
        assert Counter(o) == Counter({"CLASSIC": pairs, "RECOMMENDED": pairs})
    assert adaptive_order(t, 0)[:t.tuning_trials] == ["TUNE"] * t.tuning_trials


def test_the_schedule_file_round_trips_and_matches_its_protocol():
    lp = load_protocol(ADAPTIVE)
    s = make_schedule(lp, participants=4)
    assert s.design == "adaptive" and s.balance_notes == []
    seeds = [t.seed for p in s.participants for t in p.trials]
    assert len(set(seeds)) == len(seeds)
    back = parse_schedule(schedule_to_yaml(s))
    assert back == s
    check_schedule_matches(back, lp)
    assert make_schedule(lp, participants=3).balance_notes  # one participant left unpaired is said
    pilot = pilot_schedule(lp, "X01")
    assert pilot.modes[:lp.protocol.tuning.tuning_trials] == ["TUNE"] * lp.protocol.tuning.tuning_trials
    assert pilot.modes == pilot_schedule(lp, "X01").modes


def test_a_mode_named_like_the_adaptive_trials_is_refused():
    from softnash_study.config.protocol import parse_protocol
    from softnash_study.errors import SoftNashError

    text = ADAPTIVE.read_text().replace("{name: NASH_2, kind: softnash, tau: 2}", "{name: TUNE, kind: softnash, tau: 2}")
    with pytest.raises(SoftNashError, match="TUNE is the name of the adaptive trials"):
        parse_protocol(text)


def test_the_planned_length_counts_the_tuning_and_comparison_trials():
    from softnash_study.config.duration import session_duration

    p = load_protocol(ADAPTIVE).protocol
    d = session_duration(p, questionnaire_items={})
    assert d.n_trials == p.tuning.tuning_trials + 2 * p.tuning.comparison_trials == len(adaptive_order(p.tuning, 1))
    assert d.trials_s == d.n_trials * (p.trial.countdown_s + p.trial.duration_s)
