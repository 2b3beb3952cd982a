"""At a terminal (a pty): --info, a familiarization paused in the middle and resumed, then
--skip-familiarization, a break interrupted by Ctrl-C and the resume after it (issue 20)."""

from __future__ import annotations

import re
import signal
import sys
from pathlib import Path

from softnash_study import storage

BLOCKS = """
participant_info:
  fields:
    - {name: handedness, type: choice, choices: [right, left], eligible: [right]}
    - {name: age, type: integer, min: 18, max: 99}
familiarization:
  trials:
    - {mode: NONE, duration_s: 1.2}
    - {mode: first_scheduled, duration_s: 1.0}
breaks:
  after_each_trial_s: 30
"""
PRACTICE_MENU = b"s skip the familiarization, q quit: "
MENU = b"n note, p pause, q quit: "


def _protocol(folder: Path, quick_yaml: Path) -> None:
    text = quick_yaml.read_text()
    for key, value in {"duration_s": 1.5, "countdown_s": 0.5}.items():
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1
    (folder / "proc.yaml").write_text(text + BLOCKS)
    (folder / "I.yaml").write_text("handedness: right\nage: 41\n")


def _answer(child, values) -> None:
    for v in values:
        child.expect(b"Your answer")
        child.send(f"{v}\n")
    child.expect(b"Enter y to accept")
    child.send("y\n")


def test_pause_in_the_familiarization_skip_it_and_ctrl_c_in_a_break(tmp_path, quick_yaml, pty_spawn):
    _protocol(tmp_path, quick_yaml)
    cmd = [sys.executable, "-m", "softnash_study", "run", "proc.yaml", "-p", "P06", "--device", "sim", "--data",
           "data", "--pilot"]
    path = tmp_path / "data" / "P06.h5"
    # 1: the form from --info, practice trial 1, then q at the menu of practice trial 2
    child = pty_spawn(cmd + ["--info", "I.yaml"], cwd=tmp_path)
    child.expect(b"participant information of P06 recorded (file)")
    head = child.expect(PRACTICE_MENU)
    assert b"familiarization: 2 of 2 practice trials to run" in head and b"next: practice trial 1/2" in head
    child.send("\n")
    child.expect(b"practice trial 1 done")
    assert b"next: practice trial 2/2" in child.expect(PRACTICE_MENU)
    child.send("q\n")
    assert child.finish() == 130
    assert b"session paused by the experimenter during the familiarization" in child.seen
    d = storage.read_participant(path)
    assert d.info.values == {"handedness": "right", "age": 41} and [t.key for t in d.practice] == ["01_NONE"]
    # 2: the resume starts at practice trial 2; --skip-familiarization skips it, logged; Ctrl-C in the break
    child = pty_spawn(cmd + ["--skip-familiarization"], cwd=tmp_path)
    child.expect(b"familiarization skipped (--skip-familiarization; logged in /events)")
    assert b"next: trial 1/3" in child.expect(MENU)
    child.send("\n")
    _answer(child, [4] * 10)
    _answer(child, [50] * 6)
    child.expect(b"break of 30 s after trial 1")
    child.expect(b"left")
    # Ctrl-C: the harness's pty is not the child's controlling terminal, so the signal the
    # terminal would send to its foreground process is sent here
    child.proc.send_signal(signal.SIGINT)
    code = child.finish(timeout=20)
    assert code == 130, child.seen[-1500:]
    assert b"break over after" in child.seen and b"interrupted between trials" in child.seen
    d = storage.read_participant(path)
    assert [t.key for t in d.practice] == ["01_NONE"] and [t.trial_index for t in d.trials] == [1]
    kinds = [(e.kind, e.trial_index, e.text) for e in d.events if e.kind in ("skip_familiarization", "break_start",
                                                                               "break_end")]
    assert kinds[0] == ("skip_familiarization", None, "--skip-familiarization (1 of 2 practice trials done)")
    assert [k[:2] for k in kinds[1:]] == [("break_start", 1), ("break_end", 1)]
    assert kinds[2][2].endswith("interrupted (Ctrl-C)")
    # 3: the resume goes on with trial 2 (no second break, no practice, no form); q at its menu
    child = pty_spawn(cmd, cwd=tmp_path)
    head = child.expect(MENU)
    assert b"next: trial 2/3" in head and b"practice" not in head and b"Your answer" not in head
    child.send("q\n")
    assert child.finish() == 130
    d = storage.read_participant(path)
    assert sum(e.kind == "break_start" for e in d.events) == 1 and storage.verify_file(path) == []
