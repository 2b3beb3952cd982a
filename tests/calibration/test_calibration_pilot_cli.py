"""``softnash calibrate`` at the terminal on a pilot's exported trials.csv: protocol, fit table, figure."""

from __future__ import annotations

import csv
from pathlib import Path

from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def test_pilot_trials_csv_end_to_end(tmp_path):
    text = (ROOT / "protocols" / "quick.yaml").read_text().replace("duration_s: 5 ", "duration_s: 3 ")
    proto = tmp_path / "pilot.yaml"
    proto.write_text(text)
    r = runner.invoke(app, ["simulate", str(proto), "-n", "3", "--data", str(tmp_path / "data"), "--workers", "1"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["export", str(tmp_path / "data"), "--out", str(tmp_path / "trials.csv")])
    assert r.exit_code == 0, r.output
    out = tmp_path / "cal.yaml"
    r = runner.invoke(app, ["calibrate", str(proto), "--target", str(tmp_path / "trials.csv"),
                            "--free", "controller.classic.stiffness_N_per_m=100:1500:log", "--studies", "1",
                            "--participants", "3", "--seed", "2", "--budget", "5", "--out", str(out),
                            "--hold-out", "nfi,balanced_score"])
    assert r.exit_code == 0, r.output
    assert "held-out" in r.output and "targets vs simulated" in r.output
    flat = " ".join(r.output.split())
    assert "on 2 dask worker(s)" in flat or "on 1 dask worker(s)" in flat  # the default: a local cluster
    cal = load_protocol(out)
    assert 100 <= cal.protocol.controller.classic.stiffness_N_per_m <= 1500
    rows = list(csv.DictReader((tmp_path / "cal.calibration" / "fit_table.csv").open()))
    held = {(x["mode"], x["metric"]) for x in rows if x["role"] == "held-out"}
    assert ("CLASSIC", "nfi") in held and ("NONE", "balanced_score") in held
    assert all(float(x["target"]) >= 0 for x in rows)
    for ext in ("png", "pdf", "svg"):
        assert (tmp_path / "cal.calibration" / f"fit.{ext}").stat().st_size > 1000
    # the calibrated protocol runs unchanged through simulate
    r = runner.invoke(app, ["simulate", str(out), "-n", "2", "--data", str(tmp_path / "again"), "--workers", "1"])
    assert r.exit_code == 0, r.output
    # ... and through power
    r = runner.invoke(app, ["power", str(out), "--participants", "3", "--studies", "2", "--workers", "1",
                            "--out", str(tmp_path / "power")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "power" / "power.json").exists()
