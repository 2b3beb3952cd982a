"""The metrics-only fast path equals the metrics computed from the recorded samples of the same trials."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softnash_study.control.modes import compute_gains
from softnash_study.simulator import fastpath
from softnash_study.simulator.fastpath import simulate_metrics
from softnash_study.analysis.metrics import trial_metrics
from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.simulator.batch import TrialSpec, simulate_batch
from softnash_study.simulator.participant import participant_seed

N_STEPS = 4000  # 4 s trials: fade-in, deviations (none before 2 s) and the participant's delay all happen


@pytest.fixture(scope="module")
def paper():
    return load_protocol("protocols/softnash-omega6.yaml").protocol


def _specs(protocol, participants=("P01", "P02")):
    return [TrialSpec(pid, participant_seed(11, pid), i + 1, m, 5000 + 17 * i + 101 * j)
            for j, pid in enumerate(participants) for i, m in enumerate(protocol.mode_names)]


def _assert_metrics_equal(protocol, specs, fast, n):
    recs = simulate_batch(protocol, specs, dtype=np.float64, n_samples=n)
    assert len(fast) == len(recs)
    for rec, f in zip(recs, fast):
        ref = trial_metrics(rec.samples, dt=protocol.trial.dt)
        assert f.complete == rec.complete
        assert f.n_used == ref.n_used
        for name in ("rms_mm", "conflict_J", "assist_Ns", "nfi"):
            a, b = getattr(f, name), getattr(ref, name)
            if math.isnan(b):
                assert math.isnan(a), (rec.mode, name)
            else:
                assert a == pytest.approx(b, rel=1e-9, abs=0.0 if b else 1e-300), (rec.mode, name, a, b)


@pytest.mark.parametrize("slack", [16, None])
def test_fast_path_metrics_equal_those_of_the_recorded_samples(paper, slack, monkeypatch):
    """With a history window of a few rows (it slides every 16 steps) and with the default one."""
    if slack is not None:
        monkeypatch.setattr(fastpath, "WINDOW_SLACK", slack)
    specs = _specs(paper)
    fast = simulate_metrics(paper, specs, gains=compute_gains(paper), n_samples=N_STEPS, batch=len(paper.modes))
    _assert_metrics_equal(paper, specs, fast, N_STEPS)
    # the trials differ (a test that compared zeros would pass trivially)
    assert len({round(f.rms_mm, 9) for f in fast}) == len(fast)
    assert all(f.conflict_J > 0 for f, s in zip(fast, specs) if s.mode != "NONE")


def test_fast_path_follows_the_passivity_controller(paper):
    """With safety.passivity: control the controller changes the force; the sums still match the samples."""
    text = open("protocols/softnash-omega6.yaml").read().replace("safety:\n", "safety:\n  passivity: control\n", 1)
    p = parse_protocol(text)
    assert p.safety.passivity == "control"
    specs = _specs(p, ("P05",))
    fast = simulate_metrics(p, specs, n_samples=N_STEPS, batch=len(specs))
    _assert_metrics_equal(p, specs, fast, N_STEPS)


def test_a_trial_gives_the_same_metrics_in_any_batch(paper):
    specs = _specs(paper, ("P03",))
    alone = [simulate_metrics(paper, [s], n_samples=N_STEPS, batch=1)[0] for s in specs[:3]]
    together = simulate_metrics(paper, specs[:3], n_samples=N_STEPS, batch=3)
    assert alone == together


def test_a_faulting_trial_keeps_the_metrics_of_its_samples_up_to_the_fault(paper):
    """A velocity limit below the tracking speed aborts trials; the sums stop where the record stops."""
    text = open("protocols/softnash-omega6.yaml").read().replace("max_velocity_m_s: 1.5", "max_velocity_m_s: 0.03")
    p = parse_protocol(text)
    specs = _specs(p, ("P04",))
    fast = simulate_metrics(p, specs, n_samples=N_STEPS, batch=len(specs))
    assert any(not f.complete for f in fast)
    _assert_metrics_equal(p, specs, fast, N_STEPS)
