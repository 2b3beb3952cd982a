"""Benchmark: a whole simulated study (issue 7's targets).

The paper's study, 12 participants x 8 modes x 60 s at 1 kHz = 5.76 M servo steps,
files included, through `simulate_study` (what `softnash simulate` runs).  Targets:
<= 6 s wall on 2 cores (>= 1000x real time), peak memory < 1.5 GB.  Also runs one
participant's trials one at a time (batch of one) and in one batch, and prints the
per-trial ratio.  ``--passivity off,observe,control`` runs the study once per
``safety.passivity`` setting, back to back in the same run (the first is the baseline).

    python benchmarks/bench_simulate.py [--participants 12] [--workers 0] [--batch-trials 48] [--passivity off,observe]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from softnash_study.config.protocol import LoadedProtocol, load_protocol, parse_protocol  # noqa: E402
from softnash_study.simulator.batch import TrialSpec, simulate_batch  # noqa: E402
from softnash_study.simulator.participant import participant_seed  # noqa: E402
from softnash_study.simulator.study import simulate_study, summary_by_mode  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--protocol", default=str(ROOT / "protocols/softnash-omega6.yaml"))
    ap.add_argument("--participants", type=int, default=12)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--batch-trials", type=int, default=48)
    ap.add_argument("--single-seconds", type=float, default=10.0, help="trial length for the one-at-a-time comparison")
    ap.add_argument("--passivity", default="off,observe", help="comma-separated safety.passivity settings")
    args = ap.parse_args()
    base = load_protocol(args.protocol)
    for setting in args.passivity.split(","):
        text = base.text.replace("\nsafety:\n", f"\nsafety:\n  passivity: {setting}\n", 1)
        lp = LoadedProtocol(parse_protocol(text, source=args.protocol), text=text, path=base.path)
        print(f"safety.passivity: {lp.protocol.safety.passivity}")
        run_study(lp, args)


def run_study(lp, args) -> None:
    p = lp.protocol
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = simulate_study(lp, participants=args.participants, data_dir=Path(tmp), workers=args.workers,
                             batch_trials=args.batch_trials)
        wall = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in Path(tmp).glob("*.h5"))
    main_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    workers = args.workers or 2
    sim_s = res.steps * p.trial.dt
    print(f"study: {args.participants} participants x {len(p.modes)} modes x {p.trial.duration_s:g} s "
          f"= {res.steps / 1e6:.2f} M servo steps")
    print(f"  wall {wall:.2f} s (in simulate_study {res.wall_s:.2f} s), {sim_s / wall:.0f}x real time, "
          f"{res.steps / wall / 1e6:.2f} M steps/s, files {size / 1e6:.0f} MB")
    for i, bt in enumerate(res.batches):
        print(f"  batch {i + 1}: {bt['trials']} trials, simulate {bt['simulate_s']:.2f} s, write {bt['write_s']:.2f} s")
    print(f"  peak RSS: main {main_rss:.0f} MB, largest worker {child_rss:.0f} MB; "
          f"bound for main + {workers} workers: {main_rss + workers * child_rss:.0f} MB")
    # one at a time vs one batch, for one participant's trials
    n = int(args.single_seconds * p.trial.sample_rate_hz)
    specs = [TrialSpec("P01", participant_seed(p.study.seed, "P01"), i + 1, m, 1000 + i) for i, m in enumerate(p.mode_names)]
    simulate_batch(p, specs[:1], n_samples=100)  # warm the compiled kernels in this process
    t0 = time.perf_counter()
    simulate_batch(p, specs, n_samples=n)
    t_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in specs:
        simulate_batch(p, [s], n_samples=n)
    t_single = time.perf_counter() - t0
    print(f"  {len(specs)} trials of {args.single_seconds:g} s: one batch {t_batch:.2f} s, one at a time {t_single:.2f} s, "
          f"ratio {t_single / t_batch:.1f}x")
    print("  per mode (means):")
    for row in summary_by_mode(res.trials, p.mode_names):
        nfi = "-" if np.isnan(row["nfi"]) else f"{row['nfi']:.4f}"
        print(f"    {row['mode']:8s} RMS {row['rms_mm']:6.2f} mm  conflict {row['conflict_J']:6.3f} J  NFI {nfi:>6s}  "
              f"BalancedScore {row['balanced_score']:.3f}")


if __name__ == "__main__":
    main()
