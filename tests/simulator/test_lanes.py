"""The vectorised metrics loop (simulator/lanes.py) gives the sums of the step-by-step loop, bit for bit.

The step-by-step loop (fastpath.metrics_kernel) calls the simulator's own sensor, servo and plant
functions; the lanes kernel writes the same operations out for 16 trials side by side.  Every
branch of the step is exercised: sensor noise and quantisation on and off, clipped forces, faults
that end a trial early, deliberate deviations, and a batch smaller than the lanes (padding).
"""

from __future__ import annotations

import numpy as np
import pytest

from softnash_study.config.protocol import parse_protocol
from softnash_study.simulator import fastpath
from softnash_study.records import FLAG_CLIPPED, FLAG_DEVIATING
from softnash_study.simulator.batch import TrialSpec, simulate_batch
from softnash_study.simulator.participant import participant_seed

N_STEPS = 8000


def _protocol(**edits):
    # deliberate deviations from 2 s on in most 8 s trials (the shipped 3-6 per minute would rarely show one)
    text = open("protocols/softnash-omega6.yaml").read()
    edits = {"population: {}": "population: {deviation_rate_per_min: [50.0, 60.0]}", **edits}
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new, 1)
    return parse_protocol(text)


VARIANTS = {
    "shipped": {},
    "exact sensor": {"position_noise_m: 1.0e-5": "position_noise_m: 0.0", "velocity_noise_m_s: 1.0e-4": "velocity_noise_m_s: 0.0",
                     "quantization_m: 1.0e-5": "quantization_m: 0.0"},
    # a 0.6 N force limit clips many steps; at 0.12 m/s some trials end early with a fault, others run to the end
    "clips and faults": {"max_force_N: 10.0": "max_force_N: 0.6", "max_velocity_m_s: 1.5": "max_velocity_m_s: 0.12"},
}


def _specs(protocol, participants):
    return [TrialSpec(pid, participant_seed(5, pid), i + 1, m, 900 + 31 * j + i)
            for j, pid in enumerate(participants) for i, m in enumerate(protocol.mode_names)]


def _rows(sums):
    return np.array([[s.rms_mm, s.conflict_J, s.assist_Ns, s.nfi, s.n_used, s.complete] for s in sums], dtype=float)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("participants", [("P01", "P02"), ("P03",)], ids=["16 trials", "8 trials, 8 padding lanes"])
def test_the_lanes_give_the_sums_of_the_step_by_step_loop(variant, participants, monkeypatch):
    p = _protocol(**VARIANTS[variant])
    specs = _specs(p, participants)
    calls = []
    kernel = fastpath.lanes_kernel
    monkeypatch.setattr(fastpath, "lanes_kernel", lambda *a: calls.append(1) or kernel(*a))
    on_lanes = fastpath.simulate_metrics(p, specs, n_samples=N_STEPS, batch=16)
    assert calls, "the lanes kernel did not run"
    monkeypatch.setattr(fastpath, "_servo_on_lanes", lambda protocol: False)
    calls.clear()
    step_by_step = fastpath.simulate_metrics(p, specs, n_samples=N_STEPS, batch=16)
    assert not calls
    a, b = _rows(on_lanes), _rows(step_by_step)
    assert np.array_equal(a, b, equal_nan=True), np.argwhere(~((a == b) | (np.isnan(a) & np.isnan(b))))
    if variant == "clips and faults":  # the branches did happen
        assert (a[:, 5] == 0).sum() >= 2 and (a[:, 5] == 1).sum() >= 1, a[:, 4:]
        rec = simulate_batch(p, specs[:1], n_samples=1000, dtype=np.float64)[0]
        assert ((rec.samples["flags"] & FLAG_CLIPPED) != 0).mean() > 0.1
    else:
        assert a[:, 5].all()
    rec = simulate_batch(p, specs[:4], n_samples=N_STEPS, dtype=np.float64)
    assert sum(((r.samples["flags"] & FLAG_DEVIATING) != 0).any() for r in rec) >= 2


def test_passivity_control_runs_step_by_step(monkeypatch):
    """The lanes do not compute the passivity controller's damping: such a protocol takes the step-by-step loop."""
    p = _protocol(**{"safety:\n": "safety:\n  passivity: control\n"})
    monkeypatch.setattr(fastpath, "lanes_kernel", lambda *a: pytest.fail("lanes used with passivity control"))
    sums = fastpath.simulate_metrics(p, _specs(p, ("P01",))[:2], n_samples=1000)
    assert all(s.n_used == 1000 for s in sums)
