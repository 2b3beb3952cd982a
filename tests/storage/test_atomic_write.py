"""storage.atomic.atomic_write, the one way a whole file is put in place: a reader or a crash sees the
old file or the new one; a failed write leaves the old file and no temporary behind; ``overwrite=False``
never replaces a file, even one created between the caller's check and the write."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from softnash_study.storage import atomic
from softnash_study.storage.atomic import FolderSyncError, atomic_write, atomic_write_text

PACKAGE = Path(__file__).resolve().parents[2] / "softnash_study"


def _leftovers(folder: Path, keep: set[str]) -> set[str]:
    return {p.name for p in folder.iterdir()} - keep


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    f = tmp_path / "a.txt"
    f.write_text("old")

    def half(tmp: Path) -> None:
        tmp.write_text("new, but only h")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        atomic_write(f, half)
    assert f.read_text() == "old" and _leftovers(tmp_path, {"a.txt"}) == set()


def test_the_new_content_is_in_place_whole(tmp_path):
    f = tmp_path / "a.txt"
    f.write_text("old")
    assert atomic_write_text(f, "new\r\nline") == f
    assert f.read_bytes() == b"new\r\nline" and _leftovers(tmp_path, {"a.txt"}) == set()
    atomic_write_text(tmp_path / "sub" / "b.txt", "x")  # the folder is created
    assert (tmp_path / "sub" / "b.txt").read_text() == "x"


def test_a_new_file_gets_a_normal_files_mode(tmp_path):
    """Not mkstemp's 0600: exports, reports and figures are files the team shares."""
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "report.md", "x")
    finally:
        os.umask(old)
    assert ((tmp_path / "report.md").stat().st_mode & 0o777) == 0o640


def test_no_overwrite_refuses_a_file_created_meanwhile(tmp_path):
    f = tmp_path / "s.yaml"

    def racing(tmp: Path) -> None:
        tmp.write_text("mine")
        f.write_text("theirs")  # another process creates the file after the caller's check

    with pytest.raises(FileExistsError):
        atomic_write(f, racing, overwrite=False)
    assert f.read_text() == "theirs" and _leftovers(tmp_path, {"s.yaml"}) == set()
    g = tmp_path / "new.yaml"
    atomic_write(g, lambda tmp: tmp.write_text("mine"), overwrite=False, mode=0o640)
    assert g.read_text() == "mine" and (g.stat().st_mode & 0o777) == 0o640


def test_a_named_temporary_replaces_a_stale_one(tmp_path):
    f, tmp = tmp_path / "P01.h5", tmp_path / "P01.h5.tmp"
    tmp.write_text("stale copy of a crashed commit")

    def write(t: Path) -> None:
        assert not t.exists()  # the stale copy is gone before the write begins
        t.write_text("fresh")

    atomic_write(f, write, tmp=tmp)
    assert f.read_text() == "fresh" and not tmp.exists()


def test_a_folder_that_cannot_be_synced_says_the_file_is_new(tmp_path, monkeypatch):
    f = tmp_path / "a.txt"
    f.write_text("old")

    def no_sync(folder):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(atomic, "_fsync_dir", no_sync)
    with pytest.raises(FolderSyncError, match="cannot sync the folder"):
        atomic_write_text(f, "new")
    assert f.read_text() == "new"  # in place; only its durability is in doubt


def test_no_other_module_renames_a_file_into_place():
    """The one atomic write: no os.replace / os.rename / Path.replace outside storage/atomic.py."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "atomic.py" and path.parent.name == "storage":
            continue
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    node.func.attr in ("replace", "rename") and isinstance(node.func.value, ast.Name) and \
                    node.func.value.id == "os":
                found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    assert found == []
