"""A session's whole procedure: participant information, familiarization, breaks, in order and in the file."""

from __future__ import annotations

import csv
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.cli import app
from softnash_study.config.procedure import practice_seed
from softnash_study.config.protocol import load_protocol
from softnash_study.config.targets import generate_target

runner = CliRunner()
BLOCKS = """
participant_info:
  fields:
    - {name: handedness, type: choice, choices: [right, left, ambidextrous], eligible: [right],
       refusal: "Right-handed participants only."}
    - {name: age, type: integer, min: 18, max: 99}
    - {name: initials, type: text, required: false, identifying: true}
familiarization:
  instruction: A short practice first.
  trials:
    - {mode: NONE, duration_s: 1.2, instruction: Move freely.}
    - {mode: first_scheduled, duration_s: 1.0}
breaks:
  after_each_trial_s: 0.4
  every_n_trials: 2
  duration_s: 0.8
"""


def procedure_protocol(folder: Path, quick_yaml: Path, *, duration: str = "1.5", blocks: str = BLOCKS) -> Path:
    text = quick_yaml.read_text()
    text, n = re.subn(r"^(  duration_s:)\s*[^#\n]*", rf"\g<1> {duration}  ", text, count=1, flags=re.M)
    text, m = re.subn(r"^(  countdown_s:)\s*[^#\n]*", r"\g<1> 0.5  ", text, count=1, flags=re.M)
    assert n == m == 1
    path = folder / "proc.yaml"
    path.write_text(text + blocks)
    return path


@pytest.fixture
def work(tmp_path, monkeypatch, quick_yaml):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "A.yaml").write_text("soas: [5,5,4,6,3,5,4,4,5,3]\ntlx: [30,20,25,40,35,15]\n")
    (tmp_path / "I.yaml").write_text("handedness: right\nage: 30\ninitials: AB\n")
    return tmp_path


def run(work, *extra, pid="P01", protocol=None):
    args = ["run", protocol or work / "proc.yaml", "-p", pid, "--device", "sim", "--data", work / "data", "--pilot",
            *extra]
    return runner.invoke(app, [str(a) for a in args])


def t(value: str) -> datetime:
    return datetime.fromisoformat(value)


def test_a_scripted_session_runs_info_practice_trials_and_breaks_in_order(work, quick_yaml):
    proc = procedure_protocol(work, quick_yaml)
    res = run(work, "--answers", "A.yaml", "--info", "I.yaml", "--realtime")
    assert res.exit_code == 0, res.output
    path = work / "data" / "P01.h5"
    assert storage.verify_file(path) == []
    d = storage.read_participant(path)
    assert d.info.values == {"handedness": "right", "age": 30, "initials": "AB"} and d.info.source == "file"
    # practice: the plan with first_scheduled resolved, seeds from the participant, same datasets as a trial
    first = d.schedule[0][0]
    assert [(s.mode, s.seed, s.duration_s) for s in d.practice_plan] == [
        ("NONE", practice_seed(7, "P01", 1), 1.2), (first, practice_seed(7, "P01", 2), 1.0)]
    assert [t_.key for t_ in d.practice] == ["01_NONE", f"02_{first}"]
    p = load_protocol(proc).protocol
    for prac, slot in zip(d.practice, d.practice_plan):
        assert prac.complete and prac.n_samples == round(slot.duration_s * 1000)
        assert set(prac.fields) == set(d.trials[0].fields) and prac.questionnaires == {}
        tgt = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=prac.n_samples, dt=p.trial.dt,
                              seed=slot.seed)
        np.testing.assert_array_equal(prac.load_samples(["target"])["target"], tgt.position)
        f = prac.load_samples(["force"])["force"]
        assert np.all(np.linalg.norm(f, axis=1) <= p.safety.max_force_N + 1e-9)
    # order: every practice trial ended before the first measured trial started
    assert max(t(x.attrs["ended"]) for x in d.practice) <= min(t(x.attrs["started"]) for x in d.trials)
    assert len(d.trials) == 3 and all(x.complete for x in d.trials)
    # breaks b(k): 0.4 s after trial 1, 0.8 s after trial 2 (every 2nd), none after the last
    ev = [(e.kind, e.trial_index, e.text) for e in d.events if e.kind.startswith("break")]
    assert [(k, i) for k, i, _ in ev] == [("break_start", 1), ("break_end", 1), ("break_start", 2), ("break_end", 2)]
    assert "planned 0.4 s" in ev[0][2] and "planned 0.8 s" in ev[2][2]
    starts = {e.trial_index: t(e.time) for e in d.events if e.kind == "break_start"}
    ends = {e.trial_index: t(e.time) for e in d.events if e.kind == "break_end"}
    for i, planned in ((1, 0.4), (2, 0.8)):
        assert (ends[i] - starts[i]).total_seconds() >= planned - 0.05
        nxt = d.trials[i].attrs["started"]
        assert ends[i] <= t(nxt) and t(d.trials[i - 1].attrs["ended"]) <= starts[i]


def test_practice_stays_out_of_export_and_analysis_unless_asked(work, quick_yaml):
    from softnash_study.analysis.export import load_study

    procedure_protocol(work, quick_yaml)
    assert run(work, "--answers", "A.yaml", "--info", "I.yaml").exit_code == 0
    table = load_study([work / "data"])
    assert len(table.rows) == 3 and "practice" not in table.columns and not table.info_columns
    res = runner.invoke(app, ["export", str(work / "data"), "-o", str(work / "t.csv"), "--include-practice",
                              "--with-info"])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(line for line in open(work / "t.csv") if not line.startswith("#")))
    assert [(r["trial"], r["practice"]) for r in rows] == [("1", "true"), ("2", "true"), ("1", "false"),
                                                             ("2", "false"), ("3", "false")]
    assert all(r["info_handedness"] == "right" and r["info_age"] == "30" for r in rows)
    assert not any("initials" in c for c in rows[0])  # identifying: never exported
    # BalancedScore stays normalised over the measured trials: the same with and without practice rows
    plain = {r["trial"]: r["balanced_score"] for r in table.rows}
    assert {int(r["trial"]): float(r["balanced_score"]) for r in rows if r["practice"] == "false"} == plain
    assert all(r["balanced_score"] == "" for r in rows if r["practice"] == "true")


def test_skip_familiarization_is_logged_and_runs_no_practice(work, quick_yaml):
    procedure_protocol(work, quick_yaml)
    res = run(work, "--answers", "A.yaml", "--info", "I.yaml", "--skip-familiarization")
    assert res.exit_code == 0, res.output
    d = storage.read_participant(work / "data" / "P01.h5")
    assert d.practice == [] and len(d.practice_plan) == 2
    skips = [e for e in d.events if e.kind == "skip_familiarization"]
    assert len(skips) == 1 and "--skip-familiarization (0 of 2 practice trials done)" == skips[0].text


def test_an_ineligible_participant_is_refused_and_nothing_is_stored(work, quick_yaml):
    procedure_protocol(work, quick_yaml)
    (work / "L.yaml").write_text("handedness: left\nage: 30\n")
    res = run(work, "--answers", "A.yaml", "--info", "L.yaml")
    assert res.exit_code == 2
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error:")]
    assert errors == ["Error: P01 cannot take part: handedness is 'left'; this protocol admits only: right. "
                      "Right-handed participants only. Nothing was stored."]
    assert "Thank you for your time. Right-handed participants only." in res.output
    assert not (work / "data" / "P01.h5").exists()


def test_information_errors_are_one_line(work, quick_yaml):
    procedure_protocol(work, quick_yaml)
    res = run(work, "--answers", "A.yaml")
    assert res.exit_code == 2 and "a scripted session (--answers) needs --info FILE" in res.output
    (work / "B.yaml").write_text("handedness: right\nage: 17\n")
    res = run(work, "--answers", "A.yaml", "--info", "B.yaml")
    assert res.exit_code == 2
    assert "B.yaml: age: must be a whole number from 18 to 99, got 17 (line 2)" in res.output
    res = run(work, "--answers", "A.yaml", "--info", "I.yaml", protocol=quick_yaml)
    assert res.exit_code == 2 and "declares no participant_info form" in res.output
    assert not (work / "data").exists() or not list((work / "data").glob("*.h5"))


def test_information_from_a_pipe_with_re_asking(work, quick_yaml):
    """No terminal and no --answers: the form and the questionnaires are read from the pipe."""
    procedure_protocol(work, quick_yaml, blocks=BLOCKS.split("familiarization:")[0])
    soas, tlx = "5\n" * 10 + "y\n", "50\n" * 6 + "y\n"
    lines = "sinister\nright\n150\n42\n\ny\n" + (soas + tlx) * 3
    res = runner.invoke(app, ["run", "proc.yaml", "-p", "P02", "--device", "sim", "--data", "data", "--pilot"],
                        input=lines)
    assert res.exit_code == 0, res.output[-2000:]
    assert "'sinister' is not one of the answers" in res.output and "150 is out of range" in res.output
    info = storage.read_participant(work / "data" / "P02.h5").info
    assert info.values == {"handedness": "right", "age": 42} and info.source == "terminal"


def answer_at_pty(child, values) -> None:
    for v in values:
        child.expect(b"Your answer")
        child.send(f"{v}\n")
    child.expect(b"Enter y to accept")
    child.send("y\n")


def _wait_for(path: Path, predicate, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if path.exists() and predicate(storage.read_participant(path)):
                return
        except Exception:  # a commit replacing the file under the reader
            pass
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting on {path}")


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGINT])
def test_kill_during_the_familiarization_then_resume(work, quick_yaml, signum):
    """Killed in the second practice trial: the first stays as committed, the resume restarts at
    the second (an interrupted attempt is kept under /practice_aborted) and then runs the trials."""
    procedure_protocol(work, quick_yaml, blocks=BLOCKS.replace("duration_s: 1.0}", "duration_s: 6.0}"))
    cmd = [sys.executable, "-m", "softnash_study", "run", "proc.yaml", "-p", "P03", "--device", "sim", "--data",
           "data", "--pilot", "--answers", "A.yaml", "--info", "I.yaml", "--realtime"]
    proc = subprocess.Popen(cmd, cwd=work, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    path = work / "data" / "P03.h5"
    try:
        _wait_for(path, lambda d: len(d.practice) == 1)
        time.sleep(1.5)  # inside practice trial 2 (0.5 s countdown, 6 s trial)
        proc.send_signal(signum)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == (130 if signum == signal.SIGINT else -9), out
    with h5py.File(path, "r") as f:
        first = {k: f["practice/01_NONE"].attrs[k] for k in ("started", "ended")}
    d = storage.read_participant(path)
    assert d.trials == [] and storage.practice_state(d).next.index == 2
    if signum == signal.SIGINT:
        assert [x.complete for x in d.practice] == [True, False]
    res = subprocess.run(cmd, cwd=work, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "familiarization: 1 of 2 practice trials to run" in res.stderr
    d = storage.read_participant(path)
    assert [x.key for x in d.practice] == ["01_NONE", d.practice_plan[1].key] and all(x.complete for x in d.practice)
    assert {k: d.practice[0].attrs[k] for k in first} == first  # never run twice
    assert [x.key for x in d.practice_aborted] == ([f"{d.practice_plan[1].key}_a1"] if signum == signal.SIGINT else [])
    assert len(d.trials) == 3 and storage.verify_file(path) == []
    assert max(t(x.attrs["ended"]) for x in d.practice) <= min(t(x.attrs["started"]) for x in d.trials)


def test_the_whole_procedure_at_a_terminal(work, quick_yaml, pty_spawn):
    """A person at a pty: the form with re-asking, both practice trials from their menu, the
    trials with questionnaires, a break extended with + and ended with Enter, one ended with Enter."""
    blocks = BLOCKS.split("breaks:")[0] + "breaks:\n  after_each_trial_s: 20\n"
    procedure_protocol(work, quick_yaml, blocks=blocks)
    child = pty_spawn([sys.executable, "-m", "softnash_study", "run", "proc.yaml", "-p", "P04", "--device", "sim",
                       "--data", "data", "--pilot"], cwd=work)
    soas, tlx = [4] * 10, [50] * 6
    try:
        child.expect(b"== About you: 3 questions ==")
        for bad, good in (("sinister", "1"), ("17", "29"), (None, "")):
            child.expect(b"Your answer")
            if bad is not None:
                child.send(bad + "\n")
                child.expect(b"Your answer")
            child.send(good + "\n")
        child.expect(b"Enter y to accept")
        child.send("y\n")
        for k in (1, 2):
            child.expect(f"next: practice trial {k}/2".encode())
            child.expect(b"q quit: ")
            child.send("\n")
            child.expect(b"Go!")
        child.expect(b"The practice is over.")
        for k in (1, 2, 3):
            child.expect(f"next: trial {k}/3".encode())
            child.expect(b"q quit: ")
            child.send("\n")
            answer_at_pty(child, soas)
            answer_at_pty(child, tlx)
            if k == 1:
                child.expect(b"break of 20 s after trial 1")
                child.send("+5\n")
                child.expect(b"break extended by 5 s")
                child.send("\n")
                child.expect(b"break over after")
            elif k == 2:
                child.expect(b"break of 20 s after trial 2")
                child.send("\n")
                child.expect(b"break over after")
        child.expect(b"repeat any trial? [N/Enter to finish]: ")
        child.send("\n")
        child.expect(b"session complete")
        code = child.finish()
    finally:
        child.kill()
    assert code == 0, child.seen[-3000:]
    seen = child.seen.decode(errors="replace")
    assert "'sinister' is not one of the answers" in seen and "17 is out of range" in seen
    assert "Take a short rest." in seen and "Practice trial 1 of 2" in seen
    d = storage.read_participant(work / "data" / "P04.h5")
    assert d.info.values == {"handedness": "right", "age": 29} and d.info.source == "terminal"
    assert [x.complete for x in d.practice] == [True, True] and len(d.trials) == 3
    ends = [e.text for e in d.events if e.kind == "break_end"]
    assert len(ends) == 2 and "extended by 5 s, ended by the experimenter" in ends[0]
    assert ends[1].endswith("ended by the experimenter")
    took = [float(re.search(r"took ([\d.]+) s", x).group(1)) for x in ends]
    assert all(x < 20 for x in took)


def test_dry_run_reports_the_planned_duration_of_what_is_left(work, quick_yaml):
    """run --dry-run: the form, the familiarization, trials, questionnaires and breaks
    (config.duration.session_duration, the same as validate), nothing written."""
    from softnash_study.config.duration import format_duration, session_duration
    from softnash_study.questionnaires import load_questionnaires

    proc = procedure_protocol(work, quick_yaml)
    p = load_protocol(proc).protocol
    res = run(work, "--dry-run", "--realtime")
    assert res.exit_code == 0, res.output
    qs = load_questionnaires(p.questionnaires, base_dir=work)
    d = session_duration(p, questionnaire_items={q.name: q.n_items for q in qs})
    # b(1) = 0.4, b(2) = 0.8 (every 2nd), none after trial 3; practice: (0.5 + 1.2) + (0.5 + 1.0)
    assert abs(d.breaks_s - 1.2) < 1e-9 and abs(d.familiarization_s - 3.2) < 1e-9
    out = res.output
    assert "participant information (estimated)" in out and "familiarization (2 practice trials)" in out
    assert f"{'total':<44} {format_duration(d.total_s):>11}" in out
    assert not (work / "data").exists() or not list((work / "data").glob("*.h5"))
    # skipping the familiarization leaves it out of the estimate
    res = run(work, "--dry-run", "--realtime", "--skip-familiarization")
    assert "familiarization (" not in res.output
