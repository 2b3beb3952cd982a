"""Kill test: a child process commits trials in a loop and is SIGKILLed at random moments.

After every kill the file must open, pass :func:`verify_file`, and hold every trial
the child reported as committed (the child prints a line after each commit returns)
with exactly the values it wrote.  Re-running the child resumes from
:func:`session_state` until the schedule is finished; then every planned trial is
stored exactly once, complete, and each deliberately interrupted attempt sits once
in ``/aborted``.

Run as ``python tests/test_storage_kill.py child PATH N`` this file is the child.
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
T0 = "2025-03-04T10:00:00+00:00"
N_TRIALS = 12
N_SAMPLES = 200
MIN_KILLS = 20
MIN_INSIDE = 3  # kills that left a commit's journal (or a creation's <file>.tmp): the child died inside a commit
SEED = 20250304


def kind_of(mode: str) -> tuple[str, float]:
    if mode == "CLASSIC":
        return "classic", math.nan
    if mode == "NONE":
        return "none", math.nan
    return "softnash", 1.0


def expected_record(index: int, mode: str, seed: int, *, complete: bool):
    """The record the child commits for a trial (deterministic: the parent recomputes it)."""
    from softnash_study.records import SAMPLE_FIELDS, TrialRecord

    rng = np.random.default_rng([seed, int(complete)])
    dtype = np.float32 if index % 2 else np.float64
    samples = {}
    for name, (trailing, _, _) in SAMPLE_FIELDS.items():
        if name == "flags":
            samples[name] = rng.integers(0, 32, N_SAMPLES).astype(np.uint8)
        else:
            samples[name] = rng.standard_normal((N_SAMPLES,) + trailing).astype(dtype)
    kind, tau = kind_of(mode)
    return TrialRecord(trial_index=index, mode=mode, kind=kind, tau=tau, seed=seed, complete=complete, started=T0,
                       ended=T0 if complete else "", sample_rate_hz=1000.0, samples=samples,
                       attrs={"attempt": "final" if complete else "interrupted"})


def expected_q(index: int):
    from softnash_study.records import QuestionnaireResult

    values = [(index + k) % 7 + 1 for k in range(10)]
    return QuestionnaireResult(name="soas", item_ids=[f"soas_{k + 1}" for k in range(10)], values=values,
                               response_times_s=[0.5 + k for k in range(10)], score=float(np.mean(values)),
                               scripted=True, reverse_scored=[False] * 10)


# --------------------------------------------------------------------------- child


def child(path: Path, n: int) -> None:
    from softnash_study import storage

    print("ready", flush=True)
    if not path.exists():
        from softnash_study.config.protocol import load_protocol

        lp = load_protocol(QUICK)
        modes = lp.protocol.mode_names
        schedule = [(modes[i % len(modes)], 500 + 11 * i) for i in range(n)]
        storage.create_participant_file(path, participant=path.stem, loaded_protocol=lp, schedule_trials=schedule,
                                        schedule_meta={"design": "kill-test"}, simulated=True,
                                        device={"backend": "sim"}, compression="gzip", compression_level=1)
    print("created", flush=True)
    while True:
        st = storage.session_state(path, questionnaire_names=["soas"])
        if st.missing_questionnaires:
            i = min(st.missing_questionnaires)
            storage.commit_questionnaires(path, st.planned[i - 1].key, {"soas": expected_q(i)})
            print(f"q {i}", flush=True)
            continue
        nxt = st.next_trial
        if nxt is None:
            print("done", flush=True)
            return
        i = nxt.index
        if i % 3 == 0 and st.incomplete_attempts.get(i, 0) == 0:
            storage.commit_trial(path, expected_record(i, nxt.mode, nxt.seed, complete=False))
            print(f"incomplete {i}", flush=True)
        elif i % 2 == 0:  # questionnaires in a later commit; the chunks filtered ahead, as a session does
            rec = expected_record(i, nxt.mode, nxt.seed, complete=True)
            storage.commit_trial(path, rec, prepared=storage.prepare_commit(path, rec))
            print(f"trial {i}", flush=True)
        else:  # questionnaires in the same commit, then a note
            storage.commit_trial(path, expected_record(i, nxt.mode, nxt.seed, complete=True),
                                 questionnaires={"soas": expected_q(i)})
            print(f"trial {i}", flush=True)
            storage.append_events(path, [storage.Event(T0, "note", i, f"note {i}")])
            print(f"event {i}", flush=True)


# --------------------------------------------------------------------------- parent


def run_child(path: Path, delay_s: float | None, after: str = "ready") -> tuple[list[str], bool]:
    """Run the child; SIGKILL it ``delay_s`` after it prints ``after`` (``ready``: imports done;
    ``created``: the file exists, commits follow) (None: let it finish)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, __file__, "child", str(path), str(N_TRIALS)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line.strip())
            if lines[-1] == after:
                ready.set()
        ready.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert ready.wait(60), "child did not start"
        if delay_s is not None:
            time.sleep(delay_s)
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(10)
    err = proc.stderr.read()
    proc.stderr.close()
    killed = proc.returncode == -signal.SIGKILL
    assert killed or proc.returncode == 0, f"child failed ({proc.returncode}): {err}"
    return list(lines), killed


def check_intact(path: Path, printed: list[str]) -> None:
    from softnash_study import storage

    if not path.exists():
        assert "created" not in printed, "the file vanished after it was created"
        return
    assert storage.verify_file(path) == []
    data = storage.read_participant(path)
    indices = [t.trial_index for t in data.trials]
    assert len(indices) == len(set(indices))
    # every stored trial holds exactly what the child wrote for it
    for t in data.trials + data.aborted:
        mode, seed = data.schedule[t.trial_index - 1]
        want = expected_record(t.trial_index, mode, seed, complete=t.complete)
        got = t.load_samples()
        assert set(got) == set(want.samples)
        for name, arr in want.samples.items():
            assert got[name].dtype == arr.dtype
            np.testing.assert_array_equal(got[name], arr)
        assert t.attrs["attempt"] == want.attrs["attempt"]
    for t in data.aborted:
        assert not t.complete and t.trial_index % 3 == 0
    for line in printed:
        word, _, num = line.partition(" ")
        if not num:
            continue
        i = int(num)
        t = data.trial(i)
        if word == "trial":
            assert t is not None and t.complete, line
            if i % 2:
                assert t.questionnaires["soas"] == expected_q(i)
        elif word == "q":
            assert t.questionnaires["soas"] == expected_q(i)
        elif word == "incomplete":
            assert (t is not None and not t.complete) or sum(a.trial_index == i for a in data.aborted) == 1, line
        elif word == "event":
            assert f"note {i}" in [e.text for e in data.events], line
    notes = [e.text for e in data.events]
    assert len(notes) == len(set(notes))
    # a crash leaves no half-written trial: a trial is either absent or whole (checked above)
    for t in data.trials:
        if t.complete and t.trial_index % 3 == 0:
            assert sum(a.trial_index == t.trial_index for a in data.aborted) == 1


def test_sigkill_at_random_moments_loses_no_commit(tmp_path):
    from softnash_study import storage

    rng = random.Random(SEED)
    kills = mid_commit = 0
    participant = 0
    t_start = time.monotonic()
    def more() -> bool:  # at least MIN_KILLS kills, MIN_INSIDE of them inside a commit (up to 3 x MIN_KILLS)
        return kills < MIN_KILLS or (mid_commit < MIN_INSIDE and kills < 3 * MIN_KILLS)

    while more():
        participant += 1
        path = tmp_path / f"K{participant:02d}.h5"
        printed: list[str] = []
        for _ in range(200):
            delay = rng.uniform(0.0, 0.5) if more() else None
            # mostly timed from the file's creation, so the kills land in commits however slow the machine is
            lines, killed = run_child(path, delay, after="ready" if rng.random() < 0.2 else "created")
            kills += killed
            mid_commit += killed and (storage.journal_path(path).exists() or storage.tmp_path(path).exists())
            printed += lines
            check_intact(path, printed)
            if "done" in lines:
                break
        else:
            raise AssertionError("the session never finished")
        st = storage.session_state(path, questionnaire_names=["soas"])
        assert st.finished and st.complete == list(range(1, N_TRIALS + 1))
        data = storage.read_participant(path)
        assert [t.trial_index for t in data.trials] == list(range(1, N_TRIALS + 1))
        assert all(t.complete and t.questionnaires["soas"] == expected_q(t.trial_index) for t in data.trials)
        assert sorted(a.trial_index for a in data.aborted) == [i for i in range(1, N_TRIALS + 1) if i % 3 == 0]
        assert not storage.tmp_path(path).exists() and not storage.journal_path(path).exists()
    assert kills >= MIN_KILLS and mid_commit >= MIN_INSIDE, (kills, mid_commit)
    print(f"{kills} kills ({mid_commit} inside a commit, leaving its journal) over {participant} participant files in {time.monotonic() - t_start:.1f} s")


if __name__ == "__main__" and len(sys.argv) == 4 and sys.argv[1] == "child":
    child(Path(sys.argv[2]), int(sys.argv[3]))
