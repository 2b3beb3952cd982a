"""``softnash run`` end to end: the file contract, refusals, schedules, piped and pty
questionnaires, the experimenter menu, Ctrl-C and device errors (issue 5; issue 4 item 5).

The participant files are checked with h5py directly against shared/DESIGN.md, and
their contents against independent recomputations: the protocol hash from the
stored text, the target paths from the stored seeds, the scores from the stored
answers, the fake Omega.6's positions from its documented trajectory.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from fakedhd import library_path, parse_log
from softnash_study import storage
from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol
from softnash_study.config.schedule import load_schedule
from softnash_study.config.targets import generate_target
from softnash_study.questionnaires import builtin_questionnaire
from softnash_study.records import FLAG_FAULT, SAMPLE_FIELDS
from softnash_study.storage import read as storage_read

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
OMEGA = ROOT / "protocols" / "softnash-omega6.yaml"
SOAS = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
TLX = [30, 20, 25, 40, 35, 15]
QNAMES = ["soas", "tlx"]
runner = CliRunner()


# --------------------------------------------------------------------------- helpers


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A clean working folder (no schedules/ of the repository) with an answers file."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SOFTNASH_DEBUG", raising=False)
    (tmp_path / "A.yaml").write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    return tmp_path


def derived_protocol(folder: Path, name: str, **trial) -> Path:
    """quick.yaml with some ``trial:`` values replaced (e.g. countdown_s=0.5)."""
    text = QUICK.read_text()
    for key, value in trial.items():
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1, key
    path = folder / name
    path.write_text(text)
    return path


def cli(*args, input=None):
    return runner.invoke(app, [str(a) for a in args], input=input)


def run_cmd(data: Path, participant: str = "P01", *extra, protocol: Path = QUICK, answers: Path | None = None,
            input=None):
    args = ["run", protocol, "--participant", participant, "--device", "sim", "--data", data]
    if "--schedule" not in map(str, extra):  # no schedule: a pilot (a generated order)
        args.append("--pilot")
    if answers is not None:
        args += ["--answers", answers]
    return cli(*args, *extra, input=input)


def error_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("Error:")]


def all_files(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*") if p.is_file()}


def iso_tz(value: str) -> datetime:
    t = datetime.fromisoformat(value)
    assert t.tzinfo is not None, value
    return t


def expected_score(name: str, values: list[int]) -> float:
    """SoAS: mean after reversal r = min + max - v on reverse items; TLX: unweighted mean."""
    q = builtin_questionnaire(name)
    lo, hi = q.scale.min, q.scale.max
    return float(np.mean([lo + hi - v if it.reverse else v for it, v in zip(q.items, values)]))


def check_contract(path: Path, *, participant: str, protocol: Path, planned: list[tuple[str, int]] | None = None,
                   complete: list[int] | None = None, scripted: bool = True) -> dict:
    """Check a participant file against shared/DESIGN.md with h5py; returns {key: questionnaire values}.

    ``complete``: the trial indices that must be stored complete with both
    questionnaires (default: every planned trial)."""
    lp = load_protocol(protocol)
    p = lp.protocol
    answers: dict[str, dict[str, list[int]]] = {}
    assert storage.verify_file(path) == []
    with h5py.File(path, "r") as f:
        a = f.attrs
        for name in ("schema_version", "participant", "protocol_sha256", "software_version", "created"):
            assert name in a, name
        assert a["participant"] == participant
        iso_tz(str(a["created"]))
        # /protocol: the YAML text as run; its hash recomputed from that text
        text = f["protocol"].asstr()[()]
        assert text == protocol.read_text()
        assert load_protocol(protocol).sha256 == a["protocol_sha256"] == lp.sha256
        # /schedule: the planned order with seeds
        modes = [str(m) for m in f["schedule/mode"].asstr()[()]]
        seeds = [int(s) for s in f["schedule/seed"][()]]
        assert sorted(modes) == sorted(p.mode_names)
        if planned is not None:
            assert list(zip(modes, seeds)) == planned
        done = list(range(1, len(modes) + 1)) if complete is None else complete
        for i in done:
            key = f"{i:02d}_{modes[i - 1]}"
            assert key in f["trials"], key
            g = f["trials"][key]
            ga = g.attrs
            for name in ("mode", "tau", "trial_index", "seed", "complete", "started", "ended", "sample_rate_hz"):
                assert name in ga, (key, name)
            assert ga["mode"] == modes[i - 1] and int(ga["trial_index"]) == i and int(ga["seed"]) == seeds[i - 1]
            assert bool(ga["complete"]) is True
            assert iso_tz(str(ga["started"])) <= iso_tz(str(ga["ended"]))
            assert float(ga["sample_rate_hz"]) == p.trial.sample_rate_hz
            kind = next(m.kind for m in p.modes if m.name == modes[i - 1])
            assert math.isnan(float(ga["tau"])) == (kind != "softnash")
            n = p.trial.n_samples
            for name, (trailing, unit, _) in SAMPLE_FIELDS.items():
                d = g[name]
                assert d.shape == (n,) + trailing, (key, name)
                assert d.attrs["unit"] == unit and len(str(d.attrs["description"])) > 5, (key, name)
                assert d.chunks is not None and d.fletcher32, (key, name)
            for name in ("position", "velocity", "target", "target_velocity", "force", "human_command", "time"):
                assert name in g
            np.testing.assert_allclose(g["time"][()], np.arange(n) / p.trial.sample_rate_hz, rtol=0, atol=1e-12)
            # the target path is the one of the stored seed
            tgt = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt,
                                  seed=int(ga["seed"]))
            np.testing.assert_array_equal(g["target"][()], tgt.position)
            np.testing.assert_array_equal(g["target_velocity"][()], tgt.velocity)
            # the force sent respects the bound
            assert np.all(np.linalg.norm(g["force"][()], axis=1) <= p.safety.max_force_N * (1 + 1e-12))
            answers[key] = {}
            for qname in QNAMES:
                d = g["questionnaires"][qname]
                q = builtin_questionnaire(qname)
                values = [int(v) for v in d[()]]
                assert [str(x) for x in d.attrs["item_ids"]] == [it.id for it in q.items]
                assert len(d.attrs["response_times_s"]) == len(values)
                assert list(d.attrs["reverse_scored"]) == [it.reverse for it in q.items]
                assert bool(d.attrs["scripted"]) is scripted and bool(d.attrs["complete"]) is True
                assert float(d.attrs["score"]) == pytest.approx(expected_score(qname, values))
                assert d.attrs["unit"] is not None and len(str(d.attrs["description"])) > 5
                times = np.asarray(d.attrs["response_times_s"], dtype=float)
                if scripted:
                    assert np.all(np.isnan(times))
                else:
                    assert np.all(np.isfinite(times) & (times >= 0))
                answers[key][qname] = values
    return answers


def planned_of(path: Path) -> list[tuple[str, int]]:
    return storage.read_participant(path).schedule


def assisted_first(protocol: Path) -> str:
    """A participant ID whose pilot order starts with an assisted mode (forces are non-zero)."""
    from softnash_study.config.schedule import pilot_schedule

    lp = load_protocol(protocol)
    return next(pid for pid in (f"P{i:02d}" for i in range(1, 100)) if pilot_schedule(lp, pid).modes[0] != "NONE")


# --------------------------------------------------------------------------- end to end (--answers)


def test_cli_end_to_end_writes_a_complete_contract_file_and_refuses_a_second_run(work):
    res = run_cmd(work / "data", answers=work / "A.yaml")
    assert res.exit_code == 0, res.output
    path = work / "data" / "P01.h5"
    answers = check_contract(path, participant="P01", protocol=QUICK)
    assert len(answers) == 3
    assert all(v == {"soas": SOAS, "tlx": TLX} for v in answers.values())
    data = storage.read_participant(path)
    assert data.aborted == [] and data.simulated is True
    assert "session complete" in res.stderr and "pilot order" in res.stderr  # no schedule: a pilot, with a warning
    # the experimenter sees the mode, the participant never does
    for mode in ("CLASSIC", "NASH_2", "NONE"):
        assert mode in res.stderr and mode not in res.stdout
    # a second run is refused and leaves the file byte-identical
    before = path.read_bytes()
    mtime = path.stat().st_mtime_ns
    again = run_cmd(work / "data", answers=work / "A.yaml")
    assert again.exit_code == 2
    (line,) = error_lines(again.stderr)
    assert "finished" in line and "P01" in line
    assert path.read_bytes() == before and path.stat().st_mtime_ns == mtime
    assert not storage.tmp_path(path).exists()


def test_subprocess_end_to_end(work):
    cmd = [sys.executable, "-m", "softnash_study", "run", str(QUICK), "--participant", "P07", "--device", "sim", "--pilot",
           "--answers", str(work / "A.yaml"), "--data", str(work / "out")]
    res = subprocess.run(cmd, cwd=work, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    assert res.returncode == 0, res.stderr
    check_contract(work / "out" / "P07.h5", participant="P07", protocol=QUICK)
    assert "Traceback" not in res.stderr
    before = (work / "out" / "P07.h5").read_bytes()
    again = subprocess.run(cmd, cwd=work, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    assert again.returncode == 2 and len(error_lines(again.stderr)) == 1
    assert (work / "out" / "P07.h5").read_bytes() == before


@pytest.mark.parametrize("pid", ["../x", "a b", "", "x/y", "P01.h5", "..", "P\u00e91"])
def test_bad_participant_ids_exit_2_and_write_nothing(work, pid):
    before = all_files(work)
    res = run_cmd(work / "data", pid, answers=work / "A.yaml")
    assert res.exit_code == 2, res.output
    (line,) = error_lines(res.stderr)
    assert "--participant" in line and "Traceback" not in res.output
    assert all_files(work) == before
    assert not (work / "data").exists()


# --------------------------------------------------------------------------- schedules


def make_schedule(work: Path, protocol: Path, n: int, out: str) -> Path:
    res = cli("schedule", protocol, "-n", n, "--out", work / out)
    assert res.exit_code == 0, res.output
    return work / out


def test_a_schedule_file_gives_order_and_seeds(work):
    sched_path = make_schedule(work, QUICK, 4, "quick-n4.yaml")
    sched = load_schedule(sched_path)
    row = sched.participants[2]
    res = run_cmd(work / "data", row.id, "--schedule", sched_path, answers=work / "A.yaml")
    assert res.exit_code == 0, res.output
    planned = [(t.mode, int(t.seed)) for t in row.trials]
    path = work / "data" / f"{row.id}.h5"
    check_contract(path, participant=row.id, protocol=QUICK, planned=planned)
    with h5py.File(path, "r") as f:
        assert sorted(f["trials"]) == [f"{i + 1:02d}_{m}" for i, (m, _) in enumerate(planned)]
        assert f["schedule"].attrs["pilot"] == np.False_
        assert int(f["schedule"].attrs["sequence"]) == row.sequence
    assert "pilot" not in res.stderr
    # the protocol's schedule in the study's schedules/ (beside the protocol's folder) is found
    # without --schedule
    (work / "study" / "protocols").mkdir(parents=True)
    (work / "study" / "schedules").mkdir()
    proto = work / "study" / "protocols" / "quick.yaml"
    proto.write_text(QUICK.read_text())
    (work / "study" / "schedules" / sched_path.name).write_text(sched_path.read_text())
    row2 = sched.participants[1]
    assert [t.mode for t in row2.trials] != [t.mode for t in row.trials]
    res = cli("run", proto, "--participant", row2.id, "--device", "sim", "--answers", work / "A.yaml")
    assert res.exit_code == 0, res.output
    assert planned_of(work / "study" / "data" / f"{row2.id}.h5") == [(t.mode, int(t.seed)) for t in row2.trials]


def test_participant_not_in_the_schedule_exits_2(work):
    sched_path = make_schedule(work, QUICK, 3, "quick-n3.yaml")
    before = all_files(work)
    res = run_cmd(work / "data", "P99", "--schedule", sched_path, answers=work / "A.yaml")
    assert res.exit_code == 2
    (line,) = error_lines(res.stderr)
    assert "P99" in line and "not in" in line
    assert all_files(work) == before and not (work / "data").exists()


def test_a_schedule_of_another_protocol_is_refused(work):
    other = make_schedule(work, OMEGA, 2, "omega-n2.yaml")
    before = all_files(work)
    res = run_cmd(work / "data", "P01", "--schedule", other, answers=work / "A.yaml")
    assert res.exit_code == 2
    (line,) = error_lines(res.stderr)
    assert "does not match" in line and "omega-n2.yaml" in line
    assert all_files(work) == before and not (work / "data").exists()


# --------------------------------------------------------------------------- piped questionnaires


def answer_lines(values, *, bad=()) -> list[str]:
    return [*bad, *map(str, values), "y"]


def test_piped_answers_with_bad_ones_and_end_of_input_then_resume(work):
    """No --answers and stdin not a terminal: answers piped, bad ones asked again; end
    of input in trial 2's TLX keeps the trial and its SoAS, leaves the TLX open and
    exits 130; the rerun asks that TLX first, then runs trial 3."""
    s1, t1 = [2, 3, 4, 5, 6, 7, 1, 2, 3, 4], [0, 5, 50, 95, 100, 45]
    s2, t2 = [7, 7, 6, 6, 5, 5, 4, 4, 3, 3], [10, 20, 30, 40, 50, 60]
    s3, t3 = [1, 2, 3, 4, 5, 6, 7, 6, 5, 4], [90, 80, 70, 60, 50, 40]
    lines = []
    lines += ["9", "x", "", "4.5", "0"] + answer_lines(s1)  # out of range, not a number, empty, not whole, range
    lines += ["42", "105", "-5"] + answer_lines(t1)         # not a step of 5, out of range
    lines += answer_lines(s2)
    lines += [str(v) for v in t2[:2]]                        # then end of input
    data = work / "data"
    res = run_cmd(data, "P04", input="\n".join(lines) + "\n")
    assert res.exit_code == 130, res.output
    (line,) = error_lines(res.stderr)
    assert "tlx" in line and "end of input" in line and "run the same command" in line
    for reason in ("9 is out of range", "'x' is not a number", "No answer given", "4.5 is not a whole number",
                   "0 is out of range", "42 is not a step of 5", "105 is out of range", "-5 is out of range"):
        assert reason in res.stdout, reason
    path = data / "P04.h5"
    assert storage.verify_file(path) == []
    st = storage.session_state(path, questionnaire_names=QNAMES)
    assert st.complete == [1, 2] and st.missing_questionnaires == {2: ["tlx"]} and not st.finished
    d = storage.read_participant(path)
    assert d.trials[0].questionnaires["soas"].values == s1 and d.trials[0].questionnaires["tlx"].values == t1
    assert d.trials[1].questionnaires["soas"].values == s2 and "tlx" not in d.trials[1].questionnaires

    res2 = run_cmd(data, "P04", input="\n".join(answer_lines(t2) + answer_lines(s3) + answer_lines(t3)) + "\n")
    assert res2.exit_code == 0, res2.output
    out = res2.stdout
    tlx_title, soas_title = builtin_questionnaire("tlx").title, builtin_questionnaire("soas").title
    # the open questionnaire (trial 2's TLX) is asked first, before trial 3 starts
    assert out.index(tlx_title) < out.index("Trial 3 of 3") < out.index(soas_title)
    assert "Trial 1 of 3" not in out and "Trial 2 of 3" not in out
    answers = check_contract(path, participant="P04", protocol=QUICK, scripted=False)
    assert list(answers.values()) == [{"soas": s1, "tlx": t1}, {"soas": s2, "tlx": t2}, {"soas": s3, "tlx": t3}]
    assert storage.read_participant(path).aborted == []


# --------------------------------------------------------------------------- pseudo-terminal


def answer_at_pty(child, values, *, first_bad: str | None = None) -> None:
    for i, v in enumerate(values):
        child.expect(b"Your answer")
        if i == 0 and first_bad is not None:
            child.send(first_bad + "\n")
            child.expect(b"Your answer")
        child.send(f"{v}\n")
    child.expect(b"Enter y to accept")
    child.send("y\n")


MENU = b"[Enter] start, r N repeat trial N, s skip, u N undo skip, n note, p pause, q quit: "


def test_session_under_a_pty_with_the_experimenter_menu(work, pty_spawn):
    """A person at the terminal: start with Enter, answer (one bad answer), add a
    note, repeat trial 1, pause and resume, run trial 2, skip trial 3 with a reason."""
    protocol = derived_protocol(work, "quick-countdown.yaml", countdown_s="0.5")
    child = pty_spawn([sys.executable, "-m", "softnash_study", "run", str(protocol), "--pilot", "--participant", "P05",
                       "--device",
                 "sim", "--data", str(work / "data")], cwd=work)
    s1, t1 = [1, 2, 3, 4, 5, 6, 7, 1, 2, 3], [5, 10, 15, 20, 25, 30]
    s1b, t1b = [4, 4, 4, 4, 4, 4, 4, 4, 4, 4], [50, 50, 55, 50, 50, 50]
    s2, t2 = [7, 6, 5, 4, 3, 2, 1, 2, 3, 4], [100, 95, 90, 85, 80, 75]
    try:
        head = child.expect(MENU)
        assert b"next: trial 1/3" in head
        child.send("\n")
        child.expect(b"Go!")
        answer_at_pty(child, s1, first_bad="8")
        answer_at_pty(child, t1)
        child.expect(MENU)
        child.send("n\n")
        child.expect(b"note: ")
        child.send("cable checked\n")
        child.expect(b"note saved")
        child.expect(MENU)
        child.send("r\n")
        child.expect(b"reason for repeating trial 1: ")
        child.send("participant sneezed\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        head = child.expect(MENU)
        assert b"next: trial 1/3" in head
        child.send("\n")
        answer_at_pty(child, s1b)
        answer_at_pty(child, t1b)
        child.expect(MENU)
        child.send("p\n")
        child.expect(b"paused; [Enter] to resume: ")
        child.send("\n")
        head = child.expect(MENU)
        assert b"next: trial 2/3" in head
        child.send("\n")
        answer_at_pty(child, s2)
        answer_at_pty(child, t2)
        child.expect(MENU)
        child.send("s\n")
        child.expect(b"reason for skipping trial 3")
        child.send("participant tired\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        child.expect(b"repeat any trial? [N/Enter to finish]: ")
        child.send("\n")
        child.expect(b"session complete")
        code = child.finish()
    finally:
        child.kill()
    assert code == 0, child.seen[-2000:]
    assert b"8 is out of range" in child.seen
    path = work / "data" / "P05.h5"
    answers = check_contract(path, participant="P05", protocol=protocol, complete=[1, 2], scripted=False)
    plan = planned_of(path)
    k1, k2 = f"01_{plan[0][0]}", f"02_{plan[1][0]}"
    assert answers == {k1: {"soas": s1b, "tlx": t1b}, k2: {"soas": s2, "tlx": t2}}
    d = storage.read_participant(path)
    assert [t.key for t in d.trials] == [k1, k2]  # trial 3 skipped: never run
    (old,) = d.aborted
    assert old.trial_index == 1 and old.complete and old.attrs["moved_reason"] == "repeat: participant sneezed"
    assert old.questionnaires["soas"].values == s1 and old.questionnaires["tlx"].values == t1
    ev = [(e.kind, e.trial_index, e.text) for e in d.events]
    # notes and pauses concern the trial about to run; a repeat the trial repeated
    assert [e[:2] for e in ev] == [("note", 2), ("repeat", 1), ("pause", 2), ("resume", 2), ("skip", 3), ("finish", None)]
    assert ev[0][2] == "cable checked" and ev[1][2] == "participant sneezed" and ev[4][2] == "participant tired"
    for e in d.events:
        iso_tz(e.time)
    st = storage.session_state(path, questionnaire_names=QNAMES)
    assert st.finished and st.closed and st.skipped == [3]


# --------------------------------------------------------------------------- Ctrl-C


class Reader(threading.Thread):
    """Collects a pipe's lines; ``wait_for(text)`` blocks until a line contains it."""

    def __init__(self, pipe):
        super().__init__(daemon=True)
        self.pipe, self.lines, self.cond = pipe, [], threading.Condition()
        self.start()

    def run(self):
        for line in self.pipe:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()
        with self.cond:
            self.lines.append(None)
            self.cond.notify_all()

    def wait_for(self, text: str, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        with self.cond:
            while not any(ln is not None and text in ln for ln in self.lines):
                if None in self.lines:
                    raise AssertionError(f"ended before {text!r}: {''.join(l for l in self.lines if l)}")
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {text!r}")
                self.cond.wait(left)

    def text(self) -> str:
        return "".join(ln for ln in self.lines if ln)


def start_session(args, cwd, env=None):
    proc = subprocess.Popen([sys.executable, "-m", "softnash_study", "run", "--pilot", *map(str, args)], cwd=cwd,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    return proc, Reader(proc.stdout), Reader(proc.stderr)


def test_ctrl_c_during_a_realtime_trial_then_resume(work):
    args = [QUICK, "--participant", "P06", "--device", "sim", "--answers", work / "A.yaml", "--data", work / "data"]
    proc, out, err = start_session([*args, "--realtime"], work)
    try:
        out.wait_for("Go!")  # after the 3 s countdown, the trial runs in real time (5 s)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    out.join(5), err.join(5)
    assert code == 130, err.text()
    (line,) = error_lines(err.text())
    assert "interrupted during trial 1" in line and "forces zeroed" in line
    path = work / "data" / "P06.h5"
    d = storage.read_participant(path)
    (t,) = d.trials
    n_planned = load_protocol(QUICK).protocol.trial.n_samples
    assert t.trial_index == 1 and not t.complete and 0 < t.n_samples < n_planned
    assert "Ctrl-C" in t.attrs["abort_reason"] and t.attrs["realtime"] == np.True_
    first = t.load_samples()
    assert [(e.kind, e.trial_index) for e in d.events] == [("abort", 1)]
    # rerun (as fast as possible): trial 1 runs again, its incomplete attempt kept under /aborted
    res = run_cmd(work / "data", "P06", answers=work / "A.yaml")
    assert res.exit_code == 0, res.output
    check_contract(path, participant="P06", protocol=QUICK)
    d = storage.read_participant(path)
    assert [x.key for x in d.trials] == [f"{i + 1:02d}_{m}" for i, (m, _) in enumerate(d.schedule)]
    assert all(x.complete for x in d.trials)
    (old,) = d.aborted
    assert old.trial_index == 1 and not old.complete and old.n_samples == t.n_samples
    again = old.load_samples()
    for name in first:
        np.testing.assert_array_equal(again[name], first[name])
    assert [e.kind for e in d.events] == ["abort", "resume_session", "finish"]


#: the fake's settings for whole sessions: a trajectory inside the go-to-start radius (sqrt(1.5) A = 6 mm),
#: and a watchdog tolerance for this loaded, shared machine (tests/devices/test_omega_firmware.py)
OMEGA_SESSION_FAKE = {"FAKE_DHD_AMPLITUDE": "0.005", "FAKE_DHD_WATCHDOG_SLACK_MS": "200"}


def omega_env(tmp: Path, **fake) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FAKE_DHD_") and k != "SOFTNASH_DEBUG"}
    env.update(SOFTNASH_DHD_LIB=library_path(), FAKE_DHD_LOG=str(tmp / "dhd.log"), **OMEGA_SESSION_FAKE,
               **{k: str(v) for k, v in fake.items()})
    return env


def trial_steps(calls):
    """The servo steps in a fake-SDK log: (index of dhdSetForce, force) per trial read..dhdSetForce (the trial
    loop's reads include dhdGetButton, the idle service's do not)."""
    steps, pending = [], False
    for i, c in enumerate(calls):
        if c.name == "dhdGetButton":
            pending = True
        elif c.name == "dhdSetForce" and pending:
            steps.append((i, np.array(c.floats()[:3])))
            pending = False
    return steps


def test_ctrl_c_on_the_omega6_sends_zero_force_at_once(work):
    """SIGINT during a real-time trial on the Omega.6 (fake SDK): the step that sees the
    flag is the last one; the very next SDK call is dhdSetForce(0, 0, 0)."""
    protocol = derived_protocol(work, "quick-cd.yaml", countdown_s="0.2")
    pid = assisted_first(protocol)
    proc, out, err = start_session([protocol, "--participant", pid, "--device", "omega6", "--no-display",
                                    "--answers", work / "A.yaml", "--data", work / "data"], work, env=omega_env(work))
    try:
        out.wait_for("Go!")
        time.sleep(1.2)  # past the 0.5 s fade-in: non-zero forces
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    out.join(5), err.join(5)
    assert code == 130, err.text()
    d = storage.read_participant(work / "data" / f"{pid}.h5")
    (t,) = d.trials
    assert not t.complete and t.attrs["realtime"] == np.True_
    s = t.load_samples(["force", "position"])
    calls = parse_log((work / "dhd.log").read_text())
    steps = trial_steps(calls)
    # every step read from the device is stored, and the stored force is the force sent
    # (to rounding: the device clips again, as its last line of defence)
    assert len(steps) == t.n_samples
    np.testing.assert_allclose(np.array([f for _, f in steps]), s["force"], rtol=1e-12, atol=1e-12)
    assert np.linalg.norm(s["force"][-1]) > 0
    last = steps[-1][0]
    nxt = calls[last + 1]
    assert nxt.name == "dhdSetForce" and nxt.floats()[:3] == (0.0, 0.0, 0.0)
    assert [c.name for c in calls[-3:]] == ["dhdSetBrakes", "dhdStop", "dhdClose"]
    assert all(c.floats()[:3] == (0.0, 0.0, 0.0) for c in calls[last + 1:] if c.name == "dhdSetForce")


# --------------------------------------------------------------------------- device error mid-trial


def fake_position(k, amp: float = 0.005, freq: float = 0.5, dt: float = 0.001) -> np.ndarray:
    """The fake's documented trajectory: p_i = A sin(2 pi f k dt + 2 pi i / 3) (k: an int or an array)."""
    k = np.asarray(k, dtype=float)[..., None]
    return amp * np.sin(2 * math.pi * freq * k * dt + 2 * math.pi * np.arange(3) / 3)


@pytest.mark.parametrize("sticky", [False, True], ids=["transient", "disconnect"])
def test_device_error_mid_trial_on_the_omega6(work, fake_dhd, monkeypatch, sticky):
    fail_at = 1500
    for key, value in OMEGA_SESSION_FAKE.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("FAKE_DHD_FAIL_CALL", "dhdGetButton")  # read by the trial loop only, once a step
    monkeypatch.setenv("FAKE_DHD_FAIL_AT", str(fail_at))
    monkeypatch.setenv("FAKE_DHD_FAIL_MSG", "USB cable pulled")
    if sticky:
        monkeypatch.setenv("FAKE_DHD_FAIL_STICKY", "1")
    pid = assisted_first(QUICK)
    args = ["run", QUICK, "--participant", pid, "--device", "omega6", "--no-realtime", "--no-display", "--pilot",
            "--answers", work / "A.yaml", "--data", work / "data"]
    res = cli(*args)
    assert res.exit_code == 4, res.output
    assert "Traceback" not in res.output
    (line,) = error_lines(res.stderr)
    assert "dhdGetButton" in line and "USB cable pulled" in line and "saved as incomplete" in line
    # zero force was the last force sent, and the device was closed
    calls = fake_dhd.calls()
    forces = [c for c in calls if c.name == "dhdSetForce"]
    assert forces[-1].floats()[:3] == (0.0, 0.0, 0.0)
    fail = next(i for i, c in enumerate(calls) if c.name == "dhdGetButton" and c.rc == "-1")
    assert np.linalg.norm(trial_steps(calls[:fail])[-1][1]) > 0.1  # the step before the failure pushed
    # nothing but zero force after the failure (the idle service's, until the close)
    assert all(c.floats()[:3] == (0.0, 0.0, 0.0) for c in calls[fail:] if c.name == "dhdSetForce")
    assert [c.name for c in calls[fail:]][-2:] == ["dhdStop", "dhdClose"]  # closing attempted, last
    if not sticky:  # (after a disconnect every call fails, the close too)
        np.testing.assert_array_equal(fake_dhd.last_force(), np.zeros(3))
        assert not fake_dhd.is_open()
    # the file is readable, with the samples so far as an incomplete trial
    path = work / "data" / f"{pid}.h5"
    assert storage.verify_file(path) == []
    d = storage.read_participant(path)
    (t,) = d.trials
    assert t.trial_index == 1 and not t.complete and t.n_samples == fail_at - 1
    assert "device error" in t.attrs["abort_reason"] and "USB cable pulled" in t.attrs["abort_reason"]
    s = t.load_samples()
    # consecutive reads of the fake's trajectory (the idle service read before the trial: find where it started)
    ks = np.arange(2000)  # one period of the trajectory
    k0 = int(np.argmin(np.linalg.norm(fake_position(ks) - s["position"][0], axis=1)))
    np.testing.assert_allclose(s["position"], fake_position(k0 + np.arange(fail_at - 1)), atol=1e-15)
    assert s["flags"][-1] & FLAG_FAULT
    assert [(e.kind, e.trial_index) for e in d.events] == [("abort", 1)]
    assert d.device.get("backend") == "omega6" and d.simulated is False
    if sticky:
        return
    # the device is fine again: the same command re-runs trial 1 and finishes
    monkeypatch.delenv("FAKE_DHD_FAIL_AT")
    fake_dhd.reset()
    res = cli(*args)
    assert res.exit_code == 0, res.output
    d = storage.read_participant(path)
    assert [x.complete for x in d.trials] == [True, True, True]
    (old,) = d.aborted
    assert old.trial_index == 1 and not old.complete and old.n_samples == fail_at - 1
    assert not fake_dhd.is_open()


# --------------------------------------------------------------------------- Ctrl-C outside the servo loop


def sigint_during(monkeypatch, module, name: str, call: int):
    """Make ``module.name`` send SIGINT to this process at its ``call``-th call, before doing its work."""
    original = getattr(module, name)
    count = [0]

    def wrapped(*args, **kwargs):
        count[0] += 1
        if count[0] == call:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs in this (main) thread, inside the call
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)
    return count


def test_ctrl_c_during_a_commit_does_not_abort_it(work, monkeypatch):
    """SIGINT while trial 2 is being committed: the commit completes, then the session
    stops with exit 130; the rerun runs trial 3 only."""
    sigint_during(monkeypatch, storage, "commit_trial", 2)
    res = run_cmd(work / "data", "P10", answers=work / "A.yaml")
    assert res.exit_code == 130, res.output
    (line,) = error_lines(res.stderr)
    assert "interrupted after trial 2" in line and "saved as complete" in line
    path = work / "data" / "P10.h5"
    st = storage.session_state(path, questionnaire_names=QNAMES)
    assert st.complete == [1, 2] and st.missing_questionnaires == {} and st.next_trial.index == 3
    monkeypatch.undo()
    monkeypatch.chdir(work)
    res = run_cmd(work / "data", "P10", answers=work / "A.yaml")
    assert res.exit_code == 0, res.output
    assert "trial 1/3" not in res.stderr and "trial 2/3" not in res.stderr and "trial 3/3" in res.stderr
    check_contract(path, participant="P10", protocol=QUICK)


def test_ctrl_c_while_reading_the_file_between_trials(work, monkeypatch):
    """SIGINT inside an h5py read between trials is a clean interruption (exit 130, one
    line), not an internal error, and nothing is lost."""
    # session_state reads through storage.read.read_participant
    sigint_during(monkeypatch, storage_read, "read_participant", 3)  # the read before trial 3
    res = run_cmd(work / "data", "P11", answers=work / "A.yaml")
    assert res.exit_code == 130, res.output
    (line,) = error_lines(res.stderr)
    assert "interrupted" in line and "internal error" not in line
    path = work / "data" / "P11.h5"
    assert storage.verify_file(path) == []
    st = storage.session_state(path, questionnaire_names=QNAMES)
    assert not st.finished and all(storage.read_participant(path).trials[i - 1].complete for i in st.complete)


def test_ctrl_c_during_the_countdown_records_nothing_of_the_trial(work, monkeypatch):
    from softnash_study.session import SessionUI

    protocol = derived_protocol(work, "quick-cd.yaml", countdown_s="0.3", duration_s="0.5", fade_in_s="0.1",
                                fade_out_s="0.1")
    original = SessionUI.participant

    def participant(self, text):
        original(self, text)
        if text.strip().endswith("...") and "Trial 2" in "".join(getattr(self, "_seen", [])):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.02)
        self._seen = getattr(self, "_seen", []) + [text]

    monkeypatch.setattr(SessionUI, "participant", participant)
    res = run_cmd(work / "data", "P12", "--realtime", protocol=protocol, answers=work / "A.yaml")
    assert res.exit_code == 130, res.output
    (line,) = error_lines(res.stderr)
    assert "before trial 2" in line and "nothing of it was recorded" in line
    d = storage.read_participant(work / "data" / "P12.h5")
    assert [t.trial_index for t in d.trials] == [1] and d.trials[0].complete
    assert d.events == [] and "Go!" not in res.stdout.split("Trial 2 of 3")[1]


# --------------------------------------------------------------------------- more refusals


def test_bad_device_or_answers_exit_2_and_write_nothing(work):
    before = all_files(work)
    res = cli("run", QUICK, "--participant", "P01", "--device", "foo", "--answers", work / "A.yaml", "--data",
              work / "data")
    assert res.exit_code == 2 and "--device" in error_lines(res.stderr)[0]
    res = run_cmd(work / "data", "P01", answers=work / "missing.yaml")
    assert res.exit_code == 2 and "missing.yaml" in error_lines(res.stderr)[0]
    assert all_files(work) == before and not (work / "data").exists()


def test_a_resume_must_continue_what_the_file_started(work, monkeypatch):
    """Resuming on another device backend, or with a schedule that plans another order
    for the participant, is refused with the file untouched; the same schedule is fine."""
    sched_path = make_schedule(work, QUICK, 4, "quick-n4.yaml")
    sched = load_schedule(sched_path)
    pid = sched.participants[0].id
    sigint_during(monkeypatch, storage, "commit_trial", 1)  # stop after trial 1
    res = run_cmd(work / "data", pid, "--schedule", sched_path, answers=work / "A.yaml")
    assert res.exit_code == 130, res.output
    monkeypatch.undo()
    monkeypatch.chdir(work)
    path = work / "data" / f"{pid}.h5"
    before = path.read_bytes()
    res = cli("run", QUICK, "--participant", pid, "--device", "omega6", "--no-display", "--pilot", "--answers",
              work / "A.yaml", "--data", work / "data")
    assert res.exit_code == 2
    (line,) = error_lines(res.stderr)
    assert "started on device sim" in line
    # another participant's order under this ID
    other = sched_path.read_text().replace(f"id: {pid}", "id: TMP").replace(f"id: {sched.participants[1].id}",
                                                                            f"id: {pid}")
    (work / "other.yaml").write_text(other)
    assert [t.mode for t in load_schedule(work / "other.yaml").participants[1].trials] != \
        [t.mode for t in sched.participants[0].trials]
    res = run_cmd(work / "data", pid, "--schedule", work / "other.yaml", answers=work / "A.yaml")
    assert res.exit_code == 2, res.output
    assert "--schedule" in error_lines(res.stderr)[0]
    assert path.read_bytes() == before
    res = run_cmd(work / "data", pid, "--schedule", sched_path, answers=work / "A.yaml")
    assert res.exit_code == 0, res.output
    check_contract(path, participant=pid, protocol=QUICK, planned=[(t.mode, int(t.seed)) for t in sched.participants[0].trials])


def test_blind_session_names_no_mode_on_the_console(tmp_path):
    """--blind: the console never names a mode; the file still records every mode."""
    import h5py as _h5py

    answers = tmp_path / "a.yaml"
    answers.write_text("soas: [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]\ntlx: [30, 20, 25, 40, 35, 15]\n")
    r = CliRunner().invoke(app, ["run", "protocols/quick.yaml", "--participant", "B1", "--device", "sim", "--pilot",
                                 "--answers", str(answers), "--data", str(tmp_path / "d"), "--blind"])
    assert r.exit_code == 0, r.output
    for name in ("CLASSIC", "NASH_2", "NONE"):
        assert name not in r.output
    with _h5py.File(tmp_path / "d" / "B1.h5") as f:
        assert sorted(g.attrs["mode"] for g in f["trials"].values()) == ["CLASSIC", "NASH_2", "NONE"]


def test_a_session_that_cannot_start_leaves_no_file(tmp_path, monkeypatch):
    """A device that does not open, or scripted answers that miss a trial, write nothing."""
    monkeypatch.setenv("SOFTNASH_DHD_LIB", str(tmp_path / "no-such-libdhd.so"))
    data = tmp_path / "d"
    r = CliRunner().invoke(app, ["run", "protocols/quick.yaml", "--participant", "N1", "--device", "omega6", "--pilot",
                                 "--no-display",
                                 "--data", str(data)])
    assert r.exit_code == 4 and not (data / "N1.h5").exists()
    keyed = tmp_path / "k.yaml"
    keyed.write_text("trials:\n  1: {soas: [5,5,4,6,3,5,4,4,5,3], tlx: [30,20,25,40,35,15]}\n")
    r = CliRunner().invoke(app, ["run", "protocols/quick.yaml", "--participant", "N2", "--device", "sim", "--pilot",
                                 "--answers", str(keyed), "--data", str(data)])
    assert r.exit_code == 2 and "no answers for trial 2" in r.output and not (data / "N2.h5").exists()
    r = CliRunner().invoke(app, ["run", "protocols/quick.yaml", "--participant", "N3", "--device", "sim", "--pilot",
                                 "--data", "protocols/quick.yaml"])
    assert r.exit_code == 2 and "--data" in r.output and "internal error" not in r.output
