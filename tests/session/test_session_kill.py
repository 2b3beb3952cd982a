"""Kill test of ``softnash run``: sessions SIGKILLed at random (seeded) moments, then resumed.

Sessions of a short protocol (quick.yaml with 0.3 s trials, 0.1 s fades, no countdown,
3 modes) run in subprocesses with ``--answers --realtime`` (so a good share of each
run is spent inside trials) and are killed with SIGKILL at random moments; a few runs
get a SIGINT instead (a trial interrupted by the experimenter: an incomplete attempt).
After every run:

- the participant file, if it exists, opens (:func:`storage.read_participant`) and
  passes :func:`storage.verify_file` (every chunk's checksum);
- every trial group seen before is still there, byte for byte (a complete trial in
  ``/trials``; an incomplete attempt in ``/trials`` or, once re-run, in ``/aborted``).

Each participant is rerun until its session finishes; then every planned trial is
stored exactly once, complete, with its scripted questionnaires, and ``/aborted``
holds exactly the incomplete attempts seen, nothing complete.
"""

from __future__ import annotations

import hashlib
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np

from softnash_study import storage

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
SEED = 20250305
MIN_KILLS = 20  # SIGKILLs that landed (the child died of the signal)
KILLS_PER_PARTICIPANT = 6
WORKERS = 2
QNAMES = ["soas", "tlx"]


def short_protocol(folder: Path) -> Path:
    text = QUICK.read_text()
    for key, value in (("duration_s", "0.3"), ("fade_in_s", "0.1"), ("fade_out_s", "0.1"), ("countdown_s", "0")):
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1, key
    path = folder / "short.yaml"
    path.write_text(text)
    return path


def _canon(value) -> str:
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "O":  # strings: their values, not the object pointers
            return f"O:{value.shape}:{value.tolist()!r}"
        return f"{value.dtype}:{value.shape}:{value.tobytes().hex()}"
    if isinstance(value, float) and value != value:
        return "nan"
    return repr(value)


def fingerprint(g: h5py.Group, *, skip_attrs=("moved_reason", "moved_at")) -> str:
    """A hash of a trial group: its attributes and every dataset (values and attributes)."""
    h = hashlib.sha256()

    def visit(name, obj):
        h.update(name.encode())
        for k in sorted(obj.attrs):
            if obj is g and k in skip_attrs:
                continue
            h.update(f"{k}={_canon(obj.attrs[k])}".encode())
        if isinstance(obj, h5py.Dataset):
            h.update(_canon(np.asarray(obj[()])).encode())

    visit("", g)
    g.visititems(visit)
    return h.hexdigest()


def snapshot(path: Path) -> dict[str, dict[str, str]]:
    """{'trials': {key: fp}, 'aborted': {name: fp}} of a participant file."""
    out = {"trials": {}, "aborted": {}}
    with h5py.File(path, "r") as f:
        for key, g in f["trials"].items():
            out["trials"][key] = fingerprint(g)
        for name, g in f["aborted"].items():
            out["aborted"][name] = fingerprint(g)
    return out


class Tally:
    def __init__(self):
        self.lock = threading.Lock()
        self.kills = 0
        self.kills_in_trial = 0
        self.kills_without_file = 0
        self.sigints = 0
        self.runs = 0
        self.participants = 0

    def enough(self) -> bool:
        with self.lock:
            return self.kills >= MIN_KILLS


TRIAL_START = re.compile(r"\] trial \d+/\d+: mode")


def run_once(cmd, cwd, signum, delay_from_start: float | None, delay_from_work: float | None, after_trials: int = 0):
    """Run the session; send ``signum`` after the delay (from spawn, or from the line that
    says the session has opened its device, or with ``after_trials`` = k from the k-th line
    that says a trial starts).  Returns (returncode, stderr, in_trial)."""
    proc = subprocess.Popen(cmd, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines: list[str] = []
    started = threading.Event()

    def read():
        trials = 0
        for line in proc.stderr:
            lines.append(line)
            trials += bool(TRIAL_START.search(line))
            if ("] device:" in line and after_trials == 0) or (after_trials and trials == after_trials):
                started.set()
        started.set()

    t = threading.Thread(target=read, daemon=True)
    t.start()
    sent = False
    if signum is not None:
        if delay_from_start is not None:
            time.sleep(delay_from_start)
        else:
            started.wait(60)
            time.sleep(delay_from_work)
        if proc.poll() is None:
            in_trial = _in_trial(lines)
            proc.send_signal(signum)
            sent = True
    code = proc.wait(timeout=120)
    t.join(10)
    return code, "".join(lines), (sent and in_trial)


def _in_trial(lines: list[str]) -> bool:
    """The last experimenter line says a trial started and not yet that it ended."""
    for line in reversed(lines):
        if re.search(r"\] trial \d+/\d+: mode", line):
            return True
        if re.search(r"\] trial \d+ \S+ (done|stopped)", line) or "] device:" in line:
            return False
    return False


def check_file(path: Path, seen: dict, incomplete_seen: dict) -> None:
    """The file opens, verifies, and keeps every trial group seen before, byte for byte."""
    assert storage.verify_file(path) == [], storage.verify_file(path)
    storage.read_participant(path)
    snap = snapshot(path)
    for key, fp in seen.items():
        assert snap["trials"].get(key) == fp, f"{path}: committed trial {key} changed or vanished"
    for fp, where in incomplete_seen.items():
        # an incomplete attempt stays in /trials until its trial is re-run, then moves to /aborted unchanged
        now = [k for k, v in snap["trials"].items() if v == fp] + [k for k, v in snap["aborted"].items() if v == fp]
        assert len(now) == 1, f"{path}: incomplete attempt first seen as {where} is now at {now}"
    with h5py.File(path, "r") as f:
        for key, g in f["trials"].items():
            if bool(g.attrs["complete"]):
                seen.setdefault(key, snap["trials"][key])
            else:
                incomplete_seen.setdefault(snap["trials"][key], key)


def run_participant(index: int, work: Path, protocol: Path, answers: Path, tally: Tally) -> None:
    pid = f"K{index:02d}"
    rng = random.Random(SEED + index)
    data = work / "data"
    path = data / f"{pid}.h5"
    cmd = [sys.executable, "-m", "softnash_study", "run", str(protocol), "--participant", pid, "--device", "sim",
           "--answers", str(answers), "--data", str(data), "--realtime", "--no-display", "--pilot"]
    seen: dict[str, str] = {}
    incomplete_seen: dict[str, str] = {}
    kills = 0
    finished = False
    while not finished:
        if kills < KILLS_PER_PARTICIPANT:
            signum = signal.SIGINT if rng.random() < 0.12 else signal.SIGKILL
            # the work left: ~0.45 s per trial (0.3 s in real time + commits)
            left = 3 if not path.exists() else 3 - len(storage.session_state(path, questionnaire_names=QNAMES).complete)
            if signum == signal.SIGKILL and rng.random() < 0.2:
                delays = (rng.uniform(0.0, 1.6), None, 0)  # also during start-up and file creation
            else:
                # during the session's work: a random moment after the k-th trial of this run starts
                # (k = 0: after the device opened), so that the kills land in trials however slow the machine is
                delays = (None, rng.uniform(0.0, 0.45), rng.randint(0, max(left, 1)))
        else:
            signum, delays = None, (None, None, 0)
        before = path.read_bytes() if path.exists() else None
        code, err, in_trial = run_once(cmd, work, signum, *delays)
        with tally.lock:
            tally.runs += 1
        if code == -signal.SIGKILL:
            kills += 1
            with tally.lock:
                tally.kills += 1
                tally.kills_in_trial += int(in_trial)
                tally.kills_without_file += int(not path.exists())
        elif signum == signal.SIGINT and code == 130:
            kills += 1  # counts towards this participant's interruptions, not towards the SIGKILLs
            with tally.lock:
                tally.sigints += 1
            assert "Traceback" not in err, err
            assert err.strip().splitlines()[-1].startswith("Error: "), err
        elif code == 0:
            finished = True
        elif code == 2 and "is finished" in err:
            # the run before was killed after its last commit: this one is refused, file untouched
            assert path.read_bytes() == before
            finished = True
        else:
            raise AssertionError(f"{pid}: unexpected exit {code} (signal {signum}):\n{err}")
        if path.exists():
            check_file(path, seen, incomplete_seen)
    # finished: every planned trial exactly once, complete, answered; incomplete attempts only in /aborted
    st = storage.session_state(path, questionnaire_names=QNAMES)
    assert st.finished and st.missing_questionnaires == {}
    d = storage.read_participant(path)
    keys = [f"{i + 1:02d}_{m}" for i, (m, _) in enumerate(d.schedule)]
    assert [t.key for t in d.trials] == keys
    for t in d.trials:
        assert t.complete and t.n_samples == 300
        assert all(t.questionnaires[q].complete and t.questionnaires[q].scripted for q in QNAMES)
    assert all(not a.complete for a in d.aborted)
    snap = snapshot(path)
    assert sorted(snap["aborted"].values()) == sorted(incomplete_seen)  # each incomplete attempt kept once
    assert all(storage.ABORTED_NAME.match(n) for n in snap["aborted"])
    for key, fp in seen.items():
        assert snap["trials"][key] == fp
    assert not storage.tmp_path(path).exists()
    with tally.lock:
        tally.participants += 1


def test_sessions_survive_sigkill_at_random_moments(tmp_path):
    protocol = short_protocol(tmp_path)
    answers = tmp_path / "A.yaml"
    answers.write_text("soas: [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]\ntlx: [30, 20, 25, 40, 35, 15]\n")
    tally = Tally()
    counter = iter(range(1, 1000))
    counter_lock = threading.Lock()
    errors: list[BaseException] = []

    def worker():
        while not tally.enough() and not errors:
            with counter_lock:
                i = next(counter)
            try:
                run_participant(i, tmp_path, protocol, answers, tally)
            except BaseException as exc:  # reported by the main thread
                errors.append(exc)
                return

    threads = [threading.Thread(target=worker) for _ in range(WORKERS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    print(f"\n{tally.kills} SIGKILLs ({tally.kills_in_trial} inside a trial, {tally.kills_without_file} before the "
          f"file existed), {tally.sigints} SIGINTs, {tally.runs} runs, {tally.participants} participants finished")
    assert tally.kills >= MIN_KILLS
    assert tally.kills_in_trial >= 5  # the kills really hit running sessions, not only start-up
