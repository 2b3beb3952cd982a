"""The release test on the simulator: a released stylus with zero damping, the SDK's windowed velocity,
nobody holding it (devices/release.py; docs/controller.md section 10).

- every mode of every shipped protocol settles, and its fixture never gives back more energy
  than its spring stored (``X <= 0``, recomputed here from the recorded samples);
- a tau = 50 mode diverges with ``passivity: off`` (the velocity fault ends it), is flagged by
  ``observe`` and stays bounded with ``control``; the default test ends it at the first rise of energy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from softnash_study.config.protocol import Protocol, load_protocol
from softnash_study.control import compute_gains
from softnash_study.devices.release import ENERGY_TOL_J, release_test
from softnash_study.devices.sim import SimDevice
from softnash_study.records import FLAG_PASSIVITY_ACTIVE, FLAG_PASSIVITY_NEGATIVE

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted(p for p in (ROOT / "protocols").glob("*.yaml") if "modes" in (yaml.safe_load(p.read_text()) or {}))
OFFSET = 0.02


def released(protocol: Protocol, mode: str, **kw):
    with SimDevice(max_force_N=protocol.safety.max_force_N, protocol=protocol, unheld_damping_Ns_per_m=0.0,
                   velocity_window_s=0.020) as dev:
        report = release_test(dev, protocol, compute_gains(protocol), mode, offset_m=OFFSET, **kw)
        last = dev.last_force.copy()
    return report, last


def excess_energy(report, protocol: Protocol, mode: str) -> np.ndarray:
    """X_k = sum_{j<=k} F_{j-1} . (p_j - p_{j-1}) + e_k'K_p e_k / 2 - e_r'K_p e_r / 2 from the samples."""
    g = compute_gains(protocol).mode(mode)
    Kp = 0.5 * (g.K[:, :3] + g.K[:, :3].T)
    S = report.samples
    e = S["position"] - protocol.safety.workspace.center
    W = np.concatenate([[0.0], np.cumsum((S["force"][:-1] * np.diff(S["position"], axis=0)).sum(axis=1))])
    stored = 0.5 * np.einsum("ki,ij,kj->k", e, Kp, e)
    return W + stored - stored[0]


def with_tau_50(passivity: str) -> Protocol:
    data = load_protocol(ROOT / "protocols" / "softnash-omega6.yaml").protocol.model_dump()
    data["modes"].append({"name": "NASH_50", "kind": "softnash", "tau": 50})
    data["safety"]["passivity"] = passivity
    return Protocol.model_validate(data)


def test_the_shipped_protocols_are_found():
    assert {p.name for p in SHIPPED} >= {"softnash-omega6.yaml", "quick.yaml"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_mode_of_every_shipped_protocol_settles_released(path):
    protocol = load_protocol(path).protocol
    for mode in protocol.mode_names:
        r, last = released(protocol, mode)
        assert r.ended_early is None and r.settled, (path.name, mode, r.verdict)
        assert r.offset_at_release_m == pytest.approx(OFFSET, abs=1e-3)
        assert r.final_speed_m_s < 0.005 and r.peak_speed_m_s < protocol.safety.max_velocity_m_s
        X = excess_energy(r, protocol, mode)
        assert X.max() <= ENERGY_TOL_J and r.excess_energy_J == pytest.approx(max(X.max(), 0.0), abs=1e-12)
        if mode != "NONE":  # the fixture brings the handle back to the target
            assert r.final_distance_m < 1e-3
        np.testing.assert_array_equal(last, 0.0)  # the test ends with zero force


def test_tau_50_diverges_with_passivity_off_and_observe_flags_it():
    for passivity in ("off", "observe"):
        p = with_tau_50(passivity)
        r, last = released(p, "NASH_50", release_s=10.0, stop_on_energy_rise=False)
        assert r.ended_early and r.ended_early.startswith("velocity fault"), r.verdict
        assert r.release_s < 5.0 and r.peak_speed_m_s > 0.9 * p.safety.max_velocity_m_s
        assert r.excess_energy_J > 0.1  # joules the fixture put in beyond its spring's
        np.testing.assert_array_equal(last, 0.0)
        flagged = np.count_nonzero(r.samples["flags"] & FLAG_PASSIVITY_NEGATIVE)
        assert (flagged > 100) == (passivity == "observe")
        assert not np.any(r.samples["flags"] & FLAG_PASSIVITY_ACTIVE)


def test_tau_50_stays_bounded_with_passivity_control():
    p = with_tau_50("control")
    r, _ = released(p, "NASH_50", release_s=10.0, stop_on_energy_rise=False)
    assert r.ended_early is None and r.release_s == pytest.approx(10.0)
    assert r.peak_speed_m_s < 0.2  # against the velocity fault at 1.5 m/s with passivity off
    dist = np.linalg.norm(r.samples["position"] - p.safety.workspace.center, axis=1)
    assert dist.max() < 1.5 * OFFSET
    # bounded, not merely slower: the last 2 s move no more than the 2 s after the release
    speed = np.linalg.norm(r.samples["velocity"], axis=1)
    assert speed[-2000:].max() <= 1.05 * speed[:2000].max()
    assert np.count_nonzero(r.samples["flags"] & FLAG_PASSIVITY_ACTIVE) > 100


def test_the_default_test_ends_at_the_first_rise_of_energy():
    p = with_tau_50("off")
    r, last = released(p, "NASH_50", release_s=4.0)
    assert r.ended_early and r.ended_early.startswith("energy rose"), r.verdict
    assert not r.settled and r.release_s < 0.5
    X = excess_energy(r, p, "NASH_50")
    assert X[-1] > ENERGY_TOL_J and X[:-1].max() <= ENERGY_TOL_J  # it stopped at the first sample above
    np.testing.assert_array_equal(last, 0.0)
