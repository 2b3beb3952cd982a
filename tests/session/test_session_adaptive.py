"""Adaptive sessions (issue 16, item 2): ``softnash run`` on a protocol with a tuning block.

Each TUNE trial's tau must be the optimiser's choice from that participant's history as
stored before the trial: the metrics are recomputed here from the stored samples, the
objective from the protocol's weights by hand, and the first taus are the documented
space-filling points.  The recommendation must be the posterior-mean optimum of the whole
history, and the RECOMMENDED trials must run at it.  A blind session names no tau; the
experimenter's menu refuses what would rewrite the history.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.control.modes import compute_gains
from softnash_study.errors import InputError
from softnash_study.tuning import optimiser

ROOT = Path(__file__).resolve().parents[2]
ADAPTIVE = ROOT / "protocols" / "softnash-adaptive.yaml"
SOAS = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
TLX = [30, 20, 25, 40, 35, 15]


def adaptive_protocol(folder: Path, *, tuning_trials: int = 5, initial: int = 2, comparison: int = 1,
                      questionnaires: bool = True, name: str = "short.yaml") -> Path:
    """The shipped adaptive protocol with 0.3 s trials, no countdown and a shorter tuning block."""
    text = ADAPTIVE.read_text()
    for key, value in (("duration_s", "0.3"), ("fade_in_s", "0.1"), ("fade_out_s", "0.1"), ("countdown_s", "0"),
                       ("tuning_trials", str(tuning_trials)), ("comparison_trials", str(comparison)),
                       ("initial_trials", str(initial)), ("grid_points", "41"), ("restarts", "1")):
        text, n = re.subn(rf"^(\s+{key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1, key
    if not questionnaires:  # a metrics-only objective, no questionnaires: a quick menu test at a terminal
        text, n = re.subn(r"^questionnaires:.*?\n(?=\S)", "questionnaires: []\n", text, count=1, flags=re.M | re.S)
        assert n == 1
        text, n = re.subn(r"^\s+tlx: \{weight.*\n", "", text, count=1, flags=re.M)
        assert n == 1
    path = folder / name
    path.write_text(text)
    return path


def write_answers(folder: Path) -> Path:
    path = folder / "A.yaml"
    path.write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    return path


def run(args) -> SimpleNamespace:
    result = CliRunner().invoke(app, [str(a) for a in args])
    return SimpleNamespace(code=result.exit_code, out=result.stdout, err=result.stderr)


def metrics_from_samples(t) -> dict[str, float]:
    """RMS error (mm), conflict energy (J) and NFI from the stored samples (docs/metrics.md)."""
    s = t.load_samples(["position", "target", "velocity", "force"])
    dt = 1.0 / float(t.attrs["sample_rate_hz"])
    e = s["position"].astype(float) - s["target"].astype(float)
    power = np.einsum("ij,ij->i", s["force"].astype(float), s["velocity"].astype(float))
    conflict = float(np.sum(np.maximum(0.0, -power)) * dt)
    assist = float(np.sum(np.linalg.norm(s["force"].astype(float), axis=1)) * dt)
    return {"rms_mm": 1e3 * math.sqrt(float(np.mean(np.sum(e * e, axis=1)))), "conflict_J": conflict,
            "nfi": conflict / assist}


def costs_by_hand(rows: list[dict]) -> list[float]:
    """The shipped objective: J = rms/mean(rms of trials 1-2) + conflict/mean(conflict of 1-2) + 0.5 tlx/50."""
    if not rows:
        return []
    s_rms = np.mean([abs(r["rms_mm"]) for r in rows[:2]])
    s_conf = np.mean([abs(r["conflict_J"]) for r in rows[:2]])
    return [r["rms_mm"] / s_rms + r["conflict_J"] / s_conf + 0.5 * r["tlx"] / 50.0 for r in rows]


def test_an_adaptive_session_chooses_every_tau_from_its_history(tmp_path):
    proto = adaptive_protocol(tmp_path)
    tuning = load_protocol(proto).protocol.tuning
    r = run(["run", proto, "--participant", "P01", "--device", "sim", "--answers", write_answers(tmp_path),
             "--data", tmp_path / "data", "--pilot", "--no-display"])
    assert r.code == 0, r.err
    d = storage.read_participant(tmp_path / "data" / "P01.h5")
    tune = [t for t in d.trials if t.mode == "TUNE"]
    assert [int(t.attrs["tuning_index"]) for t in tune] == [1, 2, 3, 4, 5]
    tlx = float(np.mean(TLX))  # raw TLX: the mean of the six subscales
    rows = []
    grid = optimiser.tau_grid(tuning)
    assert np.allclose(grid, np.geomspace(0.1, 12.0, 41))
    for k, t in enumerate(tune):
        m = metrics_from_samples(t)
        for name, v in m.items():  # what the objective used is the trial's own metric
            assert float(t.attrs[f"tuning_{name}"]) == pytest.approx(v, rel=1e-9), name
        assert t.questionnaires["tlx"].score == pytest.approx(tlx)
        J = costs_by_hand(rows)  # the history before trial k
        expect = optimiser.choose_next(tuning, "P01", [float(x.tau) for x in tune[:k]], J)
        assert float(t.tau) == expect.tau and t.attrs["tuning_method"] == expect.method
        for attr, v in (("tuning_acquisition", expect.acquisition), ("tuning_posterior_mean", expect.mean),
                        ("tuning_posterior_sd", expect.sd)):
            assert (math.isnan(v) and math.isnan(t.attrs[attr])) or t.attrs[attr] == pytest.approx(v, rel=1e-9)
        rows.append({**m, "tlx": tlx})
    # the first two taus: the van der Corput points 1/2 and 1/4 of the grid, before any GP
    assert [float(t.tau) for t in tune[:2]] == [grid[20], grid[10]]
    assert all(t.attrs["tuning_method"] == "ei" for t in tune[2:])
    rec = optimiser.recommend(tuning, "P01", [float(t.tau) for t in tune], costs_by_hand(rows))
    assert d.tuning["recommended_tau"] == rec.tau and d.tuning["tuning_trials"] == 5
    assert (d.tuning["tau_low"], d.tuning["tau_high"]) == (rec.tau_low, rec.tau_high)
    by_mode = {t.mode: t for t in d.trials if t.mode != "TUNE"}
    assert by_mode["RECOMMENDED"].tau == rec.tau and by_mode["RECOMMENDED"].kind == "softnash"
    assert by_mode["CLASSIC"].kind == "classic"
    assert [e.kind for e in d.events] == ["recommendation", "finish"]
    assert f"tau {rec.tau:.3g}" in r.err  # not blind: the experimenter sees the choices
    st = run(["status", tmp_path / "data", "--json"])
    assert st.code == 0, st.err
    row = json.loads(st.out)["participants"][0]
    assert row["recommended_tau"] == rec.tau and row["tuning_done"] == 5


def test_a_blind_adaptive_session_never_names_a_tau(tmp_path):
    proto = adaptive_protocol(tmp_path, tuning_trials=3)
    r = run(["run", proto, "--participant", "B01", "--device", "sim", "--answers", write_answers(tmp_path),
             "--data", tmp_path / "data", "--pilot", "--no-display", "--blind"])
    assert r.code == 0, r.err
    d = storage.read_participant(tmp_path / "data" / "B01.h5")
    said = r.err + r.out
    assert "tuning trial 3 of 3: tau chosen from 2 trials (hidden)" in said
    assert "the recommendation from 3 trials is stored (hidden)" in said
    assert not re.search(r"tau \d", said), said  # no tau value, no mode name on any line
    assert "RECOMMENDED" not in said and "CLASSIC" not in said and "TUNE" not in said
    taus = {float(t.tau) for t in d.trials if t.mode in ("TUNE", "RECOMMENDED")}
    for tau in taus:
        assert f"{tau:.3g}" not in re.sub(r"seed \d+", "", said)


def test_the_menu_keeps_the_tuning_history_a_history(tmp_path, pty_spawn):
    """At a terminal: r N of an earlier tuning trial is refused (later taus depend on it); the latest can
    be repeated and runs again at the same tau; after the recommendation no tuning trial comes back."""
    proto = adaptive_protocol(tmp_path, tuning_trials=3, questionnaires=False)
    data = tmp_path / "data"
    child = pty_spawn([sys.executable, "-m", "softnash_study", "run", str(proto), "--participant", "M1", "--device",
                       "sim", "--pilot", "--no-display", "--data", str(data)], cwd=tmp_path)
    menu = b"q quit: "
    try:
        for _ in range(3):
            child.expect(menu)
            child.send("\n")
        child.expect(menu)
        child.send("r 1\n")
        head = child.expect(menu)
        assert b"trial 1 is not the latest tuning trial (trial 3 is)" in head, head
        first = storage.read_participant(data / "M1.h5").trial(3)
        child.send("r 3\n")
        child.expect(b"reason for repeating trial 3: ")
        child.send("distracted\n")
        child.expect(b"[y/N]: ")
        child.send("y\n")
        head = child.expect(menu)
        assert b"next: trial 3/5" in head
        child.send("\n")
        for _ in range(2):
            child.expect(menu)
            child.send("\n")
        child.expect(b"repeat any trial? [N/Enter to finish]: ")
        child.send("2\n")
        head = child.expect(b"repeat any trial? [N/Enter to finish]: ")
        assert b"the recommendation is stored (it is never replaced)" in head, head
        child.send("\n")
        assert child.finish() == 0
    finally:
        child.kill()
    d = storage.read_participant(data / "M1.h5")
    again = d.trial(3)
    assert [a.trial_index for a in d.aborted] == [3]
    assert again.tau == first.tau == d.aborted[0].tau  # the same history gives the same choice
    assert int(again.attrs["tuning_index"]) == 3
    assert [(e.kind, e.trial_index) for e in d.events] == [("repeat", 3), ("recommendation", None), ("finish", None)]


def _hardware_session(p):
    said: list[str] = []
    return SimpleNamespace(p=p, hardware=True, gains=compute_gains(p), ui=SimpleNamespace(experimenter=said.append)), said


def test_on_hardware_every_tau_of_the_range_passes_the_released_stylus_check(tmp_path):
    from softnash_study.session.adaptive import check_hardware_range

    text = ADAPTIVE.read_text().replace("range: [0.1, 12.0]", "range: [0.1, 20.0]")
    assert text != ADAPTIVE.read_text()
    wide = parse_protocol(text)
    s, said = _hardware_session(wide)
    with pytest.raises(InputError, match=r"tuning.parameter.range: tau 13\.8 to 20 puts energy into a released"):
        check_hardware_range(s)
    # independently: a fixed NASH mode at the first refused tau is an active mode, at the last allowed one it is not
    grid = optimiser.tau_grid(wide.tuning)
    first = float(grid[np.argmax(grid >= 13.8)])
    modes = [{"name": "A", "kind": "softnash", "tau": first}, {"name": "B", "kind": "softnash", "tau": float(grid[grid < 13.8][-1])}]
    fixed = parse_protocol(text.replace("  - {name: NASH_2, kind: softnash, tau: 2}",
                                        "\n".join(f"  - {{name: {m['name']}, kind: softnash, tau: {m['tau']!r}}}" for m in modes)))
    assert compute_gains(fixed).active_modes == ("A",)
    allowed = parse_protocol(text.replace("  watchdog_late_s:", "  allow_active_modes: true\n  watchdog_late_s:"))
    s, said = _hardware_session(allowed)
    check_hardware_range(s)
    assert said and said[0].startswith("warning: tau 13.8 to 20 of the tuning range")
    s, said = _hardware_session(load_protocol(ADAPTIVE).protocol)  # the shipped range is safe
    check_hardware_range(s)
    assert said == []


def test_practice_of_the_first_scheduled_mode_is_refused_in_an_adaptive_protocol(tmp_path):
    proto = adaptive_protocol(tmp_path)
    text = proto.read_text() + "\nfamiliarization:\n  trials:\n    - {mode: first_scheduled, duration_s: 5}\n"
    proto.write_text(text)
    r = run(["validate", proto])
    assert r.code == 2 and r.err.count("\n") == 1
    assert "familiarization.trials[0].mode: first_scheduled is a tuning trial" in r.err


def _choices(path: Path) -> dict:
    """Per trial key: mode, tau, the tuning record and the samples; and the recommendation."""
    d = storage.read_participant(path)
    out = {t.key: (t.mode, repr(float(t.tau)), {k: repr(v) for k, v in t.attrs.items() if k.startswith("tuning_")},
                   {k: v.tobytes() for k, v in t.load_samples(["position", "force"]).items()}) for t in d.trials}
    out["/tuning"] = {k: repr(v) for k, v in d.tuning.items() if k != "computed"}  # repr: NaN equals NaN
    return out


def test_an_adaptive_session_killed_at_random_moments_resumes_with_the_same_choices(tmp_path):
    """SIGKILL at random moments (in start-up, trials, GP fits, commits), rerun until finished: the file
    verifies after every kill, and every tau, tuning record, sample and the recommendation equal those
    of the same participant's uninterrupted session."""
    import random
    import signal
    import subprocess
    import time

    from test_session_kill import check_file, run_once

    proto = adaptive_protocol(tmp_path, tuning_trials=4)
    answers = write_answers(tmp_path)

    def cmd(data: Path) -> list[str]:
        return [sys.executable, "-m", "softnash_study", "run", str(proto), "--participant", "K01", "--device", "sim",
                "--answers", str(answers), "--data", str(data), "--no-display", "--pilot"]

    ref = subprocess.Popen(cmd(tmp_path / "ref"), cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)
    lines = []
    for line in ref.stderr:  # the session's work: from the device line to the end
        lines.append(line)
        if "] device:" in line:
            t0 = time.monotonic()
    span = time.monotonic() - t0
    assert ref.wait(timeout=300) == 0, "".join(lines)
    rng = random.Random(16)
    path = tmp_path / "data" / "K01.h5"
    seen: dict = {}
    incomplete: dict = {}
    kills = kills_with_file = runs = 0
    while True:
        runs += 1
        assert runs < 40, "the session never finished"
        signum = signal.SIGKILL if kills < 8 and runs < 25 else None
        early = rng.random() < 0.2  # also in start-up and the file's creation
        left = 1.0 if not path.exists() else 1 - len(storage.session_state(path, questionnaire_names=["soas", "tlx"])
                                                     .complete) / 6
        code, err, _ = run_once(cmd(tmp_path / "data"), tmp_path, signum, rng.uniform(0.5, 2.5) if early else None,
                                None if early else rng.uniform(0.0, span * left))
        if code == -signal.SIGKILL:
            kills += 1
            kills_with_file += path.exists()
        elif code == 0 or (code == 2 and "is finished" in err):
            break
        else:
            raise AssertionError(f"unexpected exit {code}:\n{err}")
        if path.exists():
            check_file(path, seen, incomplete)
    assert kills >= 6 and kills_with_file >= 4, (kills, kills_with_file)
    assert _choices(path) == _choices(tmp_path / "ref" / "K01.h5")


def test_the_omega6_keeps_its_zero_force_commands_while_the_optimiser_chooses(tmp_path, monkeypatch, fake_dhd):
    """On the Omega.6 (the fake SDK's firmware watchdog, 20 ms) the GP fits between trials run while the
    idle service commands every servo period: no force is dropped and no gap reaches the watchdog."""
    slack_ms = 200  # the fake's watchdog tolerance on a loaded, shared machine (as test_break_omega.py)
    monkeypatch.chdir(tmp_path)
    for key, value in {"FAKE_DHD_AMPLITUDE": 0.005, "FAKE_DHD_CLOCK": "monotonic",
                       "FAKE_DHD_WATCHDOG_SLACK_MS": slack_ms}.items():
        monkeypatch.setenv(key, str(value))
    proto = adaptive_protocol(tmp_path, tuning_trials=4)
    r = run(["run", proto, "-p", "W1", "--device", "omega6", "--no-display", "--pilot", "--answers",
             write_answers(tmp_path), "--data", "data", "--realtime"])
    assert r.code == 0, r.err
    d = storage.read_participant(tmp_path / "data" / "W1.h5")
    assert [t.complete for t in d.trials] == [True] * 6 and d.tuning is not None
    assert [t.attrs["tuning_method"] for t in d.trials if t.mode == "TUNE"][2:] == ["ei", "ei"]  # GP fits ran
    stats = fake_dhd.force_stats()
    assert stats.dropped == 0, stats
    assert stats.max_gap_s < (20 + slack_ms) / 1000, stats
    assert [c.name for c in fake_dhd.calls()].count("dhdEnableForce") == 1
    for t in d.trials:
        assert t.attrs["forces_off_cause"] == "" and t.attrs["idle_max_gap_ms"] < 20 + slack_ms
    assert "omega6" in r.err and "(hidden)" in r.err  # the Omega.6 is blind by default


def test_the_omega6_optimiser_runs_in_its_own_process_and_chooses_the_same(tmp_path):
    """The worker process (on the Omega.6: the GP fits cannot hold the session's GIL) gives exactly the
    in-process choices and recommendation for the same history; and the grid's gains are the ad-hoc mode's."""
    import os

    from softnash_study.session.adaptive import Optimiser, adhoc_gains, check_hardware_range

    tuning = load_protocol(ADAPTIVE).protocol.tuning
    taus, costs = [1.1, 0.33, 3.6, 0.5, 7.0], [3.1, 2.0, 4.0, 2.5, 5.5]
    here, there = Optimiser(separate=False), Optimiser(separate=True)
    try:
        assert there._pool.submit(os.getpid).result() != os.getpid()
        for k in (2, 3, 5):
            a, b = here.choose_next(tuning, "P07", taus[:k], costs[:k]), there.choose_next(tuning, "P07", taus[:k], costs[:k])
            assert repr(a) == repr(b)
        assert here.recommend(tuning, "P07", taus, costs) == there.recommend(tuning, "P07", taus, costs)
    finally:
        there.close()
    assert there._pool is None
    s, _ = _hardware_session(load_protocol(ADAPTIVE).protocol)
    check_hardware_range(s)
    grid = optimiser.tau_grid(tuning)
    assert sorted(s.grid_gains) == sorted(float(t) for t in grid)
    fresh = adhoc_gains(SimpleNamespace(p=s.p, gains=s.gains), "RECOMMENDED", float(grid[77]))
    cached = adhoc_gains(s, "RECOMMENDED", float(grid[77]))
    assert cached.name == fresh.name == "RECOMMENDED" and np.array_equal(cached.G, fresh.G) and cached.tau == fresh.tau


WORKER_SCRIPT = """
import os, sys, time
from softnash_study.session.adaptive import Optimiser
if __name__ == "__main__":
    o = Optimiser(separate=True)
    print(o._pool.submit(os.getpid).result(), flush=True)
    time.sleep(120)
"""


def test_the_optimiser_worker_ends_with_a_killed_session_and_a_dead_worker_is_replaced(tmp_path):
    """SIGKILL of the session's process leaves no worker behind (it watches its parent); a worker that
    dies mid-session is replaced by the same calls in the session's process, with one warning."""
    import os
    import signal
    import subprocess
    import time

    from softnash_study.session.adaptive import Optimiser

    script = tmp_path / "session.py"
    script.write_text(WORKER_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    worker = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    deadline = time.monotonic() + 20
    while Path(f"/proc/{worker}").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not Path(f"/proc/{worker}").exists(), "the optimiser's worker outlived the killed session"

    tuning = load_protocol(ADAPTIVE).protocol.tuning
    said: list[str] = []
    opt = Optimiser(separate=True, say=said.append)
    os.kill(opt._pool.submit(os.getpid).result(), signal.SIGKILL)
    time.sleep(0.5)
    taus, costs = [1.1, 0.33, 3.6], [3.1, 2.0, 4.0]
    got = opt.choose_next(tuning, "P07", taus, costs)
    assert not opt.separate and said and said[0].startswith("warning: the optimiser's worker process ended")
    assert repr(got) == repr(optimiser.choose_next(tuning, "P07", taus, costs))
