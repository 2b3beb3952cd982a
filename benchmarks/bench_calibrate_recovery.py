"""Synthetic recovery with ``softnash calibrate`` on the paper's protocol (protocols/softnash-omega6.yaml).

A target table is simulated at known values of the free parameters with the same common
random numbers the fit uses; the fit starts from the protocol's own values and must come
back to the known values within +-2 sd of its sensitivity.  Trials are shortened
(``--seconds``; default 60 s, the paper's own length); everything else is the paper's protocol.  Prints the time, the evaluation count and the recovery.

    python benchmarks/bench_calibrate_recovery.py [--seconds 60] [--budget 30] [--participants 3] [--workers 0]
"""

from __future__ import annotations

import argparse
import math
import re
import tempfile
import time
from pathlib import Path

from softnash_study.calibration import fit, spec
from softnash_study.calibration.run import calibrate
from softnash_study.config.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[1]
FREE = ["population.effort_scale=0.5:3:log", "population.deviation_rate_per_min=0.5:20:log",
        "controller.classic.stiffness_N_per_m=100:1500:log"]
TRUTH = [1.6, 9.0, 300.0]  # the protocol's own values: 1.05, 4.5, 600


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--budget", type=int, default=30)
    ap.add_argument("--participants", type=int, default=3)
    ap.add_argument("--studies", type=int, default=1)
    ap.add_argument("--workers", type=int, default=0, help="dask worker processes (0: one per core; 1: no dask)")
    a = ap.parse_args()
    d = Path(tempfile.mkdtemp(prefix="calib-recovery-"))
    text = (ROOT / "protocols" / "softnash-omega6.yaml").read_text()
    text = re.sub(r"(?m)^(  duration_s:) *60\b", rf"\1 {a.seconds:g}", text)
    (d / "paper.yaml").write_text(text)
    lp = load_protocol(d / "paper.yaml")
    truth, _ = spec.apply_values(lp.protocol, spec.parse_spec(FREE), TRUTH)
    t0 = time.perf_counter()
    means = fit.simulate_means(truth, fit.make_plan(lp, studies=a.studies, participants=a.participants, seed=11))
    t_target = time.perf_counter() - t0
    rows = ["mode,metric,mean,sd,n"] + [f"{m},{k},{mu!r},{se * math.sqrt(n)!r},{n}"
                                        for (m, k), (mu, se, n) in sorted(means.items()) if se > 0]
    (d / "targets.csv").write_text("\n".join(rows) + "\n")
    res = calibrate(d / "paper.yaml", target=d / "targets.csv", free=FREE, studies=a.studies,
                    participants=a.participants, seed=11, budget=a.budget, out=d / "calibrated.yaml",
                    hold_out=["nfi", "balanced_score"], workers=a.workers)
    print(f"paper protocol, {len(lp.protocol.modes)} modes, {a.seconds:g} s trials, {a.studies} x {a.participants} "
          f"participants; target table {t_target:.1f} s (includes compilation)")
    print(f"calibration: {res.wall_s:.1f} s, {res.requested} optimiser evaluations + "
          f"{res.evaluations - res.requested} for the sensitivity on {res.where}, loss {res.loss:.4g}")
    ok = True
    for j, (p, true) in enumerate(zip(res.problem.params, TRUTH)):
        v, sd = res.values[p.path], res.sensitivity.sd_unit[j]
        within = abs(p.to_unit(v) - p.to_unit(true)) <= 2 * sd
        ok &= within
        print(f"  {p.path}: true {true:g}, start {spec.get_value(spec.protocol_data(lp.protocol), spec.resolve(spec.protocol_data(lp.protocol), p.path)):g}, "
              f"fitted {v:.4g}, sd(log) {sd:.3g}, {'within' if within else 'OUTSIDE'} +-2 sd, "
              f"{'pinned' if res.sensitivity.pinned[j] else 'not pinned'}")
    held = [r for r in res.rows if r["role"] == "held-out"]
    print(f"held-out targets within their interval: {sum(r['within'] for r in held)} of {len(held)}")
    print(f"report: {res.folder}")
    print("RECOVERED" if ok else "NOT RECOVERED")


if __name__ == "__main__":
    main()
