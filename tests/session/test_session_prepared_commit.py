"""A session's commits take the trial's chunks filtered since the loop ended (issue 13 item 7).

Each practice trial and each trial is prepared (``storage.prepare_commit``) right after its
servo loop, before its commit, and the commit stores every sample dataset from those chunks;
what is stored is exactly the samples the loop recorded.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.cli import app
from softnash_study.records import SAMPLE_FIELDS
from softnash_study.storage import write as write_mod

runner = CliRunner()
FAMILIARIZATION = """
familiarization:
  trials:
    - {mode: NONE, duration_s: 1.0}
"""


def short_protocol(folder: Path, quick_yaml: Path) -> Path:
    text = quick_yaml.read_text()
    for key, value in (("duration_s", "1.5"), ("countdown_s", "0")):
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1
    path = folder / "short.yaml"
    path.write_text(text + FAMILIARIZATION)
    return path


def test_every_trial_and_practice_trial_is_committed_from_its_prepared_chunks(tmp_path, quick_yaml, monkeypatch):
    (tmp_path / "A.yaml").write_text("soas: [5,5,4,6,3,5,4,4,5,3]\ntlx: [30,20,25,40,35,15]\n")
    log: list[tuple] = []
    real_prepare, real_commit, real_practice = storage.prepare_commit, storage.commit_trial, storage.commit_practice
    real_chunks = write_mod.write_chunks
    recorded: list[dict] = []  # the samples of each prepared record, in order

    def prepare(path, record):
        prepared = real_prepare(path, record)
        log.append(("prepare", record.key, prepared))
        recorded.append({k: v.copy() for k, v in record.samples.items()})
        return prepared

    def commit(kind, real):
        def run(path, record, **kw):
            log.append((kind, record.key, kw.get("prepared")))
            return real(path, record, **kw)
        return run

    def chunks(d, ready):
        log.append(("direct", d.parent.name, d.name.rsplit("/", 1)[1]))  # ('/trials/02_NASH_1', 'force')
        real_chunks(d, ready)

    monkeypatch.setattr(storage, "prepare_commit", prepare)
    monkeypatch.setattr(storage, "commit_trial", commit("commit", real_commit))
    monkeypatch.setattr(storage, "commit_practice", commit("practice", real_practice))
    monkeypatch.setattr(write_mod, "write_chunks", chunks)
    res = runner.invoke(app, [str(a) for a in ("run", short_protocol(tmp_path, quick_yaml), "-p", "P01", "--device",
                                               "sim", "--pilot", "--data", tmp_path / "data", "--answers",
                                               tmp_path / "A.yaml")])
    assert res.exit_code == 0, res.output
    path = tmp_path / "data" / "P01.h5"
    d = storage.read_participant(path)
    keys = ["01_NONE"] + [t.key for t in d.trials]
    assert len(d.trials) == 3
    # per trial: prepared, then committed with that very object, then every sample dataset stored from it
    steps = [e for e in log if e[0] != "direct"]
    assert [(e[0], e[1]) for e in steps] == [("prepare", "01_NONE"), ("practice", "01_NONE")] + [
        (s, k) for k in keys[1:] for s in ("prepare", "commit")]
    for a, b in zip(steps[::2], steps[1::2]):
        assert a[2] is not None and b[2] is a[2]
    direct = [(g, n) for kind, g, n in log if kind == "direct"]
    groups = ["/practice/01_NONE"] + [f"/trials/{k}" for k in keys[1:]]
    assert sorted(direct) == sorted((g, n) for g, rec in zip(groups, recorded) for n in rec)
    assert all(set(SAMPLE_FIELDS) <= set(rec) for rec in recorded)
    # and what is stored is what the loop recorded
    assert storage.verify_file(path) == []
    assert len(recorded) == 4
    for t, want in zip(d.practice + d.trials, recorded):
        got = t.load_samples()
        assert all(got[k].dtype == v.dtype and np.array_equal(got[k], v) for k, v in want.items()), t.key
