"""``softnash device check --release-test MODE`` on the sim backend and on the fake Omega.6.

On the sim the unheld stylus is the worst case (no friction, the SDK's windowed velocity) and a
simulated hand moves it off and lets go; on the fake SDK the handle follows the fake's scripted
trajectory, so the test must run paced, keep the safety layer armed and end with zero force, and
judge nothing it cannot (a handle that was never off the target).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from typer.testing import CliRunner

from softnash_study.cli import app

runner = CliRunner()


def tau50_protocol(folder: Path, omega6_yaml: Path, **safety) -> Path:
    data = yaml.safe_load(omega6_yaml.read_text())
    data["modes"].append({"name": "NASH_50", "kind": "softnash", "tau": 50})
    data["safety"].update(safety)
    path = folder / "p50.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def check(*args):
    return runner.invoke(app, ["device", "check", *map(str, args)])


def test_sim_release_test_settles_a_passive_mode_and_fails_tau_50(tmp_path, omega6_yaml):
    p = tau50_protocol(tmp_path, omega6_yaml)
    res = check("--device", "sim", "--protocol", p, "--release-test", "NASH_8")
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines()[-1] == "release test NASH_8: settled"
    assert "no friction" in res.stdout and "off the target at release 20.0 mm" in res.stdout
    res = check("--device", "sim", "--protocol", p, "--release-test", "NASH_50")
    assert res.exit_code == 1, res.output
    assert res.stdout.splitlines()[-1].startswith("release test NASH_50: NOT SETTLED: energy rose")
    assert "worst case: GROWS" in res.stdout and "Traceback" not in res.output


def test_release_test_usage_errors(tmp_path, omega6_yaml):
    res = check("--device", "sim", "--release-test", "NASH_8")
    assert res.exit_code == 2 and res.stderr.strip().startswith("Error: --release-test: needs --protocol")
    res = check("--device", "sim", "--protocol", omega6_yaml, "--release-test", "NASH_9")
    assert res.exit_code == 2 and res.stderr.strip().startswith("Error: --release-test: no mode 'NASH_9'")


def test_release_test_on_the_fake_omega6(tmp_path, omega6_yaml, fake_dhd, monkeypatch):
    p = tau50_protocol(tmp_path, omega6_yaml)
    monkeypatch.setenv("FAKE_DHD_AMPLITUDE", "0")  # the handle rests on the target: nothing is released
    res = check("--device", "omega6", "--protocol", p, "--release-test", "NASH_8")
    assert res.exit_code == 1, res.output
    assert "move the handle about 20 mm off" in res.stdout and "LET GO now" in res.stdout
    assert res.stdout.splitlines()[-1].startswith("release test NASH_8: NOT EVALUATED: the handle was 0.0 mm off")
    forces = [c.floats()[:3] for c in fake_dhd.calls() if c.name == "dhdSetForce"]
    assert len(forces) >= 7000  # a force command every period of the 3 s hold and the 4 s release
    assert forces[-1] == (0.0, 0.0, 0.0) and not fake_dhd.is_open()
    # the scripted 20 mm circle at 0.5 Hz is no release either: the fixture pushes on it, the test judges it moving
    fake_dhd.reset()
    monkeypatch.setenv("FAKE_DHD_AMPLITUDE", "0.02")
    res = check("--device", "omega6", "--protocol", p, "--release-test", "CLASSIC")
    assert res.exit_code == 1, res.output
    last = res.stdout.splitlines()[-1]
    assert last.startswith("release test CLASSIC: NOT SETTLED"), last
    forces = np.array([c.floats()[:3] for c in fake_dhd.calls() if c.name == "dhdSetForce"])
    assert np.all(np.linalg.norm(forces, axis=1) <= 10.0 + 1e-9) and np.all(forces[-1] == 0)
