"""The study folder (issue 13 item 1): schedules and data are found from the protocol
file, not the current folder; no matching schedule is a refusal naming every file
found and why; a generated order only with --pilot, into pilot/; --dry-run writes
nothing; ``softnash status`` lists every participant.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import h5py

from softnash_study import storage
from softnash_study.config.schedule import load_schedule

ROOT = Path(__file__).resolve().parents[2]
OMEGA = ROOT / "protocols" / "softnash-omega6.yaml"
OMEGA_SCHEDULE = ROOT / "schedules" / "softnash-omega6-n12.yaml"
QUICK = ROOT / "protocols" / "quick.yaml"
ANSWERS = "soas: [5, 5, 4, 6, 3, 5, 4, 4, 5, 3]\ntlx: [30, 20, 25, 40, 35, 15]\n"


def softnash(*args, cwd: Path, input: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "SOFTNASH_DEBUG"}
    return subprocess.run([sys.executable, "-m", "softnash_study", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, input=input, stdin=None if input is not None else subprocess.DEVNULL, env=env,
                          timeout=300)


def error_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("Error:")]


def short_study(tmp: Path, n: int = 4) -> tuple[Path, Path]:
    """<tmp>/study/protocols/short.yaml (quick.yaml, 0.3 s trials) with its schedule in <tmp>/study/schedules."""
    study = tmp / "study"
    (study / "protocols").mkdir(parents=True)
    text = QUICK.read_text()
    for key, value in (("duration_s", "0.3"), ("fade_in_s", "0.1"), ("fade_out_s", "0.1"), ("countdown_s", "0")):
        text, k = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert k == 1
    proto = study / "protocols" / "short.yaml"
    proto.write_text(text)
    (study / "schedules").mkdir()
    res = softnash("schedule", proto, "-n", n, "--out", study / "schedules" / "short-n4.yaml", cwd=tmp)
    assert res.returncode == 0, res.stderr
    (tmp / "A.yaml").write_text(ANSWERS)
    return study, proto


def test_omega6_from_any_folder_plans_p03_from_the_shipped_schedule(tmp_path):
    """The issue's example, as a dry run: P03's row of schedules/softnash-omega6-n12.yaml
    and the repository's data/ folder, from a folder that has neither; nothing written."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    target = ROOT / "data" / "P03.h5"
    existed = target.exists()
    res = softnash("run", OMEGA.resolve(), "--participant", "P03", "--device", "sim", "--dry-run", cwd=elsewhere)
    assert res.returncode == 0, res.stderr
    row = next(r for r in load_schedule(OMEGA_SCHEDULE).participants if r.id == "P03")
    out = res.stdout + res.stderr
    assert str(OMEGA_SCHEDULE) in out and "row 3" in out and f"sequence {row.sequence}" in out
    order = [m for m in re.findall(r"^\s+\d+\s+([A-Z_0-9]+)\s+seed \d+", res.stdout, flags=re.M)]
    assert order == row.modes
    assert str(ROOT / "data" / "P03.h5") in out
    assert "nothing written" in out
    assert list(elsewhere.iterdir()) == []
    assert target.exists() == existed


def test_a_run_from_another_folder_uses_the_study_folders(tmp_path):
    study, proto = short_study(tmp_path)
    row = load_schedule(study / "schedules" / "short-n4.yaml").participants[2]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    res = softnash("run", proto, "--participant", row.id, "--device", "sim", "--answers", tmp_path / "A.yaml",
                   cwd=elsewhere)
    assert res.returncode == 0, res.stderr
    assert f"short-n4.yaml, row 3 ({row.id}" in res.stderr
    path = study / "data" / f"{row.id}.h5"
    assert storage.read_participant(path).schedule == [(t.mode, t.seed) for t in row.trials]
    with h5py.File(path, "r") as f:
        assert f["schedule"].attrs["pilot"] == False  # noqa: E712
        assert int(f["schedule"].attrs["schedule_row"]) == 3
    assert list(elsewhere.iterdir()) == []
    # status lists the participant, from any folder, with counts and what comes next
    st = softnash("status", study / "data", cwd=elsewhere)
    assert st.returncode == 0, st.stderr
    assert row.id in st.stdout and "3/3" in st.stdout and "finished" in st.stdout
    js = json.loads(softnash("status", study / "data", "--json", cwd=elsewhere).stdout)
    (p,) = js["participants"]
    assert p["participant"] == row.id and p["complete"] == [1, 2, 3] and p["left"] == [] and p["finished"] is True
    # given the protocol, status also lists the participants its schedule plans who have not started
    js = json.loads(softnash("status", proto, "--json", cwd=elsewhere).stdout)
    ids = load_schedule(study / "schedules" / "short-n4.yaml").participant_ids
    assert [p["participant"] for p in js["participants"]] == ids
    for p in js["participants"]:
        assert p["started"] == (p["participant"] == row.id)
        assert p["left"] == ([] if p["started"] else [1, 2, 3]) and p["planned"] == 3


def test_an_edited_protocol_is_refused_naming_each_schedule_and_why(tmp_path):
    study, proto = short_study(tmp_path)
    (study / "schedules" / "notes.yaml").write_text("just: notes\n")
    proto.write_text(proto.read_text().replace("seed: 7 ", "seed: 8 "))  # a one-value edit
    res = softnash("run", proto, "--participant", "P01", "--device", "sim", "--answers", tmp_path / "A.yaml",
                   cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    (line,) = error_lines(res.stderr)
    assert "short-n4.yaml: protocol hash differs" in line and "edited since the schedule was made" in line
    assert "notes.yaml: not a valid schedule" in line and "--pilot" in line
    assert not (study / "data").exists() and not (study / "pilot").exists()


def test_pilot_runs_a_generated_order_into_pilot(tmp_path):
    study, proto = short_study(tmp_path)
    shutil.rmtree(study / "schedules")
    res = softnash("run", proto, "--participant", "X1", "--device", "sim", "--answers", tmp_path / "A.yaml",
                   cwd=tmp_path)
    assert res.returncode == 2 and "no schedule" in error_lines(res.stderr)[0]
    res = softnash("run", proto, "--participant", "X1", "--device", "sim", "--answers", tmp_path / "A.yaml", "--pilot",
                   cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "generated pilot order" in res.stderr
    d = storage.read_participant(study / "pilot" / "X1.h5")
    assert d.schedule_meta["design"] == "pilot" and not (study / "data").exists()


def test_status_shows_progress_skips_and_the_next_trial(tmp_path):
    study, proto = short_study(tmp_path)
    res = softnash("run", proto, "--participant", "P02", "--device", "sim", cwd=tmp_path,
                   input="\n".join(["5"] * 10 + ["y"] + ["50"] * 6 + ["y"]) + "\n")  # trial 1, then end of input
    assert res.returncode == 130, res.stderr
    path = study / "data" / "P02.h5"
    storage.append_events(path, [storage.Event("2026-01-05T10:00:00+00:00", "skip", 3, "tired")])
    js = json.loads(softnash("status", study / "data", "--json", cwd=tmp_path).stdout)
    (p,) = js["participants"]
    # trial 2 ran; end of input came in its first questionnaire
    assert p["complete"] == [1, 2] and p["skipped"] == [3] and p["left"] == [] and p["finished"] is False
    assert p["next"] == "questionnaires of trial 2 (soas, tlx)" and p["skips"] == 1 and p["last_activity"]
    assert any("questionnaire_interrupted trial 2" in e for e in p["events"])
    text = softnash("status", study / "data", cwd=tmp_path).stdout
    assert "P02" in text and "2/3" in text and "questionnaires of trial 2" in text
