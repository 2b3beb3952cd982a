"""A commit that fails keeps the trial (issue 13 item 7): on a full disk (a tiny tmpfs,
as root) or a failing write, nothing committed changes, the trial goes to a rescue
file, and ``softnash recover`` imports it into a complete trial exactly once.
"""

from __future__ import annotations

import errno
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.cli import app
from softnash_study.storage import journal

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
SOAS = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
TLX = [30, 20, 25, 40, 35, 15]
QNAMES = ["soas", "tlx"]
runner = CliRunner()


def short_protocol(folder: Path) -> Path:
    text = QUICK.read_text()
    for key, value in (("duration_s", "1"), ("fade_in_s", "0.1"), ("fade_out_s", "0.1"), ("countdown_s", "0")):
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1
    path = folder / "short.yaml"
    path.write_text(text)
    return path


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def fill(folder: Path) -> Path:
    """Take every free byte of ``folder``'s file system."""
    filler = folder / "filler.bin"
    with open(filler, "wb") as fh:
        try:
            while True:
                fh.write(b"\0" * 65536)
                fh.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
    return filler


@pytest.fixture
def tiny_disk(tmp_path):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def run_until_commit_fails(tmp_path, data: Path, monkeypatch, break_disk) -> tuple[str, Path]:
    """A session whose second trial commit fails (``break_disk()`` just before it)."""
    (tmp_path / "A.yaml").write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    original = storage.commit_trial
    calls = [0]

    def commit(*args, **kwargs):
        calls[0] += 1
        if calls[0] == 2:
            break_disk()
        return original(*args, **kwargs)

    monkeypatch.setattr(storage, "commit_trial", commit)
    res = cli("run", short_protocol(tmp_path), "--participant", "P01", "--device", "sim", "--pilot", "--answers",
              tmp_path / "A.yaml", "--data", data, "--rescue-dir", tmp_path / "rescue")
    monkeypatch.setattr(storage, "commit_trial", original)
    return res, data / "P01.h5"


def check_rescue_and_recover(tmp_path, res, path: Path, before: bytes) -> None:
    assert res.exit_code == 6, res.output
    (line,) = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    (rescue,) = (tmp_path / "rescue").glob("*.rescue.h5")
    assert str(rescue) in line and f"softnash recover {rescue} --data {path.parent}" in line
    assert path.read_bytes() == before  # nothing committed changed
    assert storage.verify_file(rescue) == []
    # recover imports it as the commit would have: trial 2 complete with its answers
    rec = cli("recover", rescue, "--data", path.parent)
    assert rec.exit_code == 0, rec.output
    d = storage.read_participant(path)
    t2 = d.trial(2)
    assert [t.trial_index for t in d.trials] == [1, 2] and t2.complete
    assert t2.questionnaires["soas"].values == SOAS and t2.questionnaires["tlx"].values == TLX
    assert t2.n_samples == 1000 and np.all(np.isfinite(t2.load_samples(["position"])["position"]))
    r = storage.read_participant(rescue).trials[0]
    for name, arr in r.load_samples().items():
        np.testing.assert_array_equal(t2.load_samples([name])[name], arr)
    assert [e.kind for e in d.events][-1] == "recover"
    # a second import is refused and changes nothing
    after = path.read_bytes()
    again = cli("recover", rescue, "--data", path.parent)
    assert again.exit_code == 2 and "already imported" in again.output
    assert path.read_bytes() == after
    # the session resumes with trial 3 and finishes
    res = cli("run", tmp_path / "short.yaml", "--participant", "P01", "--device", "sim", "--pilot", "--answers",
              tmp_path / "A.yaml", "--data", path.parent)
    assert res.exit_code == 0, res.output
    assert "trial 3/3" in res.stderr and "trial 2/3" not in res.stderr
    st = storage.session_state(path, questionnaire_names=QNAMES)
    assert st.finished and st.complete == [1, 2, 3]


def test_a_full_disk_keeps_the_trial_in_a_rescue_file(tmp_path, tiny_disk, monkeypatch):
    data = tiny_disk / "data"
    filler: list[Path] = []
    snapshot: list[bytes] = []

    def break_disk():
        snapshot.append((data / "P01.h5").read_bytes())
        filler.append(fill(tiny_disk))

    res, path = run_until_commit_fails(tmp_path, data, monkeypatch, break_disk)
    assert "No space left" in res.output
    filler[0].unlink()  # space freed
    check_rescue_and_recover(tmp_path, res, path, snapshot[0])


def test_a_failing_write_keeps_the_trial_in_a_rescue_file(tmp_path, monkeypatch):
    data = tmp_path / "data"
    snapshot: list[bytes] = []
    real = os.pwrite

    def full(fd, buf, off):
        if len(buf) > 4096:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, buf, off)

    def break_disk():
        snapshot.append((data / "P01.h5").read_bytes())
        monkeypatch.setattr(journal.os, "pwrite", full)

    res, path = run_until_commit_fails(tmp_path, data, monkeypatch, break_disk)
    monkeypatch.setattr(journal.os, "pwrite", real)
    check_rescue_and_recover(tmp_path, res, path, snapshot[0])


def test_recover_refuses_a_rescue_whose_trial_was_run_again(tmp_path, monkeypatch):
    data = tmp_path / "data"
    real = os.pwrite

    def full(fd, buf, off):
        if len(buf) > 4096:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, buf, off)

    res, path = run_until_commit_fails(tmp_path, data, monkeypatch,
                                       lambda: monkeypatch.setattr(journal.os, "pwrite", full))
    monkeypatch.setattr(journal.os, "pwrite", real)
    assert res.exit_code == 6
    (rescue,) = (tmp_path / "rescue").glob("*.rescue.h5")
    res = cli("run", tmp_path / "short.yaml", "--participant", "P01", "--device", "sim", "--pilot", "--answers",
              tmp_path / "A.yaml", "--data", data)
    assert res.exit_code == 0, res.output  # trial 2 run again instead of recovered
    before = path.read_bytes()
    rec = cli("recover", rescue, "--data", data)
    assert rec.exit_code == 2 and "already stored complete" in rec.output
    assert path.read_bytes() == before
