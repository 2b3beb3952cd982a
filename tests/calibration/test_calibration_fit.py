"""``softnash calibrate`` fit: synthetic recovery, a held-out prediction, resume and determinism.

The target table is simulated at known values with the same common random numbers the
fit uses, so the known values are an exact minimiser (loss 0); the fit starts from the
protocol's own (distant) values and must come back within its sensitivity-based +-2 sd.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from softnash_study.calibration import fit, spec
from softnash_study.calibration.run import calibrate
from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[2]
FREE = ["population.effort_scale=0.5:3:log", "controller.classic.stiffness_N_per_m=100:1500:log"]
TRUTH = [1.6, 300.0]  # the protocol's own values are 1.05 and 600
KW = dict(studies=1, participants=3, seed=5, budget=20)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    text = (ROOT / "protocols" / "quick.yaml").read_text().replace("duration_s: 5 ", "duration_s: 3 ")
    (d / "p.yaml").write_text(text)
    lp = load_protocol(d / "p.yaml")
    truth, _ = spec.apply_values(lp.protocol, spec.parse_spec(FREE), TRUTH)
    means = fit.simulate_means(truth, fit.make_plan(lp, studies=1, participants=3, seed=5))
    rows = ["mode,metric,mean,sd,n"] + [f"{m},{k},{mu!r},{se * math.sqrt(n)!r},{n}"
                                        for (m, k), (mu, se, n) in sorted(means.items()) if se > 0]
    (d / "t.csv").write_text("\n".join(rows) + "\n")
    res = calibrate(d / "p.yaml", target=d / "t.csv", free=FREE, out=d / "cal.yaml", hold_out=["nfi"], **KW)
    return d, lp, means, res


def test_recovers_the_known_values_within_their_uncertainty(case):
    _, _, _, res = case
    for j, (p, true) in enumerate(zip(res.problem.params, TRUTH)):
        u_hat, u_true = p.to_unit(res.values[p.path]), p.to_unit(true)
        assert abs(u_hat - u_true) <= 2 * res.sensitivity.sd_unit[j] + 1e-9, (p.path, res.values[p.path])
    # the classic stiffness moves CLASSIC's RMS and conflict: the targets pin it down, close to the truth
    k = [p.path for p in res.problem.params].index("controller.classic.stiffness_N_per_m")
    assert res.sensitivity.pinned[k]
    assert res.values["controller.classic.stiffness_N_per_m"] == pytest.approx(300, rel=0.1)
    assert res.requested <= KW["budget"] and not any(res.on_bound)


def test_held_out_metric_is_predicted_within_its_target_interval(case):
    _, _, means, res = case
    held = [r for r in res.rows if r["role"] == "held-out"]
    assert {r["metric"] for r in held} == {"nfi"} and len(held) == 2  # CLASSIC and NASH_2 (NONE has no NFI)
    for r in held:
        assert r["target_low"] <= r["simulated"] <= r["target_high"], r
    # the loss is the documented sum of squared standardised residuals of the fitted targets
    z = [r["z"] for r in res.rows if r["role"] == "fit"]
    assert res.loss == pytest.approx(sum(x * x for x in z))


def test_calibrated_protocol_and_report_files(case):
    d, lp, _, res = case
    text = res.out.read_text()
    cal = load_protocol(res.out).protocol
    assert cal.controller.classic.stiffness_N_per_m == pytest.approx(res.values["controller.classic.stiffness_N_per_m"])
    assert np.mean(cal.population.effort_scale) == pytest.approx(res.values["population.effort_scale"])
    import hashlib

    assert hashlib.sha256((d / "t.csv").read_bytes()).hexdigest() in text and "loss" in text.splitlines()[3]
    assert "# 1/N^2, robot effort" in text  # the input's comments are kept
    assert {p.name for p in res.folder.iterdir()} >= {"fit_table.csv", "sensitivity.csv", "fit.png", "fit.pdf",
                                                     "fit.svg", "evaluations.jsonl", "run.json"}
    header = (res.folder / "fit_table.csv").read_text().splitlines()[0]
    assert header.startswith("mode,metric,role,target,target_low,target_high")


def test_same_seed_replays_the_fit_from_the_saved_evaluations(case):
    d, _, _, res = case
    again = calibrate(d / "p.yaml", target=d / "t.csv", free=FREE, out=d / "cal.yaml", hold_out=["nfi"], **KW)
    assert again.evaluations == 0  # every point the seeded optimiser asks for is in evaluations.jsonl
    assert again.values == res.values and again.loss == res.loss


def test_simulation_is_deterministic_for_a_seed(case):
    _, lp, means, _ = case
    plan = fit.make_plan(lp, studies=1, participants=3, seed=5)
    truth, _ = spec.apply_values(lp.protocol, spec.parse_spec(FREE), TRUTH)
    assert fit.simulate_means(truth, plan) == means


def test_other_arguments_are_refused_in_the_same_folder(case):
    d, _, _, _ = case
    before = (d / "cal.yaml").read_text()
    res = CliRunner().invoke(app, ["calibrate", str(d / "p.yaml"), "--target", str(d / "t.csv"), "--free", FREE[0],
                                   "--free", FREE[1], "--studies", "1", "--participants", "3", "--seed", "6",
                                   "--budget", "20", "--out", str(d / "cal.yaml"), "--hold-out", "nfi"])
    assert res.exit_code == 2 and "holds evaluations of a different calibration (seed differ)" in res.output
    assert (d / "cal.yaml").read_text() == before


def test_calibrated_protocol_simulates_unchanged(case, tmp_path):
    d, _, _, res = case
    out = CliRunner().invoke(app, ["simulate", str(res.out), "-n", "2", "--data", str(tmp_path / "sim"), "--workers", "1"])
    assert out.exit_code == 0, out.output
    assert len(list((tmp_path / "sim").glob("*.h5"))) == 2
    assert yaml.safe_load(res.out.read_text())["study"]["name"] == "softnash-quick"


def test_fast_path_means_equal_the_recorded_trials_means(case):
    """simulate_means runs the metrics-only fast path; the same plan through simulate_batch's
    recorded trials (sample arrays, metrics recomputed from them) gives the same means."""
    from softnash_study.analysis.metrics import balanced_scores, trial_metrics
    from softnash_study.control.modes import compute_gains
    from softnash_study.simulator.batch import simulate_batch

    _, lp, means, _ = case
    plan = fit.make_plan(lp, studies=1, participants=3, seed=5)
    truth, _ = spec.apply_values(lp.protocol, spec.parse_spec(FREE), TRUTH)
    (specs,) = plan.studies
    recs = simulate_batch(truth, specs, gains=compute_gains(truth), dtype=np.float64)
    assert all(r.complete for r in recs)
    rows = [dict(trial_metrics(r.samples, dt=truth.trial.dt)._asdict(), participant=sp.participant, mode=sp.mode)
            for sp, r in zip(specs, recs)]
    bs = balanced_scores(np.array([r["rms_mm"] for r in rows]), np.array([r["conflict_J"] for r in rows]))
    for r, b in zip(rows, bs):
        r["balanced_score"] = b
    for (mode, metric), (mu, _, n) in means.items():
        pm = {}
        for r in rows:
            if r["mode"] == mode and math.isfinite(r[metric]):
                pm.setdefault(r["participant"], []).append(r[metric])
        assert len(pm) == n
        assert mu == pytest.approx(np.mean([np.mean(v) for v in pm.values()]), rel=1e-9), (mode, metric)


def test_dask_workers_give_the_same_fit_as_one_process(case, tmp_path):
    """Evaluations on a LocalCluster of two worker processes: the same evaluations, in the same
    order, and the same fitted values as in this process."""
    pytest.importorskip("distributed")
    d, _, _, _ = case
    kw = dict(KW, budget=10)
    one = calibrate(d / "p.yaml", target=d / "t.csv", free=FREE, out=tmp_path / "a" / "cal.yaml", workers=1, **kw)
    two = calibrate(d / "p.yaml", target=d / "t.csv", free=FREE, out=tmp_path / "b" / "cal.yaml", workers=2, **kw)
    assert one.where == "this process" and two.where == "2 dask worker(s)"
    assert two.evaluations == one.evaluations == 10 + 2 * len(FREE)
    assert (one.folder / "evaluations.jsonl").read_text() == (two.folder / "evaluations.jsonl").read_text()
    assert one.values == two.values and one.loss == two.loss
