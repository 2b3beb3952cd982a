"""Practice trials (/practice) and participant information (/participant) in the participant file."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from softnash_study import storage
from softnash_study.config.protocol import load_protocol
from softnash_study.errors import InputError, StorageError
from softnash_study.records import SAMPLE_FIELDS, TrialRecord
from softnash_study.storage import Event, ParticipantInfo

T0 = "2025-03-04T10:00:00.000+01:00"


@pytest.fixture(scope="module")
def lp(quick_yaml):
    return load_protocol(quick_yaml)


def record(index, mode, seed, *, complete=True, n=200, value=0.0):
    samples = {}
    for name, (trailing, _, _) in SAMPLE_FIELDS.items():
        dtype = np.uint8 if name == "flags" else np.float64
        samples[name] = np.full((n,) + trailing, value, dtype=dtype) if name != "time" else np.arange(n) / 1000.0
    return TrialRecord(trial_index=index, mode=mode, kind="none" if mode == "NONE" else "classic", tau=float("nan"),
                       seed=seed, complete=complete, started=T0, ended=T0 if complete else "", sample_rate_hz=1000.0,
                       samples=samples, attrs={"abort_reason": "" if complete else "interrupted"})


PLAN = [("NONE", 11, 5.0), ("CLASSIC", 12, 3.0)]
INFO = ParticipantInfo(values={"handedness": "right", "age": 34, "consent": True, "initials": "AB"},
                       fields=["handedness", "age", "experience", "consent", "initials"], identifying=["initials"],
                       source="terminal", recorded=T0)


def make(tmp_path, lp, **kw):
    path = tmp_path / "P01.h5"
    storage.create_participant_file(path, participant="P01", loaded_protocol=lp,
                                    schedule_trials=[(m, 100 + i) for i, m in enumerate(lp.protocol.mode_names)],
                                    schedule_meta={"design": "pilot"}, simulated=True, device={"backend": "sim"},
                                    **kw)
    return path


def test_info_round_trip_keeps_types_and_meta(tmp_path, lp):
    path = make(tmp_path, lp, participant_info=INFO)
    with h5py.File(path, "r") as f:
        a = f["participant"].attrs
        assert a["age"] == 34 and a["age"].dtype == np.int64 and a["handedness"] == "right"
        assert bool(a["consent"]) is True and isinstance(a["consent"], np.bool_)
        assert "experience" not in a  # not answered
    info = storage.read_participant(path).info
    assert info.values == INFO.values and info.fields == INFO.fields and info.identifying == ["initials"]
    assert info.source == "terminal" and info.recorded == T0 and info.simulated is False
    assert storage.verify_file(path) == []


def test_info_checks(tmp_path, lp):
    with pytest.raises(InputError, match="'weight' is not a field"):
        make(tmp_path, lp, participant_info=INFO._replace(values={"weight": 3}))
    with pytest.raises(InputError, match="source must be one of"):
        make(tmp_path, lp, participant_info=INFO._replace(source="guess"))
    assert not (tmp_path / "P01.h5").exists()
    assert storage.read_participant(make(tmp_path, lp)).info is None


def test_practice_commits_follow_the_trial_rules(tmp_path, lp):
    path = make(tmp_path, lp, practice_plan=PLAN)
    data = storage.read_participant(path)
    assert [(s.index, s.mode, s.seed, s.duration_s) for s in data.practice_plan] == [(1, "NONE", 11, 5.0),
                                                                                   (2, "CLASSIC", 12, 3.0)]
    assert storage.practice_state(data).next.index == 1
    storage.commit_practice(path, record(1, "NONE", 11, complete=False, n=50, value=1.0))
    storage.commit_practice(path, record(1, "NONE", 11, value=2.0))  # the re-run: the first attempt is kept
    with pytest.raises(StorageError, match="already stored as complete"):
        storage.commit_practice(path, record(1, "NONE", 11))
    with pytest.raises(InputError, match="planned as CLASSIC with seed 12"):
        storage.commit_practice(path, record(2, "CLASSIC", 99))
    with pytest.raises(InputError, match="outside the familiarization plan"):
        storage.commit_practice(path, record(3, "NONE", 11))
    data = storage.read_participant(path)
    assert [t.key for t in data.practice] == ["01_NONE"] and data.practice[0].complete
    assert data.practice[0].attrs["practice"] is True
    assert np.all(data.practice[0].load_samples(["position"])["position"] == 2.0)
    assert [t.key for t in data.practice_aborted] == ["01_NONE_a1"]
    assert np.all(data.practice_aborted[0].load_samples(["position"])["position"] == 1.0)
    assert data.trials == [] and data.aborted == []  # practice never lands among the trials
    st = storage.practice_state(data)
    assert st.complete == [1] and st.next.index == 2 and not st.done
    storage.commit_practice(path, record(2, "CLASSIC", 12))
    assert storage.practice_state(storage.read_participant(path)).done
    assert storage.verify_file(path) == []


def test_skipped_familiarization_is_done(tmp_path, lp):
    path = make(tmp_path, lp, practice_plan=PLAN)
    storage.append_events(path, [Event(T0, "skip_familiarization", None, "--skip-familiarization")])
    st = storage.practice_state(storage.read_participant(path))
    assert st.skipped and st.done and st.complete == []


def test_practice_in_a_file_without_a_plan_is_refused(tmp_path, lp):
    path = make(tmp_path, lp)
    with pytest.raises(InputError, match="has no familiarization plan"):
        storage.commit_practice(path, record(1, "NONE", 11))


def test_verify_reports_a_foreign_practice_group(tmp_path, lp):
    path = make(tmp_path, lp, practice_plan=PLAN)
    with h5py.File(path, "r+") as f:
        f["practice"].create_group("07_NONE")
    assert any("unexpected /practice/07_NONE" in p for p in storage.verify_file(path))


def test_write_participant_with_practice_and_info(tmp_path, lp):
    path = tmp_path / "S01.h5"
    storage.write_participant(path, participant="S01", loaded_protocol=lp, schedule_trials=[("NONE", 5)],
                              schedule_meta={}, simulated=True, device={"backend": "sim"},
                              trials=[(record(1, "NONE", 5), {})], practice_plan=PLAN[:1],
                              practice=[record(1, "NONE", 11)],
                              participant_info=INFO._replace(source="simulated", simulated=True))
    data = storage.read_participant(path)
    assert [t.key for t in data.trials] == ["01_NONE"] and [t.key for t in data.practice] == ["01_NONE"]
    assert data.info.source == "simulated" and data.info.simulated
    assert storage.verify_file(path) == []


def test_a_practice_commit_dying_after_its_undo_journal_leaves_the_file_as_before(tmp_path, lp, monkeypatch):
    """Practice commits go through the same journaled commit as trials: a writer dying
    inside one leaves the committed file, byte for byte, once it is rolled back."""
    from softnash_study.storage import journal

    path = make(tmp_path, lp, practice_plan=PLAN)
    storage.commit_practice(path, record(1, "NONE", 11))
    before = path.read_bytes()

    class Died(BaseException):
        pass

    real_undo = journal.write_undo

    def undo(*a, **k):
        real_undo(*a, **k)
        raise Died

    monkeypatch.setattr(journal, "write_undo", undo)
    monkeypatch.setattr(journal, "roll_back", lambda p: False)  # the process dies: nobody rolls back
    with pytest.raises(Died):
        storage.commit_practice(path, record(2, "CLASSIC", 12),
                                events=[Event(T0, "note", None, "second practice trial")])
    monkeypatch.undo()
    assert journal.journal_path(path).exists()
    data = storage.read_participant(path)  # the committed state: one practice trial, no note
    assert [t.key for t in data.practice] == ["01_NONE"] and not [e for e in data.events if e.kind == "note"]
    assert path.read_bytes() == before and storage.verify_file(path) == []
    storage.commit_practice(path, record(2, "CLASSIC", 12), events=[Event(T0, "note", None, "second practice trial")])
    data = storage.read_participant(path)
    assert [t.key for t in data.practice] == ["01_NONE", "02_CLASSIC"]
    assert [e.text for e in data.events if e.kind == "note"] == ["second practice trial"]


def test_the_form_cannot_name_a_field_like_the_attributes_that_describe_it():
    from softnash_study.config.participant_info import RESERVED_ATTRS
    from softnash_study.storage.procedure import INFO_META

    assert set(RESERVED_ATTRS) == set(INFO_META)
