"""``softnash verify PATH...``: the command the docs and the rescue files name (storage.verify_file on
files and folders).  An intact file passes; one flipped byte in a sample chunk is found (its
Fletcher-32 checksum) and names the file and the dataset, exit 6; a commit interrupted by a crash
is rolled back by verify, so other tools read the committed file; a missing path is exit 2."""

from __future__ import annotations

import os

import h5py
import pytest
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.cli import app
from softnash_study.storage import journal
from test_commit_journal import make_file, record


def verify(*paths):
    r = CliRunner().invoke(app, ["verify", *map(str, paths)])
    return r.exit_code, r.stdout, r.stderr


def test_intact_files_and_folders_pass(tmp_path):
    for pid in ("P01", "P02"):
        plan = make_file(tmp_path / f"{pid}.h5", n_trials=2)
        storage.commit_trial(tmp_path / f"{pid}.h5", record(1, *plan[0]))
    code, out, err = verify(tmp_path)
    assert code == 0, err
    assert out.splitlines() == [f"{tmp_path / 'P01.h5'}: intact", f"{tmp_path / 'P02.h5'}: intact"]
    assert verify(tmp_path / "P02.h5")[0] == 0


def test_a_flipped_byte_in_a_chunk_is_found(tmp_path):
    path = tmp_path / "P03.h5"
    plan = make_file(path, n_trials=2)
    storage.commit_trial(path, record(1, *plan[0]))
    with h5py.File(path, "r") as f:
        name = next(f"trials/{k}/{d}" for k in f["trials"] for d in f["trials"][k] if d == "position")
        info = f[name].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(1)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes([b[0] ^ 0x40]))
    code, out, err = verify(path)
    assert code == 6 and out == ""
    lines = err.splitlines()
    assert lines[-1] == "Error: 1 of 1 file(s) failed the check"
    assert any(line.startswith(f"{path}: damaged: /{name}") for line in lines), err


def test_verify_rolls_back_a_commit_cut_by_a_crash(tmp_path, monkeypatch):
    path = tmp_path / "P04.h5"
    plan = make_file(path, n_trials=2)
    storage.commit_trial(path, record(1, *plan[0]))
    before = path.read_bytes()
    real_undo, real_pwrite = journal.write_undo, os.pwrite
    state = {"undo": False}

    class Died(BaseException):
        pass

    def undo(*a, **k):
        real_undo(*a, **k)
        state["undo"] = True

    def pwrite(fd, data, off):
        if state["undo"]:
            real_pwrite(fd, bytes(data)[: len(data) // 2], off)
            raise Died
        return real_pwrite(fd, data, off)

    monkeypatch.setattr(journal, "write_undo", undo)
    monkeypatch.setattr(journal.os, "pwrite", pwrite)
    monkeypatch.setattr(journal, "roll_back", lambda p: False)  # the process dies: nobody rolls back
    with pytest.raises(Died):
        storage.commit_trial(path, record(2, *plan[1]))
    monkeypatch.undo()
    assert path.read_bytes() != before and journal.journal_path(path).exists()  # half a commit on disk
    code, out, err = verify(path)
    assert code == 0, err
    assert path.read_bytes() == before and not journal.journal_path(path).exists()


@pytest.mark.parametrize("what", ["missing.h5", "empty_folder"])
def test_a_path_that_is_not_there_is_a_usage_error(tmp_path, what):
    (tmp_path / "empty_folder").mkdir()
    code, out, err = verify(tmp_path / what)
    assert code == 2 and err.startswith("Error: ") and err.count("\n") == 1
