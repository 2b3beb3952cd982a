"""Benchmark of the tau tuner on simulated participants (run: ``python benchmarks/bench_tuning.py``).

For each of N simulated participants (default 12) of ``protocols/softnash-adaptive.yaml``:

1. the oracle: a grid of fixed-tau trials on the same simulated person (``--grid`` taus on the
   tuning block's range and scale, each averaged over ``--seeds`` target seeds); the oracle
   tau minimises the mean objective J on that grid;
2. the tuner: ``tuning_trials`` trials chosen by the Bayesian optimiser, then its recommended tau;
3. random search: the same number of trials at taus drawn from the grid, recommending the best one seen;
4. fixed tau = 2.

The objective is metrics-only (the simulated participant gives no ratings):
J = rms_mm / RMS_SCALE + conflict_J / CONFLICT_SCALE.  Each method's tau is scored by J
averaged over the oracle's target seeds (new trials on the same person), and its regret is

    regret = (J(tau_method) - min_grid J) / (max_grid J - min_grid J)

per participant (0 = the oracle, 1 = the worst tau of the grid).  Prints a table per
participant, the medians, the spread of the oracle taus, and writes two figures
(``--figures DIR``): tau chosen vs trial number, and each person's oracle curve with the
tuner's posterior mean and the recommended taus.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from softnash_study.config.protocol import load_protocol
from softnash_study.config.tuning import ObjectiveTerm
from softnash_study.simulator import adaptive
from softnash_study.tuning import objective, optimiser

ROOT = Path(__file__).resolve().parents[1]
RMS_SCALE_MM = 1.0  #: 1 mm of RMS error
CONFLICT_SCALE_J = 0.05  #: about a fifth of the hard fixture's conflict in a 20 s trial


def oracle(p, t, pids, taus, seeds):
    jobs = [adaptive.TauJob(pid, float(tau), s) for pid in pids for tau in taus for s in seeds]
    rows = adaptive.simulate_taus(p, jobs)
    J = objective.costs(t, rows).reshape(len(pids), len(taus), len(seeds)).mean(axis=2)
    return J


def score(p, t, pids, tau_of, seeds):
    jobs = [adaptive.TauJob(pid, float(tau_of[pid]), s) for pid in pids for s in seeds]
    return objective.costs(t, adaptive.simulate_taus(p, jobs)).reshape(len(pids), len(seeds)).mean(axis=1)


def figures(out: Path, runs, taus, J, t) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 4))
    for r in runs:
        ax.plot(range(1, len(r.taus) + 1), r.taus, marker="o", lw=1, ms=3)
    ax.set_yscale("log" if t.parameter.log_scale else "linear")
    ax.set_xlabel("tuning trial")
    ax.set_ylabel("tau chosen")
    ax.set_title("tau chosen per trial (one line per simulated participant)")
    fig.tight_layout()
    fig.savefig(out / "tuning-tau-by-trial.png", dpi=110)
    plt.close(fig)
    n = len(runs)
    cols = 4
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(12, 2.6 * ((n + cols - 1) // cols)), squeeze=False)
    grid = optimiser.tau_grid(t)
    for i, (r, ax) in enumerate(zip(runs, axes.flat)):
        costs = objective.costs(t, r.rows)
        gp, mu, sd = optimiser._fit(t, r.participant, r.taus, list(costs))
        m, s = gp.predict(optimiser._unit(t, grid)[:, None], return_std=True)
        ax.fill_between(grid, mu + sd * (m - 2 * s), mu + sd * (m + 2 * s), alpha=0.25, label="posterior +-2 sd")
        ax.plot(grid, mu + sd * m, lw=1, label="posterior mean")
        ax.plot(taus, J[i], "k.-", lw=0.8, label="oracle grid")
        ax.plot(r.taus, costs, "rx", ms=4, label="tuning trials")
        ax.axvline(r.recommendation.tau, color="r", lw=0.8)
        ax.set_xscale("log" if t.parameter.log_scale else "linear")
        ax.set_title(r.participant, fontsize=9)
    for ax in axes.flat[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6)
    fig.supxlabel("tau")
    fig.supylabel("objective J")
    fig.tight_layout()
    fig.savefig(out / "tuning-posterior.png", dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=12)
    ap.add_argument("--grid", type=int, default=9, help="taus of the oracle grid")
    ap.add_argument("--seeds", type=int, default=2, help="target seeds per oracle point")
    ap.add_argument("--protocol", type=Path, default=ROOT / "protocols" / "softnash-adaptive.yaml")
    ap.add_argument("--figures", type=Path, default=None)
    ap.add_argument("--range", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
                    help="the tuned tau range instead of the protocol's (e.g. 0.1 20: past the range that is safe "
                         "on the Omega.6, for the simulator only)")
    a = ap.parse_args()
    p = load_protocol(a.protocol).protocol
    t = p.tuning.model_copy(update={"objective": {"rms_mm": ObjectiveTerm(weight=1.0, scale=RMS_SCALE_MM),
                                                  "conflict_J": ObjectiveTerm(weight=1.0, scale=CONFLICT_SCALE_J)}})
    if a.range is not None:
        t = t.model_copy(update={"parameter": t.parameter.model_copy(update={"range": list(a.range)})})
    pids = [f"SIM{i:02d}" for i in range(1, a.participants + 1)]
    lo, hi = t.parameter.range
    taus = np.geomspace(lo, hi, a.grid) if t.parameter.log_scale else np.linspace(lo, hi, a.grid)
    seeds = [900_000 + s for s in range(a.seeds)]
    t0 = time.perf_counter()
    J = oracle(p, t, pids, taus, seeds)
    t1 = time.perf_counter()
    runs = adaptive.tune_simulated(p, t, pids, lambda pid, k: 500_000 + k)
    t2 = time.perf_counter()
    rand = adaptive.tune_simulated(p, t, pids, lambda pid, k: 500_000 + k, choose=adaptive.random_choice(1))
    rand_tau = {r.participant: r.taus[int(np.argmin(objective.costs(t, r.rows)))] for r in rand}
    methods = {"tuner": {r.participant: r.recommendation.tau for r in runs}, "random": rand_tau,
               "tau=2": {pid: 2.0 for pid in pids}}
    scored = {name: score(p, t, pids, tau_of, seeds) for name, tau_of in methods.items()}
    t3 = time.perf_counter()
    best, worst = J.min(axis=1), J.max(axis=1)
    regret = {name: (v - best) / (worst - best) for name, v in scored.items()}
    print(f"{len(pids)} participants, tau in [{lo:g}, {hi:g}], oracle grid {a.grid} taus x {a.seeds} seeds, "
          f"{t.tuning_trials} tuning trials")
    print(f"{'participant':12s} {'oracle tau':>10s} {'tuner tau':>10s} [95 % range]      {'random tau':>10s} "
          f"{'regret tuner':>12s} {'random':>7s} {'tau=2':>7s}")
    for i, pid in enumerate(pids):
        rec = runs[i].recommendation
        print(f"{pid:12s} {taus[np.argmin(J[i])]:10.3g} {rec.tau:10.3g} [{rec.tau_low:6.3g}, {rec.tau_high:6.3g}] "
              f"{rand_tau[pid]:10.3g} {regret['tuner'][i]:12.3f} {regret['random'][i]:7.3f} {regret['tau=2'][i]:7.3f}")
    print("median regret: " + ", ".join(f"{k} {np.median(v):.3f}" for k, v in regret.items()))
    ot = taus[np.argmin(J, axis=1)]
    print(f"oracle taus: min {ot.min():.3g}, median {np.median(ot):.3g}, max {ot.max():.3g}; "
          f"distinct {len(set(ot.round(6)))} of {len(pids)}")
    print(f"time: oracle {t1 - t0:.1f} s, tuner {t2 - t1:.1f} s, random + scoring {t3 - t2:.1f} s")
    if a.figures is not None:
        figures(a.figures, runs, taus, J, t)
        print(f"figures in {a.figures}")


if __name__ == "__main__":
    main()
