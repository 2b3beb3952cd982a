"""A hardware run refuses a mode that drives a released, undamped stylus, unless the protocol allows it.

``NASH_50`` grows in the worst case of ``softnash gains`` (tests/control/test_release_worst_case.py
checks that against a time simulation); here the session must refuse it on the Omega.6 (the fake
SDK) before anything is written, run it when ``safety.allow_active_modes: true`` and record that.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from softnash_study.cli import app

SOAS = [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]
TLX = [30, 20, 25, 40, 35, 15]


def active_protocol(folder: Path, quick_yaml: Path, *, allow: bool | None) -> Path:
    """quick.yaml with NASH_2 replaced by NASH_50 (and ``safety.allow_active_modes`` when given)."""
    text = quick_yaml.read_text().replace("{name: NASH_2, kind: softnash, tau: 2}", "{name: NASH_50, kind: softnash, tau: 50}")
    assert "NASH_50" in text
    if allow is not None:
        text = text.replace("\nsafety:\n", f"\nsafety:\n  allow_active_modes: {str(allow).lower()}\n", 1)
        assert "allow_active_modes" in text
    path = folder / f"active-{allow}.yaml"
    path.write_text(text)
    return path


def run(protocol: Path, folder: Path, device: str, pid: str = "P01"):
    (folder / "A.yaml").write_text(f"soas: {SOAS}\ntlx: {TLX}\n")
    return CliRunner().invoke(app, ["run", str(protocol), "--participant", pid, "--device", device, "--no-realtime",
                                    "--no-display", "--pilot", "--answers", str(folder / "A.yaml"), "--data",
                                    str(folder / "data")])


@pytest.mark.parametrize("allow", [None, False])
def test_hardware_run_of_an_active_mode_is_refused_before_anything_is_written(tmp_path, monkeypatch, quick_yaml,
                                                                              fake_dhd, allow):
    monkeypatch.chdir(tmp_path)
    res = run(active_protocol(tmp_path, quick_yaml, allow=allow), tmp_path, "omega6")
    assert res.exit_code == 2, res.output
    (line,) = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert line.startswith("Error: NASH_50: puts energy into a released stylus with zero device damping")
    assert "safety.allow_active_modes: true" in line
    assert not (tmp_path / "data" / "P01.h5").exists()
    assert not fake_dhd.is_open() and not any(c.name.startswith("dhdOpen") for c in fake_dhd.calls())


def test_the_simulator_runs_it_and_an_allowing_protocol_runs_it_on_hardware_recorded(tmp_path, monkeypatch,
                                                                                    quick_yaml, fake_dhd):
    monkeypatch.chdir(tmp_path)
    assert run(active_protocol(tmp_path, quick_yaml, allow=None), tmp_path, "sim", pid="S01").exit_code == 0
    res = run(active_protocol(tmp_path, quick_yaml, allow=True), tmp_path, "omega6")
    assert res.exit_code == 0, res.output
    assert "running it because the protocol sets safety.allow_active_modes: true" in res.output
    with h5py.File(tmp_path / "data" / "P01.h5", "r") as f:
        assert "allow_active_modes: true" in f["protocol"][()].decode()
        grows = {name: bool(g.attrs["released_stylus_grows"]) for name, g in f["trials"].items()}
        assert all(bool(g.attrs["allow_active_modes"]) for g in f["trials"].values())
    assert {k[3:]: v for k, v in grows.items()} == {"CLASSIC": False, "NASH_50": True, "NONE": False}
