"""Benchmark: commit time per trial over a 40-trial session of 60 s trials at 1 kHz.

Issue 13's target: the commit of the 40th trial still takes under 300 ms.  A session
commits each trial's samples (``commit_trial``), then its questionnaire, then an event.

Schemes measured in the same run, one file each, trial by trial alternating which goes first:

- ``prepared``: what ``softnash run`` does now.  When the trial ends the session starts
  filtering the samples' chunks in background threads (``storage.prepare_commit``: shuffle,
  gzip, fletcher32, as HDF5 does); ``commit_trial(prepared=...)`` joins them and stores the
  chunks as they are.  Reported apart: the preparation (work moved, not removed: its wall
  time in ``storage.chunks.WORKERS`` threads, the cores but one, or ``--workers``), the commit
  after it, and trial end to commit done with nothing else
  overlapping the preparation (the most an experimenter waits; a session reports the trial
  meanwhile);
- ``in-line``: the previous scheme (``commit_trial`` without ``prepared``: h5py compresses
  inside the commit), which is still the library's path when nothing was prepared;
- ``copy`` (``--with-copy-scheme``): the scheme before issue 13, reproduced here: every
  commit byte-copies the whole file to ``<file>.tmp``, modifies the copy, fsyncs it and
  renames it over the file, so its cost grows with the file.

A thread that sleeps 1 ms in a loop (as the device's idle service does, GIL switch
interval 0.5 ms) records its longest gap during each scheme's work: background filtering
must not starve it.

The samples are a 60 s trial of smooth paths plus sensor noise (float64, as the servo
loop records them; they compress like recorded trials, 11.2 -> 8.2 MB), compressed as a
session file is (gzip 4 + shuffle + fletcher32), and uncompressed (fletcher32 only).

    python benchmarks/bench_commit.py [--trials 40] [--seconds 60] [--compression both|gzip|none]
                                      [--workers N] [--with-copy-scheme] [--folder DIR]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from softnash_study import storage  # noqa: E402
from softnash_study.records import SAMPLE_FIELDS, QuestionnaireResult, TrialRecord  # noqa: E402
from softnash_study.config.protocol import load_protocol  # noqa: E402
from softnash_study.storage import chunks  # noqa: E402
from softnash_study.storage.layout import DEFAULT_GZIP_LEVEL  # noqa: E402

T0 = "2026-01-05T10:00:00+00:00"


def samples(n: int, rate: float, seed: int) -> dict[str, np.ndarray]:
    """A trial's datasets: low-pass paths with sensor noise (compresses like recorded data)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    out: dict[str, np.ndarray] = {"time": t.copy(), "timestamps": t + rng.normal(0, 2e-5, n).cumsum() * 1e-3}
    for name in ("position", "velocity", "target", "target_velocity", "force", "force_command", "human_command"):
        phase = rng.uniform(0, 2 * np.pi, 3)
        freq = rng.uniform(0.1, 0.6, 3)
        smooth = 0.02 * np.sin(2 * np.pi * freq * t[:, None] + phase)
        out[name] = smooth + rng.normal(0, 1e-5, (n, 3))
    out["flags"] = np.where(t < 0.5, 8, 0).astype(np.uint8)
    assert set(out) == set(SAMPLE_FIELDS)
    return out


def record(i: int, mode: str, seed: int, data: dict[str, np.ndarray], rate: float) -> TrialRecord:
    kind = "classic" if mode == "CLASSIC" else "none" if mode == "NONE" else "softnash"
    tau = float("nan") if kind != "softnash" else float(mode.split("_")[1])
    return TrialRecord(trial_index=i, mode=mode, kind=kind, tau=tau, seed=seed, complete=True, started=T0, ended=T0,
                       sample_rate_hz=rate, samples=data, attrs={"realtime": True})


def answers() -> dict[str, QuestionnaireResult]:
    v = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
    return {"soas": QuestionnaireResult(name="soas", item_ids=[f"soas_{k + 1}" for k in range(10)], values=v,
                                        response_times_s=[1.0] * 10, score=float(np.mean(v)), scripted=False,
                                        reverse_scored=[False] * 10)}


def copy_commit(path: Path, mutate) -> None:
    """The pre-issue-13 commit: copy the whole file, modify the copy, fsync, rename, fsync the folder."""
    def write(tmp: Path) -> None:
        shutil.copyfile(path, tmp)
        with h5py.File(tmp, "r+") as f:
            mutate(f)
            f.flush()

    storage.atomic_write(path, write, tmp=path.with_name(path.name + ".tmp"))


def copy_scheme_trial(path: Path, rec: TrialRecord, filters: dict) -> None:
    """One trial's three commits (samples, questionnaire, event) in the copy scheme."""
    def add_trial(f):
        g = f["trials"].create_group(rec.key)
        for k, v in {"mode": rec.mode, "kind": rec.kind, "tau": rec.tau, "trial_index": rec.trial_index,
                     "seed": rec.seed, "complete": True, "started": rec.started, "ended": rec.ended,
                     "sample_rate_hz": rec.sample_rate_hz, "n_samples": rec.n_samples}.items():
            g.attrs[k] = v
        for name, arr in rec.samples.items():
            rows = max(1, (1 << 17) // (arr.itemsize * max(1, int(np.prod(arr.shape[1:])))))
            d = g.create_dataset(name, data=arr, chunks=(min(rows, len(arr)),) + arr.shape[1:], **filters)
            d.attrs["unit"] = SAMPLE_FIELDS[name][1]

    def add_answers(f):
        q = answers()["soas"]
        f["trials"][rec.key].create_group("questionnaires").create_dataset("soas", data=np.asarray(q.values))

    def add_event(f):
        ev = f.require_group("events_bench")
        n = len(ev)
        ev.attrs[f"e{n}"] = "note"
        ev.create_group(f"e{n}")

    copy_commit(path, add_trial)
    copy_commit(path, add_answers)
    copy_commit(path, add_event)


class Ticker:
    """A thread waking every 1 ms; ``gaps()``: the times between its wake-ups since ``reset()``."""

    def __init__(self):
        self._gaps: list[float] = []
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        last = time.perf_counter()
        while not self.stop:
            time.sleep(0.001)
            now = time.perf_counter()
            self._gaps.append(now - last)
            last = now

    def reset(self) -> None:
        self._gaps = []

    def gaps(self) -> list[float]:
        return list(self._gaps)


def after_commit(path: Path, rec: TrialRecord, i: int) -> None:
    storage.commit_questionnaires(path, rec.key, answers())
    storage.append_events(path, [storage.Event(T0, "note", i, "bench")])


def prepared_trial(path: Path, rec: TrialRecord, i: int, tick: Ticker) -> dict[str, float]:
    tick.reset()
    t0 = time.perf_counter()
    prep = storage.prepare_commit(path, rec)  # the trial has just ended (None for an uncompressed file)
    if prep is not None:
        prep.wait()
    t1 = time.perf_counter()
    storage.commit_trial(path, rec, prepared=prep)
    t2 = time.perf_counter()
    gaps = tick.gaps()
    after_commit(path, rec, i)
    return {"prep": prep.seconds if prep is not None else 0.0, "commit": t2 - t1, "end": t2 - t0, "gaps": gaps}


def inline_trial(path: Path, rec: TrialRecord, i: int, tick: Ticker) -> dict[str, float]:
    tick.reset()
    t0 = time.perf_counter()
    storage.commit_trial(path, rec)
    t1 = time.perf_counter()
    gaps = tick.gaps()
    after_commit(path, rec, i)
    return {"commit": t1 - t0, "end": t1 - t0, "gaps": gaps}


def idle_trial(path: Path, rec: TrialRecord, i: int, tick: Ticker) -> dict[str, float]:
    """The control: the ticker while the main thread sleeps 250 ms (the machine's own stalls)."""
    tick.reset()
    time.sleep(0.25)
    return {"gaps": tick.gaps()}


def run(comp: str, args, lp, plan, data, base: Path, tick: Ticker) -> None:
    """One compression: the schemes side by side over the whole protocol, then the summary."""
    c = None if comp == "none" else "gzip"
    paths = {"prepared": base / f"PREP-{comp}.h5", "in-line": base / f"INLINE-{comp}.h5"}
    for pid, path in paths.items():
        storage.create_participant_file(path, participant=path.stem.replace("-", ""), loaded_protocol=lp,
                                        schedule_trials=plan, schedule_meta={"design": "bench"}, simulated=True,
                                        device={"backend": "sim"}, compression=c)
    runs = {"prepared": prepared_trial, "in-line": inline_trial, "idle": idle_trial}
    copy_path = base / f"COPY-{comp}.h5"
    if args.with_copy_scheme:
        with h5py.File(copy_path, "w") as f:
            f.create_group("trials")
        filters = dict(compression="gzip", compression_opts=DEFAULT_GZIP_LEVEL, shuffle=True, fletcher32=True) \
            if c else dict(fletcher32=True)
    res: dict[str, list[dict]] = {k: [] for k in [*runs, "copy"]}
    print(f"\ncompression {comp}: {args.trials} trials of {args.seconds:g} s at {args.rate:g} Hz")
    print(f"{'trial':>5} {'prep ms':>8} {'prepared commit ms':>18} {'end to end ms':>13} {'in-line ms':>10}"
          f"{' copy ms' if args.with_copy_scheme else ''} {'file MB':>8}")
    for i, (mode, seed) in enumerate(plan, start=1):
        order = list(runs) if i % 2 else list(runs)[::-1]
        for name in order:
            rec = record(i, mode, seed, data[i % len(data)], args.rate)
            res[name].append(runs[name](paths.get(name), rec, i, tick))
        if args.with_copy_scheme:
            t = time.perf_counter()
            copy_scheme_trial(copy_path, record(i, mode, seed, data[i % len(data)], args.rate), filters)
            res["copy"].append({"commit": time.perf_counter() - t})
        if i in (1, 2, 5) or i % 5 == 0:
            p, n = res["prepared"][-1], res["in-line"][-1]
            cp = f" {res['copy'][-1]['commit'] * 1e3:>7.0f}" if args.with_copy_scheme else ""
            print(f"{i:>5} {p['prep'] * 1e3:>8.0f} {p['commit'] * 1e3:>18.0f} {p['end'] * 1e3:>13.0f} "
                  f"{n['commit'] * 1e3:>10.0f}{cp} {paths['prepared'].stat().st_size / 1e6:>8.1f}")
    summary(comp, args, res)
    for path in paths.values():
        assert storage.verify_file(path) == [], storage.verify_file(path)
    last = [storage.read_participant(p).trial(args.trials).load_samples() for p in paths.values()]
    want = data[args.trials % len(data)]
    assert all(np.array_equal(got[k], want[k]) for got in last for k in want), "a file does not hold the samples"


def summary(comp: str, args, res) -> None:
    def ms(name: str, key: str, which: str) -> str:
        xs = [r[key] for r in res[name]]
        sel = {"1-5": xs[:5], "last": [xs[-1]], "last5": xs[-5:]}[which]
        return f"{statistics.median(sel) * 1e3:.0f}"

    def line(name: str, key: str) -> str:
        return f"{ms(name, key, '1-5')} / {ms(name, key, 'last')} / {ms(name, key, 'last5')} ms"

    n = args.trials
    print(f"{comp}, trials 1-5 (median) / trial {n} / median of the last 5:")
    print(f"  prepared: commit_trial {line('prepared', 'commit')} (target < 300 ms at trial {n}); "
          f"its preparation, in background threads from the trial's end: {line('prepared', 'prep')}; "
          f"trial end to commit done, nothing overlapping: {line('prepared', 'end')}")
    print(f"  in-line (previous scheme): commit_trial {line('in-line', 'commit')}")
    if args.with_copy_scheme:
        print(f"  copy scheme (before issue 13), the trial's 3 commits: {line('copy', 'commit')}")
    parts = []
    for k in ("prepared", "in-line", "idle"):
        g = np.array([x for r in res[k] for x in r["gaps"]]) * 1e3
        parts.append(f"{k} p99 {np.percentile(g, 99):.1f} / max {g.max():.1f} ms, {int((g > 10).sum())} of {g.size} "
                     "over 10 ms")
    print(f"  1 ms ticker thread's gaps (the idle service's view; idle: the main thread asleep): {'; '.join(parts)}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--folder", default=None, help="where the files go (default: a temporary folder)")
    ap.add_argument("--compression", choices=("both", "gzip", "none"), default="both",
                    help="gzip 4 + shuffle (what softnash run writes), none, or both in turn")
    ap.add_argument("--with-copy-scheme", action="store_true", help="also the copy-the-file scheme (slow)")
    ap.add_argument("--workers", type=int, default=None, help="filter threads (default: the cores but one, 1-2)")
    args = ap.parse_args()
    if args.workers is not None:
        chunks.WORKERS = args.workers
    lp = load_protocol(ROOT / "protocols" / "softnash-omega6.yaml")
    modes = lp.protocol.mode_names
    plan = [(modes[i % len(modes)], 1000 + i) for i in range(args.trials)]
    n = int(round(args.seconds * args.rate))
    base = Path(tempfile.mkdtemp(prefix="bench-commit-", dir=args.folder))
    sys.setswitchinterval(0.0005)  # as the device's idle service sets it
    tick = Ticker()
    try:
        data = [samples(n, args.rate, s) for s in range(4)]  # a few distinct trials, reused in turn
        print(f"{n} samples a trial ({sum(a.nbytes for a in data[0].values()) / 1e6:.1f} MB); "
              f"{chunks.WORKERS} filter thread(s); files in {base}")
        for comp in (("gzip", "none") if args.compression == "both" else (args.compression,)):
            run(comp, args, lp, plan, data, base, tick)
    finally:
        tick.stop = True
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
