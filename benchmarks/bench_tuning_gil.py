"""Does the tau optimiser starve the Omega.6's idle service? (run: ``python benchmarks/bench_tuning_gil.py``)

Between trials the idle service, a Python thread, commands zero force every 1 ms; the device's
watchdog (20 ms in the shipped protocols) turns forces off when a command is late by more than
that.  A Python thread can only run when the main thread lets go of the GIL.  This measures the
longest gap of a 1 kHz ``time.sleep`` ticker thread (switch interval 0.5 ms, as the idle service
sets it) while an adaptive session's between-trials work runs, in one run:

* ``in-process``: the GP fits (``tuning.optimiser.choose_next`` / ``recommend``) and the ad-hoc
  mode's gains (``control.modes.mode_gains``: Riccati solves) in the session's process;
* ``session (Omega.6)``: what the session does on the Omega.6 — the optimiser in its worker process
  (``session.adaptive.Optimiser(separate=True)``) and the gains looked up from the grid computed
  before the device opened.

Per repeat: the choices of a 10-trial history (7 GP fits) and the recommendation.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


class Ticker:
    def __init__(self):
        self.gap = 0.0
        self.fifo = False
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        import os

        try:  # as the idle service does where the OS allows: the CPU is then not what delays it, the GIL is
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, os.sched_get_priority_max(os.SCHED_FIFO) - 20)))
            self.fifo = True
        except (AttributeError, OSError):
            self.fifo = False
        last = time.perf_counter()
        while not self._stop:
            time.sleep(0.001)
            now = time.perf_counter()
            self.gap = max(self.gap, now - last)
            last = now

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop = True
        self._thread.join()


def history(tuning, n: int, seed: int):
    from softnash_study.tuning.optimiser import tau_grid

    rng = np.random.default_rng(seed)
    taus = list(rng.choice(tau_grid(tuning), n))
    return [float(t) for t in taus], [float(2 + np.log(t) ** 2 / 4 + rng.normal(0, 0.5)) for t in taus]


def between_trials(s, opt, adaptive, taus, costs) -> None:
    for k in range(3, len(taus) + 1):
        c = opt.choose_next(s.p.tuning, "P01", taus[:k], costs[:k])
        adaptive.adhoc_gains(s, "TUNE", c.tau)
    r = opt.recommend(s.p.tuning, "P01", taus, costs)
    adaptive.adhoc_gains(s, "RECOMMENDED", r.tau)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--protocol", type=Path, default=ROOT / "protocols" / "softnash-adaptive.yaml")
    a = ap.parse_args()
    from softnash_study.config.protocol import load_protocol
    from softnash_study.control.modes import compute_gains
    from softnash_study.session import adaptive

    p = load_protocol(a.protocol).protocol
    sys.setswitchinterval(0.0005)
    plain = SimpleNamespace(p=p, gains=compute_gains(p), hardware=False, ui=SimpleNamespace(experimenter=print))
    omega = SimpleNamespace(p=p, gains=plain.gains, hardware=True, ui=plain.ui)
    t0 = time.perf_counter()
    adaptive.check_hardware_range(omega)  # the grid's gains, as before the device opens
    grid_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ways = {"in-process": (plain, adaptive.Optimiser(separate=False)),
            "session (Omega.6)": (omega, adaptive.Optimiser(separate=True))}
    start_s = time.perf_counter() - t0
    gaps: dict[str, list[float]] = {k: [] for k in ways}
    took: dict[str, list[float]] = {k: [] for k in ways}
    for r in range(a.repeats):  # interleaved: both ways see the same machine
        taus, costs = history(p.tuning, 10, r)
        for name, (s, opt) in ways.items():
            with Ticker() as tick:
                t = time.perf_counter()
                between_trials(s, opt, adaptive, taus, costs)
                took[name].append(time.perf_counter() - t)
            gaps[name].append(tick.gap)
            fifo = tick.fifo
    for _, opt in ways.values():
        opt.close()
    print(f"{a.repeats} repeats of 7 choices + the recommendation; grid gains {grid_s:.2f} s and the worker's "
          f"start {start_s:.2f} s before the device opens; ticker {'SCHED_FIFO' if fifo else 'normal priority'}")
    print(f"{'':20s} {'longest gap of a 1 kHz thread (ms): median':>44s} {'max':>7s} {'work (s): median':>18s}")
    for name in ways:
        print(f"{name:20s} {1e3 * np.median(gaps[name]):44.1f} {1e3 * max(gaps[name]):7.1f} {np.median(took[name]):18.3f}")


if __name__ == "__main__":
    main()
