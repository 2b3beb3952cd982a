"""Benchmark: the metrics-only fast path of ``softnash power`` beside the file-writing ``simulate`` (issue 15).

The paper's study, 12 participants x 8 modes x 60 s at 1 kHz = 5.76 M servo steps.  Measured in one
run, on the same machine state:

1. baseline: ``simulate_study`` (what ``softnash simulate`` runs: samples and HDF5 files), 2 workers;
2. the fast path for the same study size, its participants split over 2 worker processes (forked and
   warmed up before the clock starts, as dask workers are), target <= 0.58 s (>= 10,000x real time);
3. throughput of whole power-analysis tasks (simulation + the planned tests), 2 processes;
4. the planned tests of one study alone (closed forms);
5. where one study's CPU time goes, in one process: the compiled step loop (ns per trial-step) and the
   per-trial setup around it (target path, the participant's trial, the human's Riccati gain, the
   batch's world), timed around each call of the loop;
6. ``softnash power`` itself (``run_power``: a LocalCluster of 2 workers, chunks saved, figures written) for
   n = 8, 12, 16, 24 x ``--power-studies`` studies, and the 4 x 500 analysis that rate gives.

The benchmark runs with the local workers' malloc settings (simulator/cluster.py ``WORKER_MALLOC``; it
re-starts itself with them), so the process pool's numbers are those of a power analysis's workers.

The machine may be shared: the load average before and after is printed; compare the rows with each
other, not with figures from another run.

    python benchmarks/bench_power.py [--participants 12] [--studies 6] [--repeats 3]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as in dask workers: no BLAS threads fighting for 2 cores

from softnash_study.analysis.planned import planned_contrasts, study_tests  # noqa: E402
from softnash_study.config.protocol import load_protocol  # noqa: E402
from softnash_study.simulator.cluster import WORKER_MALLOC  # noqa: E402
from softnash_study.simulator.power import run_chunk, run_power, simulate_study_metrics  # noqa: E402
from softnash_study.simulator.study import simulate_study  # noqa: E402

_LP = None


def _init(path: str) -> None:
    global _LP
    _LP = load_protocol(path)
    simulate_study_metrics(_LP, 2, 1)  # load the kernels, compute the gains (a warm worker)


def _rows(args) -> float:
    """Simulate the given participants of a study (metrics only); returns the CPU time used."""
    n, seed, ids = args
    t0 = time.process_time()
    simulate_study_metrics(_LP, n, seed, participants=ids)
    return time.process_time() - t0


def _chunk(args) -> int:
    n, seed, a, b = args
    return len(run_chunk(_LP, n, seed, a, b))


def _breakdown(lp, n: int) -> tuple[float, float]:
    """CPU of one study (best of 2): setup ms per trial, step-loop ns per trial-step (the loop timed per call)."""
    from softnash_study.simulator import fastpath

    loop = fastpath.lanes_kernel
    spent = [0.0]

    def timed(*a):
        t = time.process_time()
        loop(*a)
        spent[0] += time.process_time() - t

    fastpath.lanes_kernel = timed
    best = None
    try:
        for seed in (31, 32):
            spent[0] = 0.0
            t0 = time.process_time()
            simulate_study_metrics(lp, n, seed)
            total = time.process_time() - t0
            best = min(best or (total, spent[0]), (total, spent[0]))
    finally:
        fastpath.lanes_kernel = loop
    p = lp.protocol
    trials = n * len(p.modes)
    total, in_loop = best
    return (total - in_loop) / trials * 1e3, in_loop / (trials * p.trial.n_samples) * 1e9


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--protocol", default=str(ROOT / "protocols/softnash-omega6.yaml"))
    ap.add_argument("--participants", type=int, default=12)
    ap.add_argument("--studies", type=int, default=6, help="studies for the throughput row")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the fast-path study (best and median)")
    ap.add_argument("--power-studies", type=int, default=20, help="studies per sample size for the softnash power row")
    args = ap.parse_args()
    if any(os.environ.get(k) != v for k, v in WORKER_MALLOC.items()):
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, **WORKER_MALLOC})
    lp = load_protocol(args.protocol)
    p = lp.protocol
    n = args.participants
    sim_s = n * len(p.modes) * p.trial.duration_s
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (1 min) before")
    print(f"study: {n} participants x {len(p.modes)} modes x {p.trial.duration_s:g} s = "
          f"{n * len(p.modes) * p.trial.n_samples / 1e6:.2f} M servo steps ({sim_s:.0f} s simulated)")

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        simulate_study(lp, participants=n, data_dir=Path(tmp), workers=2)
        base = time.perf_counter() - t0
    print(f"  simulate with files (baseline, 2 workers): {base:.2f} s wall, {sim_s / base:,.0f}x real time")

    ctx = mp.get_context("fork")
    with ctx.Pool(2, initializer=_init, initargs=(args.protocol,)) as pool:
        pool.map(time.sleep, [0.2, 0.2])  # both workers up and warm
        ids = [f"P{i + 1:02d}" for i in range(n)]
        halves = [ids[0::2], ids[1::2]]
        walls, cpus = [], []
        for r in range(args.repeats):
            t0 = time.perf_counter()
            cpu = pool.map(_rows, [(n, 1000 + r, h) for h in halves])
            walls.append(time.perf_counter() - t0)
            cpus.append(sum(cpu))
        best, med = min(walls), sorted(walls)[len(walls) // 2]
        print(f"  fast path, metrics only (2 workers): best {best:.2f} s, median {med:.2f} s wall "
              f"({sim_s / best:,.0f}x / {sim_s / med:,.0f}x real time; target <= 0.58 s, 10,000x); "
              f"CPU {min(cpus):.2f} s per study; {base / med:.1f}x faster than the baseline")
        chunks = [(n, 77, i, i + 1) for i in range(args.studies)]
        t0 = time.perf_counter()
        pool.map(_chunk, chunks, chunksize=1)
        thr = time.perf_counter() - t0
        print(f"  power tasks (simulation + planned tests), 2 workers: {args.studies} studies in {thr:.2f} s = "
              f"{thr / args.studies:.2f} s per study")
    trials = simulate_study_metrics(lp, n, 5)
    cs = planned_contrasts(p)
    t0 = time.perf_counter()
    reps = 20
    for _ in range(reps):
        study_tests(trials, modes=p.mode_names, contrasts=cs)
    print(f"  planned tests of one study ({len(cs)} contrasts, closed forms): {(time.perf_counter() - t0) / reps * 1e3:.1f} ms")
    setup_ms, loop_ns = _breakdown(lp, n)
    print(f"  one study in one process: step loop {loop_ns:.0f} ns per trial-step "
          f"({loop_ns * n * len(p.modes) * p.trial.n_samples * 1e-9:.2f} s), setup {setup_ms:.2f} ms per trial "
          f"({setup_ms * n * len(p.modes) / 1e3:.2f} s) CPU")
    est = 4 * 500 * (8 + 12 + 16 + 24) / 4 / n * (thr / args.studies)
    print(f"  a 4 x 500 analysis at n = 8, 12, 16, 24 would take about {est / 60:.1f} min at the tasks' rate")
    k = args.power_studies
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_power(lp, participants=[8, 12, 16, 24], studies=k, out_dir=Path(tmp), seed=5, workers=2)
        wall = time.perf_counter() - t0
    print(f"  softnash power, n = 8, 12, 16, 24 x {k} studies (LocalCluster, 2 workers, start-up and figures "
          f"included): {wall:.1f} s = {wall / (4 * k):.3f} s per study; 4 x 500 at this rate: "
          f"{wall / (4 * k) * 2000 / 60:.1f} min")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
