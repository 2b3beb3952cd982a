"""Benchmark: commit time per trial over a 40-trial session of 60 s trials at 1 kHz.

Issue 13's target: the commit of the 40th trial still takes under 300 ms.  A session
commits each trial (samples), then its questionnaires, then logs an event; the three
are timed together as "the trial's commits".

Two schemes are measured in the same run, one file each, trial by trial alternating:

- ``library``: what ``softnash run`` does (``storage.commit_trial`` +
  ``commit_questionnaires`` + ``append_events``);
- ``copy``: the scheme before issue 13, reproduced here as the baseline: every commit
  byte-copies the whole file to ``<file>.tmp``, modifies the copy, fsyncs it and renames
  it over the file, so its cost grows with the file.

The samples are a 60 s trial of smooth paths plus sensor noise (float64, as the servo
loop records them; they compress like recorded trials, 11.2 -> 8.2 MB), compressed as a
session file is (gzip 4 + shuffle + fletcher32), or not (``--compression none``: the
part of a commit that is compression, in the same run conditions).

    python benchmarks/bench_commit.py [--trials 40] [--seconds 60] [--compression gzip|none] [--folder DIR]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from softnash_study import storage  # noqa: E402
from softnash_study.records import SAMPLE_FIELDS, QuestionnaireResult, TrialRecord  # noqa: E402
from softnash_study.config.protocol import load_protocol  # noqa: E402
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--folder", default=None, help="where the files go (default: a temporary folder)")
    ap.add_argument("--compression", choices=("gzip", "none"), default="gzip",
                    help="sample compression of both files (gzip 4 + shuffle: what softnash run writes)")
    args = ap.parse_args()
    lp = load_protocol(ROOT / "protocols" / "softnash-omega6.yaml")
    modes = lp.protocol.mode_names
    plan = [(modes[i % len(modes)], 1000 + i) for i in range(args.trials)]
    n = int(round(args.seconds * args.rate))
    base = Path(tempfile.mkdtemp(prefix="bench-commit-", dir=args.folder))
    lib_path, copy_path = base / "LIB.h5", base / "COPY.h5"
    try:
        comp = None if args.compression == "none" else "gzip"
        storage.create_participant_file(lib_path, participant="LIB", loaded_protocol=lp, schedule_trials=plan,
                                        schedule_meta={"design": "bench"}, simulated=True, device={"backend": "sim"},
                                        compression=comp)
        with h5py.File(copy_path, "w") as f:
            f.create_group("trials")
        filters = dict(compression="gzip", compression_opts=DEFAULT_GZIP_LEVEL, shuffle=True, fletcher32=True) \
            if comp else dict(fletcher32=True)
        data = [samples(n, args.rate, s) for s in range(4)]  # a few distinct trials, reused in turn
        lib_t, copy_t, trial_t = [], [], []
        print(f"{args.trials} trials of {args.seconds:g} s at {args.rate:g} Hz ({n} samples), compression "
              f"{args.compression}; files in {base}")
        print(f"{'trial':>5} {'commit_trial ms':>15} {'3 commits ms':>12} {'copy scheme ms':>14} "
              f"{'file MB':>8} {'copy MB':>8}")
        for i, (mode, seed) in enumerate(plan, start=1):
            rec = record(i, mode, seed, data[i % len(data)], args.rate)
            t = time.perf_counter()
            storage.commit_trial(lib_path, rec)
            trial_t.append(time.perf_counter() - t)
            storage.commit_questionnaires(lib_path, rec.key, answers())
            storage.append_events(lib_path, [storage.Event(T0, "note", i, "bench")])
            lib_t.append(time.perf_counter() - t)
            t = time.perf_counter()
            copy_scheme_trial(copy_path, rec, filters)
            copy_t.append(time.perf_counter() - t)
            if i in (1, 2, 5) or i % 5 == 0:
                print(f"{i:>5} {trial_t[-1] * 1e3:>15.0f} {lib_t[-1] * 1e3:>12.0f} {copy_t[-1] * 1e3:>14.0f} "
                      f"{lib_path.stat().st_size / 1e6:>8.1f} {copy_path.stat().st_size / 1e6:>8.1f}")
        first5, last5 = slice(0, 5), slice(max(0, len(lib_t) - 5), None)
        ms = lambda xs, sl: statistics.median(xs[sl]) * 1e3  # noqa: E731
        print(f"median of trials 1-5 / of the last 5: commit_trial {ms(trial_t, first5):.0f} / "
              f"{ms(trial_t, last5):.0f} ms, the trial's 3 commits {ms(lib_t, first5):.0f} / {ms(lib_t, last5):.0f} "
              f"ms, copy scheme {ms(copy_t, first5):.0f} / {ms(copy_t, last5):.0f} ms; trial {args.trials}: "
              f"commit_trial {trial_t[-1] * 1e3:.0f} ms (target < 300 ms), copy scheme {copy_t[-1] * 1e3:.0f} ms")
        assert storage.verify_file(lib_path) == [], storage.verify_file(lib_path)
    finally:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
