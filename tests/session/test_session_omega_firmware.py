"""Whole sessions on the fake SDK's firmware model: the watchdog, calibration, a host stall, signals,
saturation, provenance and the unit check on resume (issue: the Omega.6 as the SDK documents it).

Every test fails on a backend that ignores the documented behaviour: without commands between trials
the watchdog drops every force of the trial; an uncalibrated device gets forces; a stall goes unnoticed.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fakedhd import library_path, parse_log
from softnash_study import storage
from softnash_study.cli import app
from softnash_study.records import FLAG_SATURATED

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
SOAS = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
TLX = [30, 20, 25, 40, 35, 15]
AMP = 0.005  # the fake's trajectory radius is sqrt(1.5) A = 6.1 mm: inside the 10 mm go-to-start radius
SLACK_MS = 200  # the fake's watchdog tolerance on this loaded, shared machine (see test_omega_firmware.py)
runner = CliRunner()


@pytest.fixture
def work(tmp_path, monkeypatch, fake_dhd):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SOFTNASH_DEBUG", raising=False)
    for key, value in {"FAKE_DHD_AMPLITUDE": AMP, "FAKE_DHD_CLOCK": "monotonic",
                       "FAKE_DHD_WATCHDOG_SLACK_MS": SLACK_MS}.items():
        monkeypatch.setenv(key, str(value))
    (tmp_path / "A.yaml").write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    return tmp_path


def short_protocol(folder: Path, *, duration_s: float = 1.5, countdown_s: float = 1.0) -> Path:
    """quick.yaml with short trials and countdowns (real time: the countdown is the silence that trips today)."""
    text = QUICK.read_text()
    for key, value in {"duration_s": duration_s, "countdown_s": countdown_s}.items():
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1
    path = folder / "short.yaml"
    path.write_text(text)
    return path


def run(work: Path, protocol: Path, pid: str = "P1", *extra):
    args = ["run", protocol, "--participant", pid, "--device", "omega6", "--no-display", "--pilot", "--answers",
            work / "A.yaml", "--data", work / "data", *extra]
    return runner.invoke(app, [str(a) for a in args])


def error_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("Error:")]


def test_quick_session_applies_every_force_command_and_ends_on_zero(work, fake_dhd):
    """Done when: every force command of every trial reaches the device with forces on (none dropped),
    through the countdowns and the commits between trials; the last command before close is zero."""
    protocol = short_protocol(work)
    res = run(work, protocol, "P1", "--realtime")
    assert res.exit_code == 0, res.output
    stats = fake_dhd.force_stats()
    d = storage.read_participant(work / "data" / "P1.h5")
    assert [t.complete for t in d.trials] == [True, True, True]
    n_trial = sum(t.n_samples for t in d.trials)
    assert stats.dropped == 0, stats
    assert stats.applied > n_trial  # the trials' commands and the idle service's
    calls = fake_dhd.calls()
    last = [c for c in calls if c.name == "dhdSetForce"][-1]
    assert last.floats()[:3] == (0.0, 0.0, 0.0)
    assert [c.name for c in calls[-3:]] == ["dhdSetBrakes", "dhdStop", "dhdClose"]
    # the recorded forces are the commands the device applied: each trial's force sequence, in order
    sent = np.array([c.floats()[:3] for c in calls if c.name == "dhdSetForce"])
    for t in d.trials:
        f = t.load_samples(["force"])["force"]
        nz = np.flatnonzero(np.linalg.norm(f, axis=1) > 0)
        if nz.size == 0:
            continue
        first = np.flatnonzero(np.all(np.isclose(sent, f[nz[0]], rtol=1e-12, atol=0), axis=1))
        assert first.size >= 1
        # (to rounding: the device clips again, as its last line of defence)
        np.testing.assert_allclose(sent[first[0]: first[0] + nz[-1] - nz[0] + 1], f[nz[0]: nz[-1] + 1], rtol=1e-12,
                                   atol=1e-12)
    for t in d.trials:
        assert t.attrs["forces_off_cause"] == "" and 900 < t.attrs["device_com_rate_hz"] < 1100
        assert t.attrs["idle_max_gap_ms"] < 20 + SLACK_MS


def test_uncalibrated_device_refuses_a_scripted_session(work, fake_dhd, monkeypatch):
    """Done when: an uncalibrated device gets no force: the session refuses with "calibrate", exit 4,
    and leaves no participant file."""
    monkeypatch.setenv("FAKE_DHD_UNCALIBRATED", "1")
    res = run(work, QUICK, "P2")
    assert res.exit_code == 4, res.output
    (line,) = error_lines(res.stderr)
    assert "not calibrated" in line and "calibrat" in line.split("not calibrated", 1)[1]
    assert "Traceback" not in res.output
    assert not (work / "data" / "P2.h5").exists()
    names = fake_dhd.names()
    assert "dhdEnableForce" not in names[:names.index("dhdStop")]
    assert all(c.floats()[:3] == (0.0, 0.0, 0.0) for c in fake_dhd.calls() if c.name == "dhdSetForce")


def test_host_stall_mid_trial_ends_it_as_incomplete_then_resume(work, fake_dhd, monkeypatch):
    """Done when: a 400 ms host stall mid-trial (the process stops right after a force command) lets the
    firmware watchdog turn forces off; the trial ends at the first step after the stall, incomplete, with
    the cause; no traceback; nothing is commanded with forces off but zero; the session resumes."""
    monkeypatch.setenv("FAKE_DHD_STALL_AT_FORCE", "700")
    monkeypatch.setenv("FAKE_DHD_STALL_MS", "400")
    protocol = short_protocol(work)
    res = run(work, protocol, "P3", "--realtime")
    assert res.exit_code == 5, res.output
    assert "Traceback" not in res.output
    (line,) = error_lines(res.stderr)
    m = re.search(r"forces turned off by the device: watchdog \(host stall of (\d+) ms\)", line)
    assert m and 390 <= int(m.group(1)) <= 600, line
    on, cause, t_off = fake_dhd.force_off_info()
    path = work / "data" / "P3.h5"
    (t,) = storage.read_participant(path).trials
    assert not t.complete and t.attrs["forces_off_cause"] == "watchdog"
    ts = t.load_samples(["timestamps"])["timestamps"]
    assert ts[-1] < t_off  # no step ran with forces off: the trial ended at the first step after the stall
    detected = t.attrs["forces_off_detected_s"]
    stall_end = ts[-1] + 0.4
    assert stall_end - 0.01 <= detected <= stall_end + 0.1  # within 100 ms of the host running again
    dropped = [c for c in fake_dhd.calls() if c.name == "dhdSetForce" and (c.rc or "").endswith("dropped")]
    assert dropped and all(c.floats()[:3] == (0.0, 0.0, 0.0) for c in dropped)
    monkeypatch.delenv("FAKE_DHD_STALL_AT_FORCE")
    fake_dhd.reset()
    res = run(work, protocol, "P3", "--realtime")
    assert res.exit_code == 0, res.output
    d = storage.read_participant(path)
    assert [x.complete for x in d.trials] == [True, True, True] and len(d.aborted) == 1
    assert fake_dhd.force_stats().dropped == 0


def _start(args, cwd, env):
    proc = subprocess.Popen([sys.executable, "-m", "softnash_study", "run", "--pilot", *map(str, args)], cwd=cwd,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    lines: list[str] = []
    seen = threading.Event()

    def pump():
        for ln in proc.stdout:
            lines.append(ln)
            if "Go!" in ln:
                seen.set()

    threading.Thread(target=pump, daemon=True).start()
    return proc, seen


@pytest.mark.parametrize("sig, reason", [(signal.SIGTERM, "SIGTERM"), (signal.SIGHUP, "SIGHUP")])
def test_sigterm_and_sighup_take_the_ctrl_c_path(work, sig, reason):
    """SIGTERM/SIGHUP during a trial: zero force at once, the trial saved as incomplete, exit 130."""
    env = {k: v for k, v in os.environ.items() if k != "SOFTNASH_DEBUG"}
    env.update(SOFTNASH_DHD_LIB=library_path(), FAKE_DHD_LOG=str(work / "dhd.log"), FAKE_DHD_WATCHDOG_SLACK_MS=str(SLACK_MS))
    proc, go = _start([short_protocol(work, duration_s=4), "--participant", "P4", "--device", "omega6",
                       "--no-display", "--answers", work / "A.yaml", "--data", work / "data"], work, env)
    try:
        assert go.wait(60)
        time.sleep(1.0)
        proc.send_signal(sig)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read()
    assert code == 130, err
    assert "Traceback" not in err
    (t,) = storage.read_participant(work / "data" / "P4.h5").trials
    assert not t.complete and reason in t.attrs["abort_reason"]
    calls = parse_log((work / "dhd.log").read_text())
    forces = [c for c in calls if c.name == "dhdSetForce"]
    assert forces[-1].floats()[:3] == (0.0, 0.0, 0.0)
    assert [c.name for c in calls[-3:]] == ["dhdSetBrakes", "dhdStop", "dhdClose"]


def test_saturation_is_flagged_and_counted(work, fake_dhd, monkeypatch):
    """dhdSetForce answering DHD_MOTOR_SATURATED flags the sample (bit 32) and the trial counts them."""
    monkeypatch.setenv("FAKE_DHD_SATURATION_N", "0.3")
    proto = short_protocol(work, countdown_s=0)
    # no guiding spring before the trials: every command above 0.3 N is then a trial sample
    proto.write_text(proto.read_text() + "\nstart:\n  guide_force_N: 0\n")
    res = run(work, proto, "P5")
    assert res.exit_code == 0, res.output
    d = storage.read_participant(work / "data" / "P5.h5")
    total = 0
    for t in d.trials:
        s = t.load_samples(["flags", "force"])
        sat = (s["flags"] & FLAG_SATURATED) != 0
        assert t.attrs["saturated_count"] == int(sat.sum())
        np.testing.assert_array_equal(sat, np.linalg.norm(s["force"], axis=1) > 0.3)
        total += int(sat.sum())
    assert total > 0 and total == fake_dhd.force_stats().saturated


def test_provenance_orientation_and_the_unit_check_on_resume(work, fake_dhd, monkeypatch):
    """The unit's provenance in /device, the orientation and button datasets, and a resume on another
    serial refused without --force."""
    monkeypatch.setenv("FAKE_DHD_STALL_AT_FORCE", "700")
    monkeypatch.setenv("FAKE_DHD_STALL_MS", "400")
    monkeypatch.setenv("FAKE_DHD_FIRMWARE", "3.4")
    protocol = short_protocol(work, countdown_s=0)
    assert run(work, protocol, "P6").exit_code == 5  # stops in trial 1 (the stall): something to resume
    path = work / "data" / "P6.h5"
    d = storage.read_participant(path)
    dev = d.device
    assert (dev["backend"], dev["serial"], dev["firmware_version"], dev["com_mode"]) == ("omega6", "1234", "3.4", "async")
    assert dev["watchdog_ms"] == 20.0 and dev["handedness"] == "right" and dev["sdk_version"] == "3.17.5-0"
    s = d.trials[0].load_samples(["orientation", "position", "button"])
    np.testing.assert_allclose(s["orientation"], 0.1 * s["position"] / AMP, rtol=1e-12)
    assert s["button"].dtype == np.uint8 and not s["button"].any()
    monkeypatch.delenv("FAKE_DHD_STALL_AT_FORCE")
    monkeypatch.setenv("FAKE_DHD_SERIAL", "999")
    fake_dhd.reset()
    res = run(work, protocol, "P6")
    assert res.exit_code == 2, res.output
    (line,) = error_lines(res.stderr)
    assert "1234" in line and "999" in line and "--force" in line
    fake_dhd.reset()
    res = run(work, protocol, "P6", "--force")
    assert res.exit_code == 0, res.output
    assert any("999" in e.text for e in storage.read_participant(path).events)
