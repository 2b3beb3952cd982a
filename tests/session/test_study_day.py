"""A study day at a real terminal (issue 13 items 3-6, 8, 9): one process per
participant, typed-ahead keys, Enter keeps a previous answer, repeat/skip/undo with
confirmation (also after a resume and after the last trial), no file before the first
trial, blinding stored in the file.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from softnash_study import storage

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
SOAS = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
TLX = [30, 20, 25, 40, 35, 15]
QNAMES = ["soas", "tlx"]


def protocol(folder: Path, **trial) -> Path:
    text = QUICK.read_text()
    for key, value in trial.items():
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1, key
    (folder / "protocols").mkdir(exist_ok=True)
    path = folder / "protocols" / "day.yaml"
    path.write_text(text)
    return path


def env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "SOFTNASH_DEBUG"}


def softnash_pty(spawn, args, cwd: Path):
    """``softnash ARGS`` on a pseudo-terminal (conftest.Pty)."""
    return spawn([sys.executable, "-m", "softnash_study", *map(str, args)], cwd=cwd)


def answer(child, values) -> None:
    for v in values:
        child.expect(b"Your answer")
        child.send(f"{v}\n")
    child.expect(b"Enter y to accept")
    child.send("y\n")


MENU = b"q quit: "


def test_typed_ahead_keys_never_become_answers(tmp_path, pty_spawn):
    """'7' + Enter typed during the trial (and during the countdown) are discarded; the
    first question waits for a key typed after it is shown.  Enter at "(your previous
    answer: 3)" keeps the 3."""
    proto = protocol(tmp_path, duration_s="1.5", countdown_s="1")
    child = softnash_pty(pty_spawn, ["run", proto, "--participant", "T1", "--device", "sim", "--realtime", "--pilot",
                                     "--data", tmp_path / "data"], tmp_path)
    try:
        child.expect(MENU)
        child.send("\n")
        child.expect(b"...")  # the countdown
        child.send("6\n")
        child.expect(b"Go!")
        child.send("7\n")
        time.sleep(0.3)
        child.send("7\n")
        head = child.expect(b"Your answer")
        assert b"Question 1 of" in head
        child.send("3\n")
        for v in SOAS[1:]:
            child.expect(b"Your answer")
            child.send(f"{v}\n")
        child.expect(b"Enter y to accept")
        child.send("1\n")  # change question 1 ...
        head = child.expect(b"Your answer")
        assert b"(your previous answer: 3" in head
        child.send("\n")  # ... Enter keeps it
        child.expect(b"Enter y to accept")
        child.send("y\n")
        answer(child, TLX)
        child.expect(MENU)
        child.send("q\n")
        child.finish()
    finally:
        child.kill()
    d = storage.read_participant(tmp_path / "data" / "T1.h5")
    assert d.trials[0].questionnaires["soas"].values == [3] + SOAS[1:]
    assert d.trials[0].questionnaires["tlx"].values == TLX


def test_a_second_run_of_a_participant_in_progress_refuses_and_the_first_finishes(tmp_path):
    proto = protocol(tmp_path, duration_s="6", countdown_s="0")  # the first session lasts about 20 s
    (tmp_path / "A.yaml").write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    args = ["run", proto, "--participant", "P08", "--device", "sim", "--pilot", "--realtime", "--answers",
            tmp_path / "A.yaml", "--data", tmp_path / "data"]
    first = subprocess.Popen([sys.executable, "-m", "softnash_study", *map(str, args)], cwd=tmp_path, env=env(),
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "data" / "P08.h5").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        second = subprocess.run([sys.executable, "-m", "softnash_study", *map(str, args)], cwd=tmp_path, env=env(),
                                stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
        assert first.poll() is None, "the second run waited for the first session (or the first ended early)"
        out, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 2, second.stderr
    (line,) = [ln for ln in second.stderr.splitlines() if ln.startswith("Error:")]
    assert re.search(rf"P08 is being run by process {first.pid} since \d\d:\d\d", line), line
    assert first.returncode == 0, err
    st = storage.session_state(tmp_path / "data" / "P08.h5", questionnaire_names=QNAMES)
    assert st.finished and st.complete == [1, 2, 3]
    assert [e.kind for e in storage.read_participant(tmp_path / "data" / "P08.h5").events] == ["finish"]


def test_quitting_at_the_first_menu_leaves_no_file(tmp_path, pty_spawn):
    proto = protocol(tmp_path)
    child = softnash_pty(pty_spawn, ["run", proto, "--participant", "Q1", "--device", "sim", "--pilot", "--data",
                                     tmp_path / "data"], tmp_path)
    try:
        child.expect(MENU)
        # no file yet, but `softnash status` shows the session starting, with its process
        st = subprocess.run([sys.executable, "-m", "softnash_study", "status", tmp_path / "data", "--json"],
                            cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=120)
        assert st.returncode == 0, st.stderr
        (p,) = json.loads(st.stdout)["participants"]
        assert p["participant"] == "Q1" and p["started"] is False and p["running"].startswith(
            f"process {child.proc.pid} since ")
        child.send("q\n")
        code = child.finish()
    finally:
        child.kill()
    assert code == 130
    assert not (tmp_path / "data" / "Q1.h5").exists()
    assert list((tmp_path / "data").iterdir()) == []  # no file, and the lock file is gone


def test_repeat_any_trial_undo_a_skip_and_repeat_after_the_last(tmp_path, pty_spawn):
    """r N after a resume reaches a trial of the earlier run; s then u N undoes the skip;
    after the last trial the session asks before it is finished; each asks y/N and is
    logged in /events."""
    proto = protocol(tmp_path, duration_s="0.3", fade_in_s="0.1", fade_out_s="0.1", countdown_s="0")
    data = tmp_path / "data"
    args = ["run", proto, "--participant", "R1", "--device", "sim", "--pilot", "--data", data]
    child = softnash_pty(pty_spawn, args, tmp_path)
    try:
        child.expect(MENU)
        child.send("\n")
        answer(child, SOAS)
        answer(child, TLX)
        child.expect(MENU)
        child.send("q\n")
        assert child.finish() == 130
    finally:
        child.kill()
    child = softnash_pty(pty_spawn, args, tmp_path)
    try:
        child.expect(MENU)
        child.send("r 1\n")
        child.expect(b"reason for repeating trial 1: ")
        child.send("sneezed\n")
        head = child.expect(b"[y/N]: ")
        said = re.search(rb"move to /aborted/(01_[A-Z0-9_]+_a1) and it runs again", head)
        assert said, head
        child.send("n\n")  # not confirmed: nothing happens
        head = child.expect(MENU)
        assert b"next: trial 2/3" in head
        child.send("r 1\n")
        child.expect(b"reason for repeating trial 1: ")
        child.send("sneezed\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        head = child.expect(MENU)
        assert b"next: trial 1/3" in head
        child.send("\n")
        answer(child, SOAS)
        answer(child, TLX)
        child.expect(MENU)
        child.send("s\n")
        child.expect(b"reason for skipping trial 2")
        child.send("cable\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        head = child.expect(MENU)
        assert b"next: trial 3/3" in head
        child.send("u 2\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        head = child.expect(MENU)
        assert b"next: trial 2/3" in head
        for _ in range(2):
            child.send("\n")
            answer(child, SOAS)
            answer(child, TLX)
            if _ == 0:
                child.expect(MENU)
        child.expect(b"repeat any trial? [N/Enter to finish]: ")
        child.send("3\n")
        child.expect(b"reason for repeating trial 3: ")
        child.send("noise\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        child.expect(MENU)
        child.send("\n")
        answer(child, SOAS)
        answer(child, TLX)
        child.expect(b"repeat any trial? [N/Enter to finish]: ")
        assert not storage.session_state(data / "R1.h5", questionnaire_names=QNAMES).closed
        child.send("\n")
        assert child.finish() == 0
    finally:
        child.kill()
    d = storage.read_participant(data / "R1.h5")
    kinds = [(e.kind, e.trial_index) for e in d.events]
    assert kinds == [("resume_session", None), ("repeat", 1), ("skip", 2), ("unskip", 2), ("repeat", 3),
                     ("finish", None)]
    assert sorted(a.trial_index for a in d.aborted) == [1, 3] and all(t.complete for t in d.trials)
    assert said.group(1).decode() in [a.group.rsplit("/", 1)[-1] for a in d.aborted]  # where the prompt said
    st = storage.session_state(data / "R1.h5", questionnaire_names=QNAMES)
    assert st.finished and st.closed and st.skipped == []


def test_blind_is_stored_and_survives_a_resume(tmp_path):
    """--blind is recorded; the resume without it hides the modes too; no console line
    names a mode or shows a force or conflict figure.  The Omega.6 is blind by default."""
    from fakedhd import library_path

    proto = protocol(tmp_path, duration_s="0.5", fade_in_s="0.1", fade_out_s="0.1", countdown_s="0")
    (tmp_path / "B.yaml").write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    base = ["run", proto, "--participant", "B3", "--device", "sim", "--pilot", "--data", tmp_path / "data"]
    lines = [str(v) for v in SOAS] + ["y"] + [str(v) for v in TLX] + ["y"]

    def run(args, input_lines, extra_env=None):
        return subprocess.run([sys.executable, "-m", "softnash_study", *map(str, args)], cwd=tmp_path,
                              env=dict(env(), **(extra_env or {})), input="\n".join(input_lines) + "\n",
                              capture_output=True, text=True, timeout=120)

    modes = ("CLASSIC", "NASH_2", "NONE")
    first = run([*base, "--blind"], lines)  # trial 1 answered, then end of input in trial 2's questionnaire
    assert first.returncode == 130, first.stderr
    assert storage.read_participant(tmp_path / "data" / "B3.h5").attrs["blind"] == True  # noqa: E712
    second = run(base, lines * 2)  # resumed without --blind
    assert second.returncode == 0, second.stderr
    for res in (first, second):
        assert not any(m in res.stdout + res.stderr for m in modes), res.stderr
        assert "conflict" not in res.stderr and "RMS" not in res.stderr and "error " not in res.stderr
    assert [t.mode for t in storage.read_participant(tmp_path / "data" / "B3.h5").trials] != []
    # the Omega.6 is blind by default (--no-blind shows the modes)
    hw = ["run", proto, "--device", "omega6", "--no-display", "--no-realtime", "--pilot", "--data",
          tmp_path / "data", "--answers", tmp_path / "B.yaml"]
    # the fake's trajectory inside the go-to-start radius, and a watchdog tolerance for a loaded machine
    # (as tests/session/test_session.py's OMEGA_SESSION_FAKE)
    fake = {"SOFTNASH_DHD_LIB": library_path(), "FAKE_DHD_LOG": str(tmp_path / "dhd.log"),
            "FAKE_DHD_AMPLITUDE": "0.005", "FAKE_DHD_WATCHDOG_SLACK_MS": "200"}
    res = run([*hw, "--participant", "H1"], [], fake)
    assert res.returncode == 0, res.stderr
    assert not any(m in res.stderr + res.stdout for m in modes)
    assert storage.read_participant(tmp_path / "data" / "H1.h5").attrs["blind"] == True  # noqa: E712
    res = run([*hw, "--participant", "H2", "--no-blind"], [], fake)
    assert res.returncode == 0, res.stderr
    assert any(m in res.stderr for m in modes)


def test_the_omega6_refuses_to_start_without_a_participant_screen(tmp_path):
    """Hardware with no participant display refuses (exit 2, nothing written) unless --no-display."""
    from fakedhd import library_path

    proto = protocol(tmp_path)
    res = subprocess.run([sys.executable, "-m", "softnash_study", "run", str(proto), "--participant", "S1",
                          "--device", "omega6", "--pilot", "--data", str(tmp_path / "data")], cwd=tmp_path,
                         env=dict(env(), DISPLAY="", WAYLAND_DISPLAY="", SDL_VIDEODRIVER="", SOFTNASH_DHD_LIB=library_path(),
                                  FAKE_DHD_LOG=str(tmp_path / "dhd.log")),
                         stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    (line,) = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert "--no-display" in line
    assert not (tmp_path / "data" / "S1.h5").exists()
    assert not (tmp_path / "dhd.log").exists() or "dhdOpen" not in (tmp_path / "dhd.log").read_text()


def test_a_data_folder_without_room_for_the_lock_is_not_a_running_session(tmp_path):
    """A read-only data folder (a read-only mount, as root) refuses naming the folder, not another process."""
    if os.geteuid() != 0:
        pytest.skip("mounting a read-only tmpfs needs root")
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs")
    try:
        (mnt / "data").mkdir()
        assert subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True).returncode == 0
        res = subprocess.run([sys.executable, "-m", "softnash_study", "run", str(protocol(tmp_path)), "--participant",
                              "R9", "--device", "sim", "--pilot", "--data", str(mnt / "data")], cwd=tmp_path, env=env(),
                             stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
    assert res.returncode == 2, res.stderr
    (line,) = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert line.startswith("Error: --data: ") and "lock file" in line and "being run" not in line, line
