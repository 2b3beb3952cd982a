"""A break on the Omega.6 (the fake SDK's firmware model): the device stays in its between-trials
state, zero force with a command every servo period from the idle service, so its watchdog never
turns forces off (issue 20: "the device stays in its idle state during a break").

Fails on a break that blocks or stops the idle service: a 1.5 s break without commands is a gap
far above the 20 ms watchdog (plus the test machine's slack), and the next trial's forces are dropped.
"""

from __future__ import annotations

import re
from datetime import datetime

from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.cli import app

SLACK_MS = 200  # the fake's watchdog tolerance on a loaded, shared machine (as test_session_omega_firmware.py)
runner = CliRunner()


def test_a_break_keeps_zero_force_commands_flowing_on_the_omega6(tmp_path, monkeypatch, fake_dhd, quick_yaml):
    monkeypatch.chdir(tmp_path)
    for key, value in {"FAKE_DHD_AMPLITUDE": 0.005, "FAKE_DHD_CLOCK": "monotonic",
                       "FAKE_DHD_WATCHDOG_SLACK_MS": SLACK_MS}.items():
        monkeypatch.setenv(key, str(value))
    text = quick_yaml.read_text()
    for key, value in {"duration_s": 1.5, "countdown_s": 0.5}.items():
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1
    (tmp_path / "short.yaml").write_text(text + "breaks:\n  after_each_trial_s: 1.5\n")
    (tmp_path / "A.yaml").write_text("soas: [5,5,4,6,3,5,4,4,5,3]\ntlx: [30,20,25,40,35,15]\n")
    res = runner.invoke(app, ["run", "short.yaml", "-p", "P1", "--device", "omega6", "--no-display", "--pilot",
                              "--answers", "A.yaml", "--data", "data", "--realtime"])
    assert res.exit_code == 0, res.output
    d = storage.read_participant(tmp_path / "data" / "P1.h5")
    assert [t.complete for t in d.trials] == [True, True, True]
    starts = [datetime.fromisoformat(e.time) for e in d.events if e.kind == "break_start"]
    ends = [datetime.fromisoformat(e.time) for e in d.events if e.kind == "break_end"]
    assert len(starts) == len(ends) == 2 and all((b - a).total_seconds() >= 1.45 for a, b in zip(starts, ends))
    stats = fake_dhd.force_stats()
    assert stats.dropped == 0, stats  # forces never went off: no command was missing
    assert stats.max_gap_s < (20 + SLACK_MS) / 1000, stats  # while forces were on, breaks included
    # forces were enabled once and never went off before the close (a break that took the device from
    # its idle service lets the watchdog turn them off, and each next trial enables them again)
    assert [c.name for c in fake_dhd.calls()].count("dhdEnableForce") == 1
    for t in d.trials:
        assert t.attrs["forces_off_cause"] == "" and t.attrs["idle_max_gap_ms"] < 20 + SLACK_MS
