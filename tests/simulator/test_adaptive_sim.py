"""Adaptive trials on simulated participants: each tau chosen from that participant's own history."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softnash_study.config.protocol import load_protocol
from softnash_study.control.modes import compute_gains
from softnash_study.errors import InputError
from softnash_study.simulator import adaptive
from softnash_study.tuning import objective, optimiser

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def setup():
    p = load_protocol(ROOT / "protocols" / "softnash-adaptive.yaml").protocol
    p = p.model_copy(update={"trial": p.trial.model_copy(update={"duration_s": 1.5})})
    t = p.tuning.model_copy(update={
        "tuning_trials": 4,
        "objective": {"rms_mm": p.tuning.objective["rms_mm"], "conflict_J": p.tuning.objective["conflict_J"]},
        "acquisition": p.tuning.acquisition.model_copy(update={"initial_trials": 2, "restarts": 1})})
    return p, t


def test_ad_hoc_tau_gains_equal_the_protocol_modes(setup):
    p, _ = setup
    ad_hoc = compute_gains(adaptive.tau_protocol(p, [2.0])).modes[0]
    fixed = compute_gains(p).mode("NASH_2")
    np.testing.assert_array_equal(ad_hoc.G, fixed.G)
    assert ad_hoc.tau == 2.0


def test_every_choice_is_the_optimisers_choice_from_the_stored_history(setup):
    p, t = setup
    runs = adaptive.tune_simulated(p, t, ["A1", "B2"], lambda pid, k: 100 + k)
    for run in runs:
        assert len(run.choices) == len(run.rows) == t.tuning_trials
        for k in range(t.tuning_trials):
            prefix = run.rows[:k]
            again = optimiser.choose_next(t, run.participant, run.taus[:k], list(objective.costs(t, prefix)))
            assert again.tau == run.choices[k].tau
        assert [c.method for c in run.choices] == ["initial", "initial", "ei", "ei"]
        rec = optimiser.recommend(t, run.participant, run.taus, list(objective.costs(t, run.rows)))
        assert run.recommendation == rec
    # the same trial on the same person at the same tau gives the same metrics (batched or not)
    again = adaptive.simulate_taus(p, [adaptive.TauJob("B2", runs[1].taus[2], 102, 3)])
    assert again[0]["rms_mm"] == pytest.approx(runs[1].rows[2]["rms_mm"], rel=1e-9)


def test_a_rating_objective_is_refused_on_the_simulator(setup):
    p, _ = setup
    with pytest.raises(InputError, match="gives no ratings \\(tlx\\)"):
        adaptive.tune_simulated(p, p.tuning, ["A1"], lambda pid, k: k)
