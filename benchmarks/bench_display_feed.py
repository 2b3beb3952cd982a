"""Benchmark of the participant display feed (run: ``python benchmarks/bench_display_feed.py``).

Prints three tables:

1. the cost of ``DisplayClient.publish`` per call (median, p99, max), alone and
   with the display process reading the feed at 60 Hz;
2. the display process's frame rate headless (``SDL_VIDEODRIVER=dummy`` unless a
   screen is there): at the default 60 Hz cap and uncapped (fps=1000), while a
   1 kHz loop publishes;
3. a paced 1 kHz servo-like loop (``servo.pacer.Pacer`` inside ``realtime_section``,
   one ``publish`` per step) with the display off and on: period p50/p99/max, late
   steps, share of periods over 2 ms (``servo.pacer.timing_summary``).

Options: ``--seconds S`` per run (default 3), ``--calls N`` publish calls (default 200000).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from softnash_study.display import DisplayClient, DisplayFeed  # noqa: E402
from softnash_study.servo.pacer import Pacer, realtime_section, timing_summary  # noqa: E402

LO, HI = [-0.05, -0.06, -0.045], [0.05, 0.06, 0.045]


def publish_cost(publish, n: int) -> tuple[float, float, float]:
    p, q = np.zeros(3), np.ones(3)
    ts = np.empty(n)
    pc = time.perf_counter_ns
    for i in range(n):
        p[0] = i * 1e-7
        t = pc()
        publish(p, q, 0.5)
        ts[i] = pc() - t
    return float(np.median(ts)), float(np.percentile(ts, 99)), float(ts.max())


def paced_loop(publish, seconds: float) -> tuple:
    """1 kHz loop: wait for the deadline, stamp, publish a moving cursor; return the timing summary."""
    n = int(seconds * 1000)
    stamps = np.empty(n)
    late = np.zeros(n, dtype=bool)
    p, q = np.zeros(3), np.zeros(3)
    pacer = Pacer(0.001)
    with realtime_section() as applied:
        pacer.start()
        for k in range(n):
            lateness = pacer.wait()
            stamps[k] = time.perf_counter()
            late[k] = lateness > 0.0005
            p[1] = 0.03 * np.sin(2 * np.pi * 0.5 * k * 1e-3)
            q[1] = 0.03 * np.sin(2 * np.pi * 0.5 * k * 1e-3 - 0.3)
            publish(p, q, k / n)
    return timing_summary(stamps, late), applied


def display_rate(fps: float, seconds: float) -> tuple[float, int]:
    with DisplayClient.start(workspace_min=LO, workspace_max=HI, fps=fps) as client:
        client.show_tracking()
        pacer = Pacer(0.001)
        p, q = np.zeros(3), np.zeros(3)
        time.sleep(0.5)  # warm-up: first frames, fonts
        f0, t0 = client.status().frames, time.perf_counter()
        pacer.start()
        k = 0
        while time.perf_counter() - t0 < seconds:
            pacer.wait()
            p[1] = 0.03 * np.sin(k * 1e-3)
            client.publish(p, q, 0.5)
            k += 1
        frames = client.status().frames - f0
        return frames / (time.perf_counter() - t0), k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--calls", type=int, default=200_000)
    args = ap.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, SDL_VIDEODRIVER={os.environ.get('SDL_VIDEODRIVER', '')!r}")

    print("\n1. publish() per call, ns")
    print(f"{'case':<34}{'median':>10}{'p99':>10}{'max':>12}")
    feed = DisplayFeed()
    m, p99, mx = publish_cost(feed.publish, args.calls)
    feed.close()
    print(f"{'feed alone':<34}{m:>10.0f}{p99:>10.0f}{mx:>12.0f}")
    with DisplayClient.start(workspace_min=LO, workspace_max=HI) as client:
        client.show_tracking()
        time.sleep(0.5)
        m, p99, mx = publish_cost(client.publish, args.calls)
    print(f"{'display process reading at 60 Hz':<34}{m:>10.0f}{p99:>10.0f}{mx:>12.0f}")

    print("\n2. display process frame rate (1 kHz publisher running)")
    print(f"{'cap, Hz':<34}{'measured fps':>14}")
    for fps in (60.0, 1000.0):
        rate, _ = display_rate(fps, args.seconds)
        print(f"{fps:<34.0f}{rate:>14.1f}")

    print(f"\n3. paced 1 kHz loop with publish(), {args.seconds:g} s each")
    print(f"{'display':<10}{'p50 us':>9}{'p99 us':>9}{'max us':>10}{'late>0.5ms':>12}{'>2 ms %':>9}   realtime")
    feed = DisplayFeed()
    off, applied = paced_loop(feed.publish, args.seconds)
    feed.close()
    with DisplayClient.start(workspace_min=LO, workspace_max=HI) as client:
        client.show_tracking()
        time.sleep(0.5)
        on, applied_on = paced_loop(client.publish, args.seconds)
    for name, s, a in (("off", off, applied), ("on", on, applied_on)):
        print(f"{name:<10}{s.period_p50_us:>9.0f}{s.period_p99_us:>9.0f}{s.period_max_us:>10.0f}{s.late_count:>12d}"
              f"{100 * s.over_2ms_share:>9.2f}   fifo={a['sched_fifo']} cpu={a['cpu_affinity']}")


if __name__ == "__main__":
    main()
