"""Commits in place with an undo journal (issue 13 item 7): what a commit writes, what a
crash or a full disk leaves, and what a reader sees meanwhile.

The properties: a commit writes below the committed file's end only the few pages
whose old bytes it journals first (it never rewrites the file); a commit that fails
or dies at any step leaves the committed file readable as before it, byte for byte
once the next writer has rolled it back; a reader never sees a half-written commit.
"""

from __future__ import annotations

import errno
import math
import os
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from softnash_study import storage
from softnash_study.config.protocol import load_protocol
from softnash_study.errors import StorageError
from softnash_study.records import SAMPLE_FIELDS, TrialRecord
from softnash_study.storage import journal

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
T0 = "2026-01-05T10:00:00+00:00"


def make_file(path: Path, n_trials: int = 6):
    lp = load_protocol(QUICK)
    modes = lp.protocol.mode_names
    plan = [(modes[i % len(modes)], 100 + i) for i in range(n_trials)]
    storage.create_participant_file(path, participant=path.stem, loaded_protocol=lp, schedule_trials=plan,
                                    schedule_meta={"design": "test"}, simulated=True, device={"backend": "sim"})
    return plan


def record(i: int, mode: str, seed: int, n: int = 2000) -> TrialRecord:
    rng = np.random.default_rng(seed)
    samples = {name: (rng.integers(0, 4, n).astype(np.uint8) if name == "flags"
                      else rng.standard_normal((n,) + trailing))
               for name, (trailing, _, _) in SAMPLE_FIELDS.items()}
    kind = "classic" if mode == "CLASSIC" else "none" if mode == "NONE" else "softnash"
    return TrialRecord(trial_index=i, mode=mode, kind=kind, tau=1.0 if kind == "softnash" else math.nan, seed=seed,
                       complete=True, started=T0, ended=T0, sample_rate_hz=1000.0, samples=samples)


def test_a_commit_overwrites_only_journaled_pages_never_the_file(tmp_path, monkeypatch):
    """Below the committed end a commit writes only whole journaled pages: a few kB,
    the same for the 2nd and the 6th trial (the copy scheme rewrote every byte)."""
    path = tmp_path / "P01.h5"
    plan = make_file(path)
    written_below: list[int] = []
    real = journal.finish

    def spy(p, overlay):
        written_below.append(sum(len(d) for _, d in overlay.held()))
        real(p, overlay)

    monkeypatch.setattr(journal, "finish", spy)
    sizes = []
    for i, (mode, seed) in enumerate(plan, start=1):
        sizes.append(path.stat().st_size)
        storage.commit_trial(path, record(i, mode, seed))
    assert all(0 < w <= 16 * journal.PAGE for w in written_below), written_below
    assert written_below[-1] < sizes[-1] / 20  # not a copy of the file
    assert storage.verify_file(path) == []
    assert [t.trial_index for t in storage.read_participant(path).trials] == list(range(1, len(plan) + 1))


@pytest.mark.parametrize("die_at", ["mutate", "before_undo", "after_undo", "half_overwrite", "before_unlink"])
def test_a_commit_dying_at_any_step_leaves_the_file_as_before(tmp_path, monkeypatch, die_at):
    path = tmp_path / "P02.h5"
    plan = make_file(path)
    storage.commit_trial(path, record(1, *plan[0]))
    before = path.read_bytes()

    class Died(BaseException):
        pass

    real_undo, real_pwrite, real_unlink = journal.write_undo, os.pwrite, os.unlink
    state = {"undo": False}

    def undo(*a, **k):
        if die_at == "before_undo":
            raise Died
        real_undo(*a, **k)
        state["undo"] = True
        if die_at == "after_undo":
            raise Died

    def pwrite(fd, data, off):
        if die_at == "half_overwrite" and state["undo"]:
            real_pwrite(fd, bytes(data)[: len(data) // 2], off)
            raise Died
        return real_pwrite(fd, data, off)

    def unlink(p, *a, **k):
        if die_at == "before_unlink" and str(p).endswith(".journal") and state["undo"]:
            raise Died
        return real_unlink(p, *a, **k)

    monkeypatch.setattr(journal, "write_undo", undo)
    monkeypatch.setattr(journal.os, "pwrite", pwrite)
    monkeypatch.setattr(journal.os, "unlink", unlink)
    monkeypatch.setattr(journal, "roll_back", lambda p: False)  # the process dies: nobody rolls back
    if die_at == "mutate":
        import softnash_study.storage.write as write_mod

        monkeypatch.setattr(write_mod, "_store_trial", lambda *a, **k: (_ for _ in ()).throw(Died()))
    with pytest.raises(Died):
        storage.commit_trial(path, record(2, *plan[1]))
    monkeypatch.undo()
    # a reader sees the committed state (and, no writer holding the lock, rolls the file back) ...
    d = storage.read_participant(path)
    assert [t.trial_index for t in d.trials] == [1]
    assert path.read_bytes() == before  # other tools (raw h5py) read the committed file now
    assert storage.verify_file(path) == []
    # ... and the next writer rolls the file back byte for byte, then commits
    with storage.participant_lock(path):
        journal.roll_back(path)
    assert path.read_bytes() == before
    assert not journal.journal_path(path).exists()
    storage.commit_trial(path, record(2, *plan[1]))
    assert [t.trial_index for t in storage.read_participant(path).trials] == [1, 2]


def test_a_failing_write_leaves_the_committed_file_unchanged(tmp_path, monkeypatch):
    path = tmp_path / "P03.h5"
    plan = make_file(path)
    storage.commit_trial(path, record(1, *plan[0]))
    before = path.read_bytes()
    real = os.pwrite

    def full(fd, data, off):
        if len(data) > journal.PAGE:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data, off)

    monkeypatch.setattr(journal.os, "pwrite", full)
    with pytest.raises(StorageError) as info:
        storage.commit_trial(path, record(2, *plan[1]))
    assert "No space left" in str(info.value) and "unchanged" in str(info.value)
    monkeypatch.undo()
    assert path.read_bytes() == before and not journal.journal_path(path).exists()


@pytest.fixture
def tiny_disk(tmp_path):
    """A 1 MB tmpfs (root only)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_fails_the_commit_and_keeps_every_committed_byte(tiny_disk):
    path = tiny_disk / "P04.h5"
    plan = make_file(path)
    storage.commit_trial(path, record(1, *plan[0], n=500))
    before = path.read_bytes()
    with pytest.raises(Exception) as info:
        storage.commit_trial(path, record(2, *plan[1], n=20000))  # ~3.6 MB: does not fit
    assert "No space left" in str(info.value)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tiny_disk)) == ["P04.h5"]
    storage.commit_trial(path, record(2, *plan[1], n=500))  # space for a small one: it commits
    assert [t.trial_index for t in storage.read_participant(path).trials] == [1, 2]


def test_readers_see_whole_commits_only(tmp_path):
    """A reader thread reading while trials are committed sees 1, 2, ... complete trials, never a half."""
    path = tmp_path / "P05.h5"
    plan = make_file(path, n_trials=6)
    seen, errors, stop = set(), [], threading.Event()

    def reader():
        while not stop.is_set():
            try:
                d = storage.read_participant(path)
                for t in d.trials:
                    assert t.load_samples(["flags"])["flags"].shape == (2000,)
                seen.add(len(d.trials))
            except Exception as exc:  # reported below
                errors.append(exc)
                return

    th = threading.Thread(target=reader)
    th.start()
    try:
        for i, (mode, seed) in enumerate(plan, start=1):
            storage.commit_trial(path, record(i, mode, seed))
    finally:
        stop.set()
        th.join(30)
    assert not errors, errors[0]
    assert seen <= set(range(0, 7)) and max(seen) >= 5
