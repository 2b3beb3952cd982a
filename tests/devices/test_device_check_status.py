"""``softnash device check`` on the Omega.6 (fake SDK): status, calibration, forces and their cause, the
com rate under a force loop, the axis-sign test and the workspace sweep."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol


@pytest.fixture
def fake(fake_dhd, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_WATCHDOG_SLACK_MS", "200")  # a loaded, shared machine (test_omega_firmware.py)
    return fake_dhd


def check(*args):
    return CliRunner().invoke(app, ["device", "check", "--device", "omega6", "--seconds", "0.2", *map(str, args)])


def test_status_calibration_forces_and_com_rate(fake):
    res = check()
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "calibrated: yes" in out and "forces: on" in out and "com mode: async" in out
    st = dict(re.findall(r"(\w+) (\d)", out.split("status: ", 1)[1].splitlines()[0]))
    assert (st["force"], st["reset"], st["brake"], st["force_off_cause"]) == ("1", "0", "0", "0")
    rate = float(re.search(r"communication rate \(SDK\): (\d+) Hz", out).group(1))
    assert 500 < rate < 1200  # measured by the fake from the force commands of the stream, about 1 kHz


def test_a_force_off_during_the_check_is_reported_with_its_cause(fake, monkeypatch):
    monkeypatch.setenv("FAKE_DHD_FORCE_OFF_AT_MS", "100")
    monkeypatch.setenv("FAKE_DHD_FORCE_OFF_CAUSE", "1")
    res = check("--seconds", "1")
    assert res.exit_code == 4
    assert res.stderr.strip().startswith("Error: omega6: forces turned off by the device: button")


@pytest.mark.parametrize("reversed_axes", ["", "y"])
def test_axis_sign_test(fake, monkeypatch, reversed_axes):
    """The fake's handle gives way to the applied force (5 mm/N, optionally with an axis reversed)."""
    monkeypatch.setenv("FAKE_DHD_AMPLITUDE", "0")
    monkeypatch.setenv("FAKE_DHD_COMPLIANCE_MM_PER_N", "5")
    monkeypatch.setenv("FAKE_DHD_REVERSED_AXES", reversed_axes)
    res = check("--axis-test", "0.5")
    lines = re.findall(r"axis (\w): a ([+-])0.5 N push moved ([+-][\d.]+) mm: (\w+)", res.stdout)
    assert len(lines) == 6
    for axis, sign, moved, verdict in lines:
        expect = (1 if sign == "+" else -1) * (-1 if axis in reversed_axes else 1) * 2.5  # 5 mm/N x 0.5 N
        assert float(moved) == pytest.approx(expect, abs=1e-3)
        assert verdict == ("reversed" if axis in reversed_axes else "ok")
    if reversed_axes:
        assert res.exit_code == 4 and "axis y" in res.stderr
    else:
        assert res.exit_code == 0 and res.stdout.rstrip().endswith("healthy")


def test_workspace_sweep_reports_each_corner(fake, monkeypatch, quick_yaml, tmp_path):
    """A handle resting at the origin reaches no corner of the box; the closest distance is each corner's norm."""
    monkeypatch.setenv("FAKE_DHD_AMPLITUDE", "0")
    proto = tmp_path / "p.yaml"
    proto.write_text(quick_yaml.read_text().replace("backend: sim", "backend: omega6"))
    res = CliRunner().invoke(app, ["device", "check", "--protocol", str(proto), "--seconds", "0.05", "--sweep",
                                   "--sweep-seconds", "0.05"])
    assert res.exit_code == 0, res.output
    ws = load_protocol(proto).protocol.safety.workspace
    rows = re.findall(r"corner \(([^)]*)\) mm: (not reached|reached) \(closest ([\d.]+) mm\)", res.stdout)
    corners = list(itertools.product(*zip(ws.min_m, ws.max_m)))
    assert len(rows) == 8 == len(corners)
    for (where, reached, closest), c in zip(rows, corners):
        assert reached == "not reached"
        assert float(closest) == pytest.approx(np.linalg.norm(c) * 1e3, abs=0.05)
    assert res.stderr.count("move the handle to the corner") == 8
