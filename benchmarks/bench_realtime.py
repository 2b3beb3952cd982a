"""Benchmark: the real-time servo loop against a bare sleep-then-spin loop, in the same run.

Issue 5's target: real-time simulated trials reach a median period of 1000 +- 10 us,
and a p99 period and a share of periods over 2 ms no worse than a loop that does
nothing but wait on the same Pacer.  This machine is a shared VM with stalls of tens
of ms, so the two are measured back to back (alternating) and printed side by side.

The servo trial runs once per ``--passivity`` setting in every round (default: off, observe
and control), so the passivity observer's cost is measured against the same bare loop.

    python benchmarks/bench_realtime.py [--seconds 5] [--rounds 2] [--passivity off,observe,control] [--display] [--lsl] [--omega]

``--lsl`` adds a servo trial with Lab Streaming Layer streaming on (the session's
``softnash-samples`` outlet fed through the shared-memory ring, with a consumer in
another process, as LabRecorder would be), so LSL on and off compare in the same run. (LSL: benchmark with LSL on and off in one run (bench_realtime --lsl), README figures, data-format and README docs, protocol-block tests; a recorded stream's in-flight samples are waited for at trial end)

``--omega`` adds a trial on the Omega.6 backend against the fake SDK (tests/fake_dhd,
compiled with gcc; its watchdog and velocity estimator on the wall clock) with the
device's idle service running before and after the trial, as in a session (issue 11's
target: the same figures with the service running).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from softnash_study.config.protocol import load_protocol  # noqa: E402
from softnash_study.config.targets import generate_target  # noqa: E402
from softnash_study.control import compute_gains  # noqa: E402
from softnash_study.devices.sim import SimDevice  # noqa: E402
from softnash_study.servo.pacer import Pacer, realtime_section, timing_summary  # noqa: E402
from softnash_study.servo.trial import StopFlag, run_trial  # noqa: E402
from softnash_study.devices.base import TrialContext  # noqa: E402


def bare_loop(n: int, dt: float) -> np.ndarray:
    ts = np.zeros(n)
    pacer = Pacer(dt)
    with realtime_section(enabled=True):
        pacer.start()
        for k in range(n):
            pacer.wait()
            ts[k] = time.perf_counter()
    return ts


def servo_trial(p, mode, n: int, seed: int, publish=None, streams=None):
    g = compute_gains(p).mode(mode)
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=seed)
    with SimDevice(max_force_N=p.safety.max_force_N, protocol=p, participant_seed=seed, clock=time.perf_counter) as dev:
        dev.prepare_trial(TrialContext(target=target, mode=g, seed=seed, n_samples=n))
        stream = None if streams is None else streams.trial(dev, n_samples=n, trial=1, mode=mode, seed=seed)
        out = run_trial(device=dev, protocol=p, mode=g, target=target, trial_index=1, seed=seed, realtime=True,
                        stop=StopFlag(), publish=publish, stream=stream)
        if streams is not None:
            streams.finish_trial(out.record)
    return out.record


CONSUMER = """
import pylsl
pylsl.set_config_content("[log]\\nlevel = -3\\n")
info = pylsl.resolve_bypred("name='softnash-samples' and starts-with(source_id,'softnash-BENCH-')", timeout=30)[0]
inlet = pylsl.StreamInlet(info, max_buflen=60)
inlet.open_stream(timeout=10)
print("ready", flush=True)
got = 0
while True:
    d, t = inlet.pull_chunk(timeout=1.0, max_samples=4096)
    got += len(t)
    if not t and got:  # nothing for a second after data: the trial is over
        break
print(got, flush=True)
"""


def lsl_trial(p, n: int, seed: int):
    """One servo trial with the session's LSL streams on and a consumer process pulling them."""
    import subprocess

    from softnash_study.session.streaming import SessionStreams

    streams = SessionStreams.start(enabled=True, protocol=p, participant="BENCH", blind=False, wait=False,
                                   say=lambda s: None)
    consumer = subprocess.Popen([sys.executable, "-c", CONSUMER], stdout=subprocess.PIPE, text=True)
    assert consumer.stdout.readline().strip() == "ready"
    try:
        rec = servo_trial(p, "NASH_2", n, seed=seed, streams=streams)
        stats = streams._lsl.sync()
    finally:
        streams.close("finished")
    out, _ = consumer.communicate(timeout=30)
    stats["received"] = int(out.strip() or 0)
    return rec, stats


def fake_sdk() -> str:
    """Compile the fake libdhd (tests/fake_dhd) into a temporary folder; returns its path."""
    src = ROOT / "tests" / "fake_dhd"
    out = Path(tempfile.mkdtemp(prefix="bench-fakedhd-")) / "libdhd.so"
    subprocess.run([shutil.which("gcc") or "gcc", "-shared", "-fPIC", "-O1", "-std=c11", f"-I{src}", "-o", str(out),
                    str(src / "fake_dhd.c"), "-lm", "-lpthread"], check=True)
    return str(out)


def omega_trial(p, mode, n: int, seed: int):
    """One trial on Omega6Device (fake SDK), the idle service running 1 s before and 0.5 s after it."""
    from softnash_study.devices.omega import Omega6Device
    from softnash_study.servo.pacer import freeze_heap

    freeze_heap()  # as a session does before the device opens (session/haptic.py warm_up)
    g = compute_gains(p).mode(mode)
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=seed)
    with Omega6Device(max_force_N=p.safety.max_force_N, watchdog_ms=20, watchdog_required=True) as dev:
        time.sleep(1.0)  # idle: the service commands zero force every ms
        dev.prepare_trial(None)
        out = run_trial(device=dev, protocol=p, mode=g, target=target, trial_index=1, seed=seed, realtime=True,
                        stop=StopFlag())
        time.sleep(0.5)
        stats = dev.service_stats()
    return out, stats


POOLED: dict[str, list[np.ndarray]] = {}


def row(name: str, ts: np.ndarray, late: int, kind: str = "") -> str:
    if kind:
        POOLED.setdefault(kind, []).append(np.diff(np.asarray(ts, dtype=float)))
    s = timing_summary(ts, np.zeros(len(ts), bool))
    return (f"  {name:34s} p50 {s.period_p50_us:7.1f} us  p99 {s.period_p99_us:7.1f} us  max {s.period_max_us:8.0f} us  "
            f">2 ms {100 * s.over_2ms_share:6.3f}%  late-flagged {late}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--protocol", default=str(ROOT / "protocols/quick.yaml"))
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--display", action="store_true", help="also run the servo trial with the participant display on")
    ap.add_argument("--passivity", default="off,observe,control", help="comma-separated safety.passivity settings")
    ap.add_argument("--lsl", action="store_true", help="also run the servo trial with LSL streaming on")
    ap.add_argument("--omega", action="store_true", help="also run a trial on the Omega.6 backend (fake SDK) with its "
                                                         "idle service running")
    args = ap.parse_args()
    if args.omega:
        os.environ["SOFTNASH_DHD_LIB"] = fake_sdk()
        # the fake's clock is the wall clock; a trajectory inside the start radius; the watchdog reported, not relaxed
        os.environ.update(FAKE_DHD_CLOCK="monotonic", FAKE_DHD_AMPLITUDE="0.005")
    p = load_protocol(args.protocol).protocol
    p = p.model_copy(update={"trial": p.trial.model_copy(update={"duration_s": args.seconds})})
    settings = args.passivity.split(",")
    variants = {ps: p.model_copy(update={"safety": p.safety.model_copy(update={"passivity": ps})}) for ps in settings}
    n = p.trial.n_samples
    print(f"real-time loop, {n} steps at {p.trial.sample_rate_hz:g} Hz per run, {args.rounds} rounds")
    for r in range(args.rounds):
        ts = bare_loop(n, p.trial.dt)
        print(row(f"round {r + 1}: bare sleep+spin", ts, 0, "bare sleep+spin"))
        for ps, pv in variants.items():
            rec = servo_trial(pv, "NASH_2", n, seed=r + 1)
            print(row(f"round {r + 1}: servo, passivity {ps}", rec.samples["timestamps"],
                      int(rec.attrs["timing_late_count"]), f"servo, passivity {ps}"))
        if args.display:
            from softnash_study.display import DisplayClient

            ws = p.safety.workspace
            with DisplayClient.start(workspace_min=ws.min_m, workspace_max=ws.max_m) as disp:  # SDL_VIDEODRIVER=dummy: headless
                disp.show_tracking()
                rec = servo_trial(p, "NASH_2", n, seed=r + 1, publish=disp.publish)
            print(row(f"round {r + 1}: servo trial + display", rec.samples["timestamps"],
                      int(rec.attrs["timing_late_count"]), "servo trial + display"))
        if args.lsl:
            rec, stats = lsl_trial(p, n, seed=r + 1)
            print(row(f"round {r + 1}: servo trial + LSL", rec.samples["timestamps"],
                      int(rec.attrs["timing_late_count"]), "servo trial + LSL")
                  + f"  (consumer got {stats['received']}/{n}, lost {stats['rows_lost']})")
        if args.omega:
            out, stats = omega_trial(p, "NASH_2", n, seed=r + 1)
            rec = out.record
            print(row(f"round {r + 1}: omega6 + idle service", rec.samples["timestamps"],
                      int(rec.attrs["timing_late_count"]), "omega6 + idle service")
                  + f"  complete {rec.complete} {rec.attrs['abort_reason']}".rstrip()
                  + f"  idle max gap {1e3 * stats['idle_max_gap_s']:.1f} ms")
    print("pooled over the rounds:")
    for kind, parts in POOLED.items():
        d = np.concatenate(parts) * 1e6
        if d.size == 0:
            continue
        print(f"  {kind:34s} p50 {np.percentile(d, 50):7.1f} us  p99 {np.percentile(d, 99):7.1f} us  "
              f"max {d.max():8.0f} us  >2 ms {100 * np.mean(d > 2000):6.3f}%  (n={d.size})")


if __name__ == "__main__":
    main()
