"""The familiarization and breaks blocks: their schema, the practice plan and the break rule b(k)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from softnash_study.config.procedure import (
    FIRST_SCHEDULED,
    Breaks,
    Familiarization,
    check_practice_modes,
    practice_plan,
    practice_seed,
)


def fam(*trials, **kw):
    return Familiarization.model_validate({"trials": list(trials), **kw})


def test_practice_plan_resolves_first_scheduled_and_keeps_order():
    f = fam({"mode": "NONE", "duration_s": 60, "instruction": "move freely"},
            {"mode": FIRST_SCHEDULED, "duration_s": 30}, {"mode": "CLASSIC", "duration_s": 30})
    plan = practice_plan(f, study_seed=7, participant="P03", first_mode="NASH_2")
    assert [(p.index, p.mode, p.duration_s) for p in plan] == [(1, "NONE", 60), (2, "NASH_2", 30), (3, "CLASSIC", 30)]
    assert plan[0].instruction == "move freely" and plan[1].instruction is None
    assert f.duration_s == 120
    assert practice_plan(None, study_seed=7, participant="P03", first_mode="X") == []


def test_practice_seeds_differ_per_participant_and_index_and_are_reproducible():
    seeds = {(pid, i): practice_seed(7, pid, i) for pid in ("P01", "P02") for i in (1, 2, 3)}
    assert len(set(seeds.values())) == 6
    assert practice_seed(7, "P01", 2) == seeds[("P01", 2)]
    assert practice_seed(8, "P01", 2) != seeds[("P01", 2)]
    assert all(0 <= s < 2 ** 31 for s in seeds.values())


def test_familiarization_refuses_bad_blocks():
    with pytest.raises(ValidationError, match="at least 1"):
        fam()
    with pytest.raises(ValidationError, match="greater than 0"):
        fam({"mode": "NONE", "duration_s": 0})
    with pytest.raises(ValidationError, match="Extra inputs"):
        fam({"mode": "NONE", "duration_s": 5, "seconds": 3})
    with pytest.raises(ValidationError, match="not true/false"):
        fam({"mode": "NONE", "duration_s": True})


def test_practice_modes_are_checked_against_the_protocol():
    f = fam({"mode": "NONE", "duration_s": 10}, {"mode": "NASH_9", "duration_s": 10})
    with pytest.raises(ValueError, match=r"^familiarization.trials\[1\].mode: must be a mode of the protocol \(NONE, CLASSIC\)"):
        check_practice_modes(f, ["NONE", "CLASSIC"], fade_s=1.0)
    short = fam({"mode": FIRST_SCHEDULED, "duration_s": 0.5})
    with pytest.raises(ValueError, match=r"^familiarization.trials\[0\].duration_s: must be at least the fades"):
        check_practice_modes(short, ["NONE"], fade_s=1.0)
    check_practice_modes(fam({"mode": FIRST_SCHEDULED, "duration_s": 1.0}), ["NONE"], fade_s=1.0)


@pytest.mark.parametrize("n", [1, 2, 5, 8, 13])
def test_break_rule_matches_its_definition(n):
    b = Breaks(after_each_trial_s=30, every_n_trials=4, duration_s=120)
    got = [b.after_trial(k, n) for k in range(1, n + 1)]
    want = [0.0 if k == n else (120.0 if k % 4 == 0 else 30.0) for k in range(1, n + 1)]
    assert got == want
    assert b.total_s(n) == sum(want)


def test_long_break_never_shorter_than_the_short_one_and_needs_both_keys():
    assert Breaks(after_each_trial_s=90, every_n_trials=2, duration_s=60).after_trial(2, 5) == 90
    assert Breaks().total_s(8) == 0
    with pytest.raises(ValidationError, match="duration_s: required with every_n_trials"):
        Breaks(every_n_trials=4)
    with pytest.raises(ValidationError, match="every_n_trials: required with duration_s"):
        Breaks(duration_s=60)
    with pytest.raises(ValidationError):
        Breaks(after_each_trial_s=-1)
