"""``softnash calibrate`` inputs: the TABLE and SPEC parsers, their one-line errors, the protocol-text edit."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from softnash_study.calibration import spec as sp
from softnash_study.calibration.edit import edit_protocol_text
from softnash_study.calibration.targets import Z95, load_targets
from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
MODES = ["CLASSIC", "NASH_2", "NONE"]
runner = CliRunner()


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_long_csv_scales_follow_the_documented_order(tmp_path):
    t = load_targets(write(tmp_path, "t.csv", "mode,metric,mean,sd,n,ci_low,ci_high\n"
                           "CLASSIC,rms_mm,4,,,3,5\nNASH_2,rms_mm,5,2,16,,\nNONE,rms_mm,10,3,,,\n"
                           "CLASSIC,conflict_J,0.5,,,,\nNONE,conflict_J,0,,,,\n"), modes=MODES)
    assert t.get("CLASSIC", "rms_mm").scale == pytest.approx(2 / (2 * Z95))  # from the CI
    assert t.get("NASH_2", "rms_mm").scale == pytest.approx(2 / 4)  # sd / sqrt(n)
    assert t.get("NONE", "rms_mm").scale == 3  # sd alone
    assert t.get("NONE", "conflict_J").scale == pytest.approx(0.05)  # 10 % of the metric's largest level
    assert t.get("NASH_2", "nfi") is None  # a missing cell
    assert t.get("CLASSIC", "rms_mm").interval == (3.0, 5.0)


def test_yaml_table_and_bare_means(tmp_path):
    t = load_targets(write(tmp_path, "t.yaml", "targets:\n  CLASSIC: {rms_mm: 4.0, nfi: {mean: 0.01, sd: 0.004, n: 4}}\n"),
                     modes=MODES)
    assert t.get("CLASSIC", "rms_mm").mean == 4.0
    assert t.get("CLASSIC", "nfi").scale == pytest.approx(0.002)


def test_exported_trials_csv_gives_means_of_participant_means(tmp_path):
    rows = ["participant,trial,mode,tau,complete,rms_mm,conflict_J,assist_Ns,nfi,balanced_score,soas,tlx,scripted,simulated"]
    data = {("P01", "CLASSIC"): [2.0, 4.0], ("P02", "CLASSIC"): [6.0], ("P01", "NONE"): [10.0], ("P02", "NONE"): [12.0]}
    k = 0
    for (pid, mode), vals in data.items():
        for v in vals:
            k += 1
            rows.append(f"{pid},{k},{mode},,true,{v},0.1,1,0.1,0.5,,,false,false")
    rows.append("P02,9,NONE,,false,99,0.1,1,0.1,0.5,,,false,false")  # incomplete: left out
    t = load_targets(write(tmp_path, "trials.csv", "\n".join(rows) + "\n"), modes=MODES)
    c = t.get("CLASSIC", "rms_mm")  # participant means 3 and 6
    assert (c.mean, c.n) == (4.5, 2) and c.sd == pytest.approx(math.sqrt(4.5))
    assert t.get("NONE", "rms_mm").mean == 11.0


@pytest.mark.parametrize("text, msg", [
    ("mode,metric,mean\nFOO,rms_mm,1\n", "line 2: unknown mode 'FOO'"),
    ("mode,metric,mean\nCLASSIC,speed,1\n", "unknown metric 'speed'"),
    ("mode,metric,mean\nCLASSIC,rms_mm,abc\n", "mean must be a number, got 'abc'"),
    ("mode,metric,mean,ci_low,ci_high\nCLASSIC,rms_mm,1,2,0.5\n", "ci_low must be < ci_high"),
    ("mode,metric,mean,sd\nCLASSIC,rms_mm,1,-1\n", "sd must be > 0"),
    ("mode,mean\nCLASSIC,1\n", "column 'metric' is missing"),
])
def test_bad_table_one_line(tmp_path, text, msg):
    with pytest.raises(InputError, match=msg):
        load_targets(write(tmp_path, "t.csv", text), modes=MODES)


@pytest.fixture(scope="module")
def quick():
    return load_protocol(QUICK)


@pytest.mark.parametrize("item, msg", [
    ("modes.FOO.tau=0:1", "unknown mode 'FOO'"),
    ("population.nope=0:1", "unknown path: population.nope"),
    ("controller.R_r=2:1", "bounds reversed"),
    ("study.name=0:1", "not a number"),
    ("controller.value_function=0:1", "not a number"),
    ("controller.R_r=0:1:log", "log-scaled parameter needs low > 0"),
    ("controller.R_r=a:1", "bounds must be numbers"),
    ("controller.R_r", "expected path=low:high"),
    ("population.anticipation=0.5:2", "invalid at"),  # anticipation must stay within [0, 1]
])
def test_bad_spec_one_line(quick, item, msg):
    with pytest.raises(InputError, match=msg):
        sp.check_spec(quick.protocol, sp.parse_spec([item]))


def test_spec_file_and_duplicates(tmp_path, quick):
    f = write(tmp_path, "s.yaml", "free:\n  population.effort_scale: {low: 0.5, high: 3, log: true}\n"
                                  "  controller.R_r: [0.1, 10]\n")
    ps = sp.parse_spec([str(f)])
    assert [(p.path, p.log) for p in ps] == [("population.effort_scale", True), ("controller.R_r", False)]
    with pytest.raises(InputError, match="given twice"):
        sp.parse_spec([str(f), "controller.R_r=1:2"])


def test_a_range_moves_as_a_whole(quick):
    ps = sp.parse_spec(["population.effort_scale=0.5:3"])
    p, written = sp.apply_values(quick.protocol, ps, [2.1])
    lo, hi = quick.protocol.population.effort_scale
    assert p.population.effort_scale == pytest.approx([lo * 2.1 / ((lo + hi) / 2), hi * 2.1 / ((lo + hi) / 2)])
    assert sum(p.population.effort_scale) / 2 == pytest.approx(2.1)


def test_edit_keeps_comments_and_gives_the_fitted_protocol(quick):
    ps = sp.parse_spec(["population.effort_scale=0.5:3", "controller.R_r=0.1:10", "modes.NASH_2.tau=0.5:5",
                        "controller.classic.stiffness_N_per_m=100:900", "population.delay_s.0=0.1:0.2",
                        "target.amplitude_m=0.01:0.03"])
    new, written = sp.apply_values(quick.protocol, ps, [2.0, 3.0, 4.0, 500, 0.15, 0.02])
    old = sp.protocol_data(quick.protocol)
    text = edit_protocol_text(quick.text, [(sp.resolve(old, p.path), written[p.path]) for p in ps],
                              sp.protocol_data(new), header=["fitted by a test", "loss 1"])
    assert parse_protocol(text) == new
    assert text.startswith("# fitted by a test\n# loss 1\n")
    kept = [ln for ln in quick.text.splitlines() if ln.lstrip().startswith("#")]
    assert all(ln in text.splitlines() for ln in kept)  # every comment line of the input survives
    assert "# 1/N^2, robot effort" in text and "R_r: 3.0" in text
    changed = [a for a, b in zip(quick.text.splitlines(), text.splitlines()[2:]) if a != b]
    assert len(changed) == 5  # R_r, stiffness, tau, amplitude, population: nothing else touched
    assert yaml.safe_load(text)["population"]["delay_s"] == [0.15, 0.24]


@pytest.mark.parametrize("args, msg", [
    (["--free", "modes.FOO.tau=0:1"], "unknown mode 'FOO'"),
    (["--free", "population.nope=0:1"], "unknown path"),
    (["--free", "controller.R_r=2:1"], "bounds reversed"),
    (["--free", "study.name=0:1"], "not a number"),
    (["--free", "controller.R_r=0.5:2", "--hold-out", "speed"], "--hold-out: unknown metric"),
])
def test_cli_errors_are_one_line_exit_2(tmp_path, args, msg):
    t = write(tmp_path, "t.csv", "mode,metric,mean\nCLASSIC,rms_mm,3\n")
    res = runner.invoke(app, ["calibrate", str(QUICK), "--target", str(t), "--out", str(tmp_path / "c.yaml"), *args])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: ") and msg in lines[0], res.output
    assert not (tmp_path / "c.yaml").exists()


def test_cli_bad_table_one_line(tmp_path):
    t = write(tmp_path, "t.csv", "mode,metric,mean\nNASH_9,rms_mm,3\n")
    res = runner.invoke(app, ["calibrate", str(QUICK), "--target", str(t), "--free", "controller.R_r=0.5:2"])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "unknown mode 'NASH_9'" in res.output


def test_cli_unreachable_scheduler_and_bad_workers_one_line(tmp_path):
    pytest.importorskip("distributed")
    t = write(tmp_path, "t.csv", "mode,metric,mean\nCLASSIC,rms_mm,3\n")
    base = ["calibrate", str(QUICK), "--target", str(t), "--free", "controller.R_r=0.5:2", "--budget", "5",
            "--out", str(tmp_path / "c.yaml")]
    res = runner.invoke(app, base + ["--scheduler", "tcp://127.0.0.1:9"])  # the discard port: nothing listens
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert lines[0].startswith("Error: --scheduler: cannot connect to tcp://127.0.0.1:9")
    res = runner.invoke(app, base + ["--workers", "-1"])
    assert res.exit_code == 2 and "--workers: must be >= 0, got -1" in res.output
    assert not (tmp_path / "c.yaml").exists()
